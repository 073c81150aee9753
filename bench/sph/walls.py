"""Adami, Hu & Adams (2012) generalised wall boundary condition.

Each wall particle w takes its state from its fluid neighbours f (Shepard weights W_wf):
    u_w = 2 u_w,prescribed - Σ_f u_f W_wf / Σ_f W_wf          (no-slip, eq. 22-23)
    p_w = (Σ_f p_f W_wf + g(r_w) · Σ_f rho_f r_wf W_wf) / Σ_f W_wf   (eq. 27, wall at rest)
    rho_w = EoS^-1(p_w)
A wall with no fluid neighbours gets p = 0 and u = 2 u_prescribed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_directed


def wall_state(
    u: jax.Array,
    p: jax.Array,
    rho: jax.Array,
    w_ij: jax.Array,
    pairs: Pairs,
    fluid: jax.Array,
    u_prescribed: jax.Array,
    g_at_r: jax.Array | None,
    n: int,
) -> tuple[jax.Array, jax.Array]:
    """(ghost velocity, pressure) for all particles; fluid entries are returned unchanged."""
    i, j = jnp.minimum(pairs.i, n - 1), jnp.minimum(pairs.j, n - 1)
    w_f_ij, w_f_ji = w_ij * fluid[j], w_ij * fluid[i]  # W_ij seen from i counts only a fluid j

    def shepard_sum(x: jax.Array) -> jax.Array:
        """Σ_f x_f W_if at every particle i."""
        to_i = (w_f_ij * x[j].T).T
        to_j = (w_f_ji * x[i].T).T
        return sum_directed(to_i, to_j, pairs, n)

    shepard = sum_directed(w_f_ij, w_f_ji, pairs, n)
    safe = jnp.where(shepard > 0, shepard, 1.0)
    u_tilde = shepard_sum(u) / safe[:, None]
    p_num = shepard_sum(p)
    if g_at_r is not None:
        # g(r_w) · r_wf: r_ij from i, r_ji = -r_ij from j
        g_dot_i = jnp.sum(g_at_r[i] * pairs.r_ij, axis=-1)
        g_dot_j = -jnp.sum(g_at_r[j] * pairs.r_ij, axis=-1)
        p_num = p_num + sum_directed(w_f_ij * rho[j] * g_dot_i, w_f_ji * rho[i] * g_dot_j, pairs, n)
    p_wall = jnp.where(shepard > 0, p_num / safe, 0.0)
    u_wall = 2.0 * u_prescribed - jnp.where(shepard[:, None] > 0, u_tilde, 0.0)
    return jnp.where(fluid[:, None], u, u_wall), jnp.where(fluid, p, p_wall)
