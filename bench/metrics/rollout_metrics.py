"""All six metrics of one rollout, per step, on the paper's strides.

MSE (all particles and fluid only) and Chamfer on every predicted frame; Sinkhorn, rho-MAE and
the Dirichlet energy on frames 0, s, 2s, ...; the kinetic energy on the frame pairs (k, k+1) for
k = 0, s, 2s, ... (s = 10 by default, as the paper's 400-step runs). Frame 0 is the first
predicted frame; the input frames are not scored. After a divergence at step k, only frames < k
are scored.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.geometry.box import Geometry
from bench.geometry.dx_lists import DEFAULT_SKIN as DENSITY_SKIN
from bench.geometry.dx_lists import cell_list_fns
from bench.metrics.chamfer import chamfer_distance
from bench.metrics.density import density_and_gradient, density_mae, dirichlet_energy
from bench.metrics.divergence import first_diverged_step
from bench.metrics.kinetic_energy import kinetic_energy_sq_error
from bench.metrics.position import position_mse
from bench.metrics.sinkhorn import THRESHOLD as SINKHORN_THRESHOLD
from bench.metrics.sinkhorn import sinkhorn_divergence_info
from bench.overflow import MAX_REALLOCATIONS, StillOverflowing
from bench.particle_types import FLUID
from bench.sph.space import box_space

_log = logging.getLogger(__name__)

METRICS = ("mse", "mse_fluid", "ekin", "sinkhorn", "rho_mae", "dirichlet", "chamfer")
STRIDED = ("ekin", "sinkhorn", "rho_mae", "dirichlet")


@dataclass(frozen=True)
class MetricConfig:
    stride: int = 10  # for sinkhorn, ekin, rho_mae, dirichlet
    metrics: tuple[str, ...] = METRICS
    sinkhorn_threshold: float = SINKHORN_THRESHOLD

    def __post_init__(self):
        unknown = set(self.metrics) - set(METRICS)
        if unknown:
            raise ValueError(f"unknown metric(s) {sorted(unknown)}; choose from {', '.join(METRICS)}")
        if self.stride < 1:
            raise ValueError(f"metric stride must be >= 1, got {self.stride}")


@dataclass
class TrajectoryMetrics:
    """Per-step series: name -> (steps, values). `diverged_at` None when the rollout stayed sane."""

    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    diverged_at: int | None = None

    def time_mean(self, name: str) -> float:
        _, v = self.series[name]
        return float(np.mean(v)) if len(v) else float("nan")


@functools.lru_cache(maxsize=16)
def _compiled_density_metrics(displacement: Callable, dx: float) -> Callable:
    """(nbrs, r_hat) -> (rho-MAE, Dirichlet energy, nbrs), jitted once per box and dx."""

    @jax.jit
    def f(nbrs, r_hat):
        nbrs = nbrs.update(r_hat)
        rho, grad = density_and_gradient(r_hat, nbrs.idx, displacement)
        return density_mae(rho), dirichlet_energy(grad, dx), nbrs

    return f


class MetricComputer:
    """Resolved once per dataset (box, periodicity, dx, frame time)."""

    def __init__(self, metadata: dict[str, Any], config: MetricConfig = MetricConfig()):
        self.config = config
        g = Geometry.from_metadata(metadata)
        self.dim, self.dx, self.frame_time = g.dim, g.dx, g.frame_time
        self.lower, self.upper = np.asarray(g.lower), np.asarray(g.upper)
        self.box = np.asarray(g.box, dtype=float)
        self.periodic = np.asarray(g.periodic, dtype=bool)
        self.displacement, _ = box_space(tuple(self.box), tuple(self.periodic))
        self.geometry = g.in_dx()
        self._density_nbrs_fn = cell_list_fns(self.geometry, DENSITY_SKIN)
        self._disp_hat, _ = box_space(self.geometry.box, self.geometry.periodic)

    # -- density field (dx units) with its own 3 dx list, re-allocated on overflow
    @property
    def _density_fn(self):
        return _compiled_density_metrics(self._disp_hat, self.dx)

    def density_metrics(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rho-MAE, Dirichlet energy) per frame of frames (K, N, dim)."""
        mae, dirichlet = np.zeros(len(frames)), np.zeros(len(frames))
        nbrs = None
        for k, frame in enumerate(frames):
            r_hat = self.geometry.to_dx(jnp.asarray(frame))
            for _ in range(MAX_REALLOCATIONS):
                if nbrs is None:
                    nbrs = self._density_nbrs_fn.allocate(r_hat)
                m, d, new = self._density_fn(nbrs, r_hat)
                if not bool(new.did_buffer_overflow):
                    break
                nbrs = self._density_nbrs_fn.allocate(r_hat, extra_capacity=8)
            else:
                raise StillOverflowing("density")
            nbrs = new
            mae[k], dirichlet[k] = float(m), float(d)
        return mae, dirichlet

    @functools.cached_property
    def _sinkhorn_fn(self):
        # sinkhorn_divergence_info compiles once per shape and box for all callers; a jit around
        # it here would compile again for every MetricComputer
        box, periodic, thr = tuple(self.box), tuple(bool(p) for p in self.periodic), self.config.sinkhorn_threshold
        return functools.partial(sinkhorn_divergence_info, box=box, periodic=periodic, threshold=thr)

    def sinkhorn(self, pred: np.ndarray, target: np.ndarray) -> np.ndarray:
        out = []
        for p, t in zip(pred, target):
            info = self._sinkhorn_fn(jnp.asarray(p), jnp.asarray(t))
            errors = np.asarray(info.errors)
            if not np.all(errors <= self.config.sinkhorn_threshold):
                # a value is still reported: say how far from converged it is rather than hide it
                _log.warning(
                    "Sinkhorn stopped at its iteration cap with marginal errors %s (threshold %g)",
                    errors,
                    self.config.sinkhorn_threshold,
                )
            out.append(float(info.divergence))
        return np.array(out)

    def chamfer(self, pred: np.ndarray, target: np.ndarray) -> np.ndarray:
        return np.array([chamfer_distance(p, t, self.lower, self.box, self.periodic) for p, t in zip(pred, target)])

    # -- everything for one rollout
    def trajectory(
        self, pred: np.ndarray, target: np.ndarray, ptype: np.ndarray, diverged_at: int | None = None
    ) -> TrajectoryMetrics:
        """pred, target (T, N, dim) predicted and true frames (frame 0 = first prediction)."""
        pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
        if pred.shape != target.shape:
            raise ValueError(f"prediction {pred.shape} and ground truth {target.shape} differ in shape")
        if pred.ndim != 3 or pred.shape[1] == 0:
            raise ValueError(f"no particles to score: frames of shape {pred.shape}; metrics need (T, N >= 1, dim)")
        s, m = self.config.stride, self.config.metrics
        out = TrajectoryMetrics()
        # energy first: it can mark a divergence the rollout did not see (e.g. wrapped in a periodic box)
        e_p, e_t, e_err = (
            np.asarray(a)
            for a in kinetic_energy_sq_error(
                jnp.asarray(pred), jnp.asarray(target), self.displacement, self.frame_time, self.dx, s
            )
        )
        k = first_diverged_step(
            pred, self.lower, self.upper, self.periodic, self.dx, e_p, e_t, s, fluid=np.asarray(ptype) == FLUID
        )
        if diverged_at is not None:
            k = diverged_at if k is None else min(k, diverged_at)
        out.diverged_at = k
        t_end = pred.shape[0] if k is None else k
        steps = np.arange(t_end)
        p, g = pred[:t_end], target[:t_end]
        strided = steps[::s]
        if "mse" in m:
            out.series["mse"] = (steps, np.asarray(position_mse(jnp.asarray(p), jnp.asarray(g), self.displacement)))
        if "mse_fluid" in m:
            fluid = jnp.asarray(np.asarray(ptype) == FLUID)
            out.series["mse_fluid"] = (
                steps,
                np.asarray(position_mse(jnp.asarray(p), jnp.asarray(g), self.displacement, fluid)),
            )
        if "ekin" in m:
            pairs = np.arange(len(e_err)) * s
            keep = pairs + 1 < t_end
            out.series["ekin"] = (pairs[keep], e_err[keep])
            out.series["ekin_pred"] = (pairs[keep], e_p[keep])
            out.series["ekin_true"] = (pairs[keep], e_t[keep])
        if "sinkhorn" in m:
            out.series["sinkhorn"] = (strided, self.sinkhorn(p[::s], g[::s]))
        if "rho_mae" in m or "dirichlet" in m:
            mae, dirichlet = self.density_metrics(p[::s])
            if "rho_mae" in m:
                out.series["rho_mae"] = (strided, mae)
            if "dirichlet" in m:
                out.series["dirichlet"] = (strided, dirichlet)
        if "chamfer" in m:
            out.series["chamfer"] = (steps, self.chamfer(p, g))
        return out
