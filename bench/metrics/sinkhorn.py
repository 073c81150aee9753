"""A fused, blocked log-domain Sinkhorn for the divergence metric: linear memory, no N x N matrix.

The same quantity as ott-jax's `sinkhorn_divergence` on a `PointCloud` (uniform weights, squared
Euclidean cost with the minimum image along periodic axes, one epsilon = 0.05 * mean(C_xy) for
the xy, xx and yy problems), computed differently where that pays on a CPU:

- Costs are recomputed per row block from coordinates laid out per axis, (dim, N): the block's
  (B, M) distance arrays then vectorise along M. ott's online geometry vmaps a (dim,)-sized cost
  function, which XLA turns into loops over a size-2 or size-3 minor axis, several times slower.
- One pass per potential update instead of two: the log-sum-exp is shifted by max_j h_j, a bound
  of every term since C >= 0, so the row maximum is not needed. The kernel exp(-C/eps) is
  evaluated in float32 (the costly N x M part; float64 for epsilons below 0.01 mean(C), see
  `sinkhorn_divergence_info`) and contracted with float64 weights; a row whose sum underflows is
  redone exactly with a per-row maximum, so the shortcut never loses a row silently.
- xx and yy are solved with the averaged symmetric update f <- (f + T(f)) / 2, which converges
  in a few iterations; xy starts from g_yy (its solution when x = y) and is Anderson-accelerated
  (memory 5): 8 iterations instead of 14 with over-relaxation (omega = 1.5, still available as
  `anderson=0`) on rpf2d at N = 3200, 8 instead of 11 on rpf3d at 8000, same value to 1e-6.
- Stopping is ott's criterion: the L1 error of the marginal that the last update did not fix.
  Values are the semi-dual objective <T(g), a> + <g, b>, stationary at the optimum, so the
  divergence is second-order in the potentials' error.

Potentials and sums are float64 when jax_enable_x64 is on (every bench task runs so): the
divergence is a difference of terms ~1e5 times larger than itself.

The divergence can be negative on periodic boxes: the minimum-image cost makes exp(-C/eps) a
kernel that is not positive definite once the blur sqrt(eps) is a sizeable part of the box, so
the positivity of Feydy et al. does not hold. On rpf3d at paper resolution (benchmarks/
metric_cost.py) ours, a converged reference and LagrangeBench's ott-jax 0.4.6 all give -6.0e-6.
It is the paper's definition, so it is kept; the tables report it as computed.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

EPSILON_SCALE = 0.05
THRESHOLD = 1e-5
MAX_ITERATIONS = 500
BLOCK = 256
MOMENTUM = 1.5
MOMENTUM_START = 3
ANDERSON = 5  # memory of the Anderson acceleration of xy; 0: over-relaxation with MOMENTUM instead


class SinkhornInfo(NamedTuple):
    """Diagnostics of one divergence: iterations of (xy, xx, yy) and their final marginal errors."""

    divergence: jax.Array
    epsilon: jax.Array
    iterations: jax.Array  # (3,)
    errors: jax.Array  # (3,)


def _blocks(points: jax.Array, block: int) -> tuple[jax.Array, int]:
    """(dim, N) -> (n_blocks, dim, block) zero-padded, and N."""
    dim, n = points.shape
    nb = -(-n // block)
    padded = jnp.pad(points, ((0, 0), (0, nb * block - n)))
    return padded.reshape(dim, nb, block).transpose(1, 0, 2), n


def _cost_block(xb: jax.Array, y: jax.Array, box: jax.Array, periodic: tuple[bool, ...]) -> jax.Array:
    """Squared (minimum-image) distances of a (dim, B) block to (dim, M) points: (B, M)."""
    c = 0.0
    for k, wrap in enumerate(periodic):
        d = xb[k][:, None] - y[k][None, :]
        if wrap:
            d = d - box[k] * jnp.round(d / box[k])
        c = c + d * d
    return c


class _Geometry(NamedTuple):
    box: jax.Array
    periodic: tuple[bool, ...]
    block: int
    kernel_dtype: object  # float32 or float64: the dtype of the N x M part


def mean_cost(x: jax.Array, y: jax.Array, geom: _Geometry, acc_dtype) -> jax.Array:
    """mean_ij C(x_i, y_j) of (dim, N), (dim, M) clouds, without the N x M matrix."""
    xs, n = _blocks(x, geom.block)
    kd = geom.kernel_dtype
    y32, box32 = y.astype(kd), geom.box.astype(kd)

    def rows(xb):
        return jnp.sum(_cost_block(xb.astype(kd), y32, box32, geom.periodic), axis=1).astype(acc_dtype)

    per_row = jax.lax.map(rows, xs).reshape(-1)[:n]
    return jnp.sum(per_row) / (n * y.shape[1])


def softmin(eps: jax.Array, x: jax.Array, y: jax.Array, h: jax.Array, geom: _Geometry) -> jax.Array:
    """-eps * log sum_j exp(h_j - C(x_i, y_j) / eps) for every x_i; x (dim, N), y (dim, M), h (M,)."""
    xs, n = _blocks(x, geom.block)
    kd = geom.kernel_dtype
    y32, box32 = y.astype(kd), geom.box.astype(kd)
    inv_eps32 = (1.0 / eps).astype(kd)
    m = jnp.max(h)
    w = jnp.exp(h - m)
    # a row sum within 1e8 of the kernel dtype's smallest normal has lost digits: recompute it
    log_underflow = math.log(float(jnp.finfo(kd).tiny)) + 8 * math.log(10.0)

    def fast(xb):
        kernel = jnp.exp(-_cost_block(xb.astype(kd), y32, box32, geom.periodic) * inv_eps32)
        s = kernel.astype(w.dtype) @ w
        return m + jnp.log(s)

    def exact(xb):
        z = h[None, :] - _cost_block(xb.astype(kd), y32, box32, geom.periodic).astype(h.dtype) / eps
        return jax.nn.logsumexp(z, axis=1)

    def row_block(xb):
        lse = fast(xb)
        # padded rows are fine either way; redo the block only if a real row underflowed
        return jax.lax.cond(jnp.all(jnp.isfinite(lse) & (lse > m + log_underflow)), lambda: lse, lambda: exact(xb))

    lse = jax.lax.map(row_block, xs).reshape(-1)[:n]
    return -eps * lse


def _marginal_error(f_old: jax.Array, f_new: jax.Array, eps: jax.Array) -> jax.Array:
    """L1 error of the row marginal of the plan built with f_old, given the update f_new = T(g)."""
    return jnp.mean(jnp.abs(1.0 - jnp.exp((f_old - f_new) / eps)))


def _symmetric(eps, z, geom, threshold, max_iter):
    """OT_eps(z, z): averaged fixed-point iteration; returns (value, f, iterations, error).
    (Anderson acceleration of this map takes more iterations, not fewer.)"""
    lw = -jnp.log(z.shape[1])
    t = lambda f: softmin(eps, z, z, lw + f / eps, geom)  # noqa: E731

    def cond(state):
        _, _, it, err = state
        return (err > threshold) & (it < max_iter)

    def body(state):
        f, tf, it, _ = state
        f = 0.5 * (f + tf)
        tf_new = t(f)
        return f, tf_new, it + 1, _marginal_error(f, tf_new, eps)

    f0 = jnp.zeros(z.shape[1], eps.dtype)
    tf0 = t(f0)
    f, tf, it, err = jax.lax.while_loop(cond, body, (f0, tf0, jnp.array(1), _marginal_error(f0, tf0, eps)))
    return jnp.mean(tf) + jnp.mean(f), tf, it, err


def _cross(eps, x, y, f0, g0, geom, threshold, max_iter, momentum):
    """OT_eps(x, y) from (f0, g0) with over-relaxed alternating updates."""
    la, lb = -jnp.log(x.shape[1]), -jnp.log(y.shape[1])

    def cond(state):
        _, _, it, err = state
        return (err > threshold) & (it < max_iter)

    def body(state):
        f, g, it, _ = state
        omega = jnp.where(it < MOMENTUM_START, 1.0, momentum).astype(eps.dtype)
        tf = softmin(eps, x, y, lb + g / eps, geom)
        err = _marginal_error(f, tf, eps)  # row marginal of the plan (f, g), whose columns are exact
        f = (1 - omega) * f + omega * tf
        tg = softmin(eps, y, x, la + f / eps, geom)
        g = (1 - omega) * g + omega * tg
        return f, g, it + 1, err

    f, g, it, err = jax.lax.while_loop(cond, body, (f0, g0, jnp.array(0), jnp.array(jnp.inf, eps.dtype)))
    # the semi-dual: exact c-transform of the last g
    tf = softmin(eps, x, y, lb + g / eps, geom)
    return jnp.mean(tf) + jnp.mean(g), it, err


def _anderson_update(g, gg, hist_g, hist_r, it, memory):
    """One Anderson (type II, Tikhonov-regularised) step of a fixed point g = G(g), given gg = G(g)
    and the last `memory` iterates and residuals: (next g, updated histories)."""
    r = gg - g
    # least squares over the differences to the stored iterates; unfilled slots get gamma = 0
    filled = jnp.arange(memory) < jnp.minimum(it, memory)
    d_r = jnp.where(filled[:, None], r[None] - hist_r, 0.0)
    d_g = jnp.where(filled[:, None], gg[None] - (hist_g + hist_r), 0.0)
    gram = d_r @ d_r.T
    reg = 1e-10 * jnp.trace(gram) + jnp.finfo(g.dtype).tiny
    gamma = jnp.linalg.solve(gram + jnp.diag(jnp.where(filled, reg, 1.0)), d_r @ r)
    g_next = gg - gamma @ d_g
    g_next = jnp.where(jnp.all(jnp.isfinite(g_next)), g_next, gg)  # a singular solve: plain step
    hist_g = jnp.roll(hist_g, 1, axis=0).at[0].set(g)
    hist_r = jnp.roll(hist_r, 1, axis=0).at[0].set(r)
    return g_next, hist_g, hist_r


def _cross_anderson(eps, x, y, g0, geom, threshold, max_iter, memory):
    """OT_eps(x, y) by Anderson acceleration of the fixed point g = G(g), G = (c-transform of y
    from x) o (c-transform of x from y), started from g0.

    Each iteration is one G (two passes, as an alternating Sinkhorn step). The error is the column
    marginal of the plan (T(g), g), whose rows are exact: ott's criterion with the roles swapped.
    The value is the semi-dual at the last evaluated g, so no extra pass is needed."""
    la, lb = -jnp.log(x.shape[1]), -jnp.log(y.shape[1])

    def cond(state):
        it, err = state[5], state[6]
        return (err > threshold) & (it < max_iter)

    def body(state):
        g, _, _, hist_g, hist_r, it, _ = state
        f = softmin(eps, x, y, lb + g / eps, geom)
        gg = softmin(eps, y, x, la + f / eps, geom)
        err = _marginal_error(g, gg, eps)
        g_next, hist_g, hist_r = _anderson_update(g, gg, hist_g, hist_r, it, memory)
        return g_next, g, f, hist_g, hist_r, it + 1, err

    zeros = jnp.zeros((memory, y.shape[1]), eps.dtype)
    init = (g0, g0, jnp.zeros(x.shape[1], eps.dtype), zeros, zeros, jnp.array(0), jnp.array(jnp.inf, eps.dtype))
    _, g, f, _, _, it, err = jax.lax.while_loop(cond, body, init)
    return jnp.mean(f) + jnp.mean(g), it, err


def sinkhorn_divergence_info(
    x: jax.Array,
    y: jax.Array,
    box,
    periodic,
    *,
    epsilon_scale: float = EPSILON_SCALE,
    threshold: float = THRESHOLD,
    max_iterations: int = MAX_ITERATIONS,
    block: int = BLOCK,
    kernel_dtype=None,
    momentum: float = MOMENTUM,
    anderson: int = ANDERSON,
) -> SinkhornInfo:
    """Sinkhorn divergence of clouds x (N, dim) and y (M, dim) with its diagnostics. Jittable;
    `periodic` must be static (a sequence of bools).

    `kernel_dtype` None picks float32 for the kernel when epsilon_scale >= 0.01: its exponents
    C/eps then stay ~O(10) for the terms that matter and float32 costs ~1e-5 of the value
    (measured against ott at 1e-8). Smaller epsilons put the dominant terms at C/eps ~ 100,
    where float32's 24 bits floor the marginal error near 1e-5 and bias the value by percent:
    those run in the accumulation dtype."""
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"Sinkhorn needs two (N, dim) clouds of one dimension, got {x.shape} and {y.shape}")
    if x.shape[0] == 0 or y.shape[0] == 0:
        raise ValueError("Sinkhorn divergence of an empty particle cloud is undefined")
    periodic = tuple(bool(p) for p in periodic)
    if len(periodic) != x.shape[1]:
        raise ValueError(f"periodic has {len(periodic)} axes, the clouds have {x.shape[1]}")
    acc = jnp.promote_types(x.dtype, jnp.float64)  # float64 under x64, else float32
    if kernel_dtype is None:
        kernel_dtype = jnp.float32 if epsilon_scale >= 0.01 else acc
    block = int(min(block, max(x.shape[0], y.shape[0])))
    static = dict(
        epsilon_scale=float(epsilon_scale),
        threshold=float(threshold),
        max_iterations=int(max_iterations),
        block=block,
        kernel_dtype=jnp.dtype(kernel_dtype),
        momentum=float(momentum),
        anderson=int(anderson),
        periodic=periodic,
    )
    try:
        box = tuple(float(b) for b in box)  # concrete: compile once per shape and settings
    except (TypeError, jax.errors.ConcretizationTypeError):
        return _solve(x, y, jnp.asarray(box, acc), **static)  # a traced box: inline
    return _solve_jit(x, y, box, **static)


def _solve(
    x, y, box, *, epsilon_scale, threshold, max_iterations, block, kernel_dtype, momentum, anderson, periodic
) -> SinkhornInfo:
    acc = jnp.promote_types(x.dtype, jnp.float64)
    geom = _Geometry(jnp.asarray(box, acc), periodic, block, kernel_dtype)
    xt, yt = jnp.asarray(x, acc).T, jnp.asarray(y, acc).T
    eps = epsilon_scale * mean_cost(xt, yt, geom, acc)
    # all costs zero (both clouds one and the same point): any epsilon gives 0; avoid 0/0
    eps = jnp.where(eps > 0, eps, 1.0)
    v_xx, f_xx, it_xx, e_xx = _symmetric(eps, xt, geom, threshold, max_iterations)
    v_yy, g_yy, it_yy, e_yy = _symmetric(eps, yt, geom, threshold, max_iterations)
    if anderson:
        v_xy, it_xy, e_xy = _cross_anderson(eps, xt, yt, g_yy, geom, threshold, max_iterations, anderson)
    else:
        v_xy, it_xy, e_xy = _cross(eps, xt, yt, f_xx, g_yy, geom, threshold, max_iterations, momentum)
    div = v_xy - 0.5 * (v_xx + v_yy)
    return SinkhornInfo(div, eps, jnp.stack([it_xy, it_xx, it_yy]), jnp.stack([e_xy, e_xx, e_yy]))


_solve_jit = jax.jit(
    _solve,
    static_argnums=2,
    static_argnames=(
        "epsilon_scale",
        "threshold",
        "max_iterations",
        "block",
        "kernel_dtype",
        "momentum",
        "anderson",
        "periodic",
    ),
)


def sinkhorn_divergence(x: jax.Array, y: jax.Array, box, periodic, **kwargs) -> jax.Array:
    """The divergence alone; see `sinkhorn_divergence_info`."""
    return sinkhorn_divergence_info(x, y, box, periodic, **kwargs).divergence
