"""The authors' relaxation (`relax_wrapper` of neural_sph/rollout.py) re-written from its published
description (../shared/reference/neuralsph.md §1-2), for timing and cross-checking bench/relax.py.

Faithful to the reference, including what bench/relax.py changes on purpose: every axis periodic,
a jax-md neighbour list allocated on a noisy demo lattice with capacity x2, rebuilt every loop
(dr_threshold 0), overflow ignored, walls (is_bc_trick) from fluid neighbours, no lid velocity.
Not used by the package; a benchmark and test aid only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from bench.sph.kernel import QuinticKernel


def reference_relaxation(
    box_hat,
    dim: int,
    n: int,
    is_bc_trick: bool,
    loops: int,
    alpha: float,
    beta: float = 0.0,
    rho_threshold: float = 0.98,
):
    """relax(r_hat, r_prev_hat, tag) in dx units, jitted; r_hat (N, dim)."""
    box_hat = jnp.asarray(box_hat)
    disp, shift = space.periodic(side=box_hat)
    kernel = QuinticKernel(dim, 1.0)
    eps = jnp.finfo(jnp.zeros(()).dtype).eps
    # demo cloud: (i + 0.5) lattice over the box, first n points ("xy" meshgrid ravel), + N(0, 1) noise
    axes = [np.arange(int(np.floor(b))) + 0.5 for b in np.asarray(box_hat)]
    grid = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="xy")], axis=1)[:n]
    demo = jnp.mod(jnp.asarray(grid) + jax.random.normal(jax.random.PRNGKey(0), grid.shape), box_hat)
    nbr_fn = partition.neighbor_list(
        disp, box_hat, 3.0, dr_threshold=0.0, capacity_multiplier=2.0, mask_self=False, format=partition.Sparse
    )
    nbrs0 = nbr_fn.allocate(demo)

    def body(_, carry):
        r, nbrs, r_prev, tag = carry
        nbrs = nbrs.update(r)
        j_s, i_s = nbrs.idx[0], nbrs.idx[1]  # (senders j, receivers i)
        r_ij = jax.vmap(disp)(r[i_s % n], r[j_s % n])
        d = jnp.linalg.norm(r_ij, axis=-1)
        valid = i_s < n
        w = jnp.where(valid, kernel.w(d), 0.0)
        rho = jax.ops.segment_sum(w, i_s, n)
        if rho_threshold:
            rho = jnp.where(rho < rho_threshold, 1.0, rho)
            rho = jnp.minimum(rho, 2.0 - rho_threshold)
        p = 100.0 * (rho - 1.0)
        u = jax.vmap(disp)(r, r_prev)
        if is_bc_trick:
            fluid_j = (tag[j_s % n] == 0) & valid
            wf = jnp.where(fluid_j, w, 0.0)
            shep = jax.ops.segment_sum(wf, i_s, n)
            u_t = jax.ops.segment_sum(wf[:, None] * u[j_s % n], i_s, n) / (shep[:, None] + eps)
            p_w = jax.ops.segment_sum(wf * p[j_s % n], i_s, n) / (shep + eps)
            wall = tag > 0
            u = jnp.where(wall[:, None], 2 * u - u_t, u)
            p = jnp.where(wall, p_w, p)
            rho = 1.0 + p / 100.0
        i, j = i_s % n, j_s % n
        e = r_ij / (d + eps)[:, None]
        dw = jnp.where(valid, kernel.grad_w(d), 0.0)
        v2 = (1.0 / rho) ** 2
        p_t = (rho[j] * p[i] + rho[i] * p[j]) / (rho[i] + rho[j])
        a = -((v2[i] + v2[j]) * p_t * dw)[:, None] * e
        if beta:
            a = a + beta * ((v2[i] + v2[j]) * dw / (d + eps))[:, None] * (u[i] - u[j])
        a = jax.ops.segment_sum(jnp.where(valid[:, None], a, 0.0), i_s, n)
        a = jnp.where((tag != 0)[:, None], 0.0, a)
        return shift(r, alpha * a), nbrs, r_prev, tag

    @jax.jit
    def relax(r_hat, r_prev_hat, tag):
        r, *_ = jax.lax.fori_loop(0, loops, body, (r_hat, nbrs0, r_prev_hat, tag))
        return r

    return relax, int(nbrs0.idx.shape[1])
