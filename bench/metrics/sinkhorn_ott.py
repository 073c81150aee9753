"""The Sinkhorn divergence through ott-jax: the reference that `bench.metrics.sinkhorn` is checked against.

As the paper (LagrangeBench's metric on ott-jax 0.4): uniform weights 1/N, squared Euclidean cost
with the minimum image along periodic axes, entropic regulariser epsilon = 0.05 * mean(C_xy)
shared by the xy, xx and yy problems, convergence threshold 1e-4;
divergence = OT_eps(x, y) - (OT_eps(x, x) + OT_eps(y, y)) / 2.

Unlike LagrangeBench, which materialises three dense N x N cost matrices (1-2.6 GB at N = 8000),
the geometry is an online `PointCloud`: costs are recomputed in row blocks of `batch_size`, so
memory grows as N * batch_size. (Newer ott defaults to 0.05 * std(C); we pass the mean
convention explicitly.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ott.utils
from ott.geometry import costs, pointcloud
from ott.tools import sinkhorn_divergence as ott_divergence


def _fix_ott_online_batching() -> None:
    """ott-jax 0.6.0 (the latest release) breaks every online PointCloud on jax >= 0.9: its
    `batched_vmap` asks `jax.interpreters.batching.is_vmappable`, which jax 0.9 removed from the
    public module (ott-jax/ott#700, fixed upstream in #701, not released). The private submodule
    still has it; point ott at that module, as the upstream fix does. No-op once ott is fixed."""
    if not hasattr(ott.utils.batching, "is_vmappable"):
        import jax._src.interpreters.batching as private_batching

        ott.utils.batching = private_batching


_fix_ott_online_batching()

EPSILON_SCALE = 0.05
THRESHOLD = 1e-4  # what the metric used before the fused solver
DEFAULT_BATCH = 1024


@jax.tree_util.register_pytree_node_class
class PeriodicSqEuclidean(costs.CostFn):
    """|d(x, y)|^2 with the minimum image along the axes where `periodic` is 1."""

    def __init__(self, box: jax.Array, periodic: jax.Array):
        self.box = jnp.asarray(box)
        self.periodic = jnp.asarray(periodic)

    def __call__(self, x: jax.Array, y: jax.Array) -> jax.Array:
        d = x - y
        d = jnp.where(self.periodic > 0, d - self.box * jnp.round(d / self.box), d)
        return jnp.sum(d * d, axis=-1)

    def tree_flatten(self):
        return (self.box, self.periodic), None

    @classmethod
    def tree_unflatten(cls, aux_data, children):
        del aux_data
        return cls(*children)


def sinkhorn_divergence_ott(
    x: jax.Array,
    y: jax.Array,
    box,
    periodic,
    *,
    epsilon_scale: float = EPSILON_SCALE,
    threshold: float = THRESHOLD,
    batch_size: int | None = DEFAULT_BATCH,
) -> jax.Array:
    """Sinkhorn divergence of two clouds (N, dim), (M, dim). Jittable; `batch_size=None` is dense."""
    cost = PeriodicSqEuclidean(jnp.asarray(box, x.dtype), jnp.asarray(periodic, x.dtype))
    n = max(x.shape[0], y.shape[0])
    batch = None if batch_size is None or batch_size >= n else int(batch_size)
    # explicit weights: ott's defaults are float64 under jax_enable_x64 and clash with float32 clouds
    a = jnp.full(x.shape[0], 1.0 / x.shape[0], x.dtype)
    b = jnp.full(y.shape[0], 1.0 / y.shape[0], x.dtype)
    div, _ = ott_divergence.sinkhorn_divergence(
        pointcloud.PointCloud,
        x,
        y,
        a=a,
        b=b,
        cost_fn=cost,
        batch_size=batch,
        epsilon=epsilon_scale,
        relative_epsilon="mean",
        share_epsilon=True,
        solve_kwargs={"threshold": threshold},
    )
    return div
