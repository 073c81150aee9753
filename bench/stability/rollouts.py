"""Stability of relaxed rollouts of a trained model: the largest stable alpha per loop count, long
free-running horizons, and float32 against float64.

A rollout is *stable* when it does not diverge in the sense of bench.metrics (non-finite, out of
the domain, relaxation collapse, kinetic energy 100x the truth's running maximum). Past the end of
the ground truth there is no truth to compare with, so `long_horizon` keeps the walls at their
last true position and checks physics only: finite and in the domain (the rollout itself), the
kinetic energy at most 100x the largest true one, and the density error rho-MAE at most
`RHO_MAE_LIMIT` (the ground truth stays below 0.01).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from bench.case.features import kinematic_mask
from bench.case.simulator import Simulator
from bench.metrics.kinetic_energy import kinetic_energy_sq_error
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig
from bench.relax import RelaxParams

ALPHA_GRID = tuple(float(a) for a in np.geomspace(1e-3, 1.0, 16))  # ratio 1.585 between neighbours
LOOP_COUNTS = (1, 3, 5, 10)
RHO_MAE_LIMIT = 0.1
ENERGY_FACTOR = 100.0


def diverged_step(sim: Simulator, traj: np.ndarray, ptype: np.ndarray, n_steps: int, relax: RelaxParams) -> int | None:
    """The first diverged step of a rollout against the truth, or None (stable over n_steps)."""
    res = sim.rollout(traj, ptype, n_steps, relax)
    if res.diverged_at is not None:
        return int(res.diverged_at)
    mc = _metric_computer(sim)
    target = np.transpose(np.asarray(traj)[:, sim.isl : sim.isl + n_steps], (1, 0, 2))
    return mc.trajectory(res.positions, target, ptype).diverged_at


def _metric_computer(sim: Simulator) -> MetricComputer:
    key = ("stability", 1)
    if key not in sim.metric_computers:
        sim.metric_computers[key] = MetricComputer(sim.metadata, MetricConfig(stride=1, metrics=("mse",)))
    return sim.metric_computers[key]


@dataclass
class AlphaLimit:
    loops: int
    alpha_max: float | None  # None: even the smallest alpha of the grid diverges
    at_grid_top: bool  # True: the largest alpha of the grid is still stable
    evaluated: dict[float, int | None]  # alpha -> diverged step (None = stable)

    def label(self) -> str:
        if self.alpha_max is None:
            return f"< {ALPHA_GRID[0]:.3g}"
        return f">= {self.alpha_max:.3g}" if self.at_grid_top else f"{self.alpha_max:.3g}"


def alpha_limit(sim: Simulator, traj, ptype, n_steps: int, loops: int, grid=ALPHA_GRID) -> AlphaLimit:
    """The largest alpha of `grid` whose rollout stays stable, by bisection (stability assumed
    monotone in alpha, which every evaluated point is recorded to let a reader check)."""
    seen: dict[float, int | None] = {}

    def stable(i: int) -> bool:
        a = grid[i]
        if a not in seen:
            seen[a] = diverged_step(sim, traj, ptype, n_steps, RelaxParams(loops, a))
        return seen[a] is None

    lo, hi = 0, len(grid) - 1
    if not stable(lo):
        return AlphaLimit(loops, None, False, seen)
    if stable(hi):
        return AlphaLimit(loops, grid[hi], True, seen)
    while hi - lo > 1:  # invariant: lo stable, hi unstable
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return AlphaLimit(loops, grid[lo], False, seen)


def extend_with_static_walls(traj: np.ndarray, ptype: np.ndarray, n_frames: int) -> np.ndarray:
    """traj (N, T, dim) padded to n_frames by repeating its last frame: the rollout reads only the
    kinematic particles from it, which must be at rest for the padding to be their truth."""
    traj = np.asarray(traj)
    if n_frames <= traj.shape[1]:
        return traj[:, :n_frames]
    kin = np.asarray(kinematic_mask(jnp.asarray(ptype)))
    if kin.any() and np.abs(traj[kin, -1] - traj[kin, -2]).max() > 0:
        raise ValueError(
            "the kinematic particles move at the end of the trajectory: a free-running rollout "
            "past the ground truth would need their prescribed motion; shorten the horizon"
        )
    pad = np.repeat(traj[:, -1:], n_frames - traj.shape[1], axis=1)
    return np.concatenate([traj, pad], axis=1)


def long_horizon(sim: Simulator, traj, ptype, n_steps: int, relax: RelaxParams) -> dict:
    """A rollout of n_steps (past the truth where it ends): the step at which a physical check
    first fails, and which check."""
    traj = np.asarray(traj)
    n_true = traj.shape[1] - sim.isl
    res = sim.rollout(extend_with_static_walls(traj, ptype, sim.isl + n_steps), ptype, n_steps, relax)
    stop = res.diverged_at if res.diverged_at is not None else n_steps
    mc = _metric_computer(sim)
    pred = jnp.asarray(res.positions[:stop])
    true = jnp.asarray(np.transpose(traj[:, sim.isl : sim.isl + min(n_true, n_steps)], (1, 0, 2)))
    e_true = np.asarray(kinetic_energy_sq_error(true, true, mc.displacement, mc.frame_time, mc.dx, 1)[0])
    e_pred = (
        np.asarray(kinetic_energy_sq_error(pred, pred, mc.displacement, mc.frame_time, mc.dx, 1)[0])
        if stop > 1
        else np.zeros(0)
    )
    e_cap = ENERGY_FACTOR * float(np.max(e_true)) if len(e_true) else math.inf
    reason, step = ("rollout: " + ("diverged" if res.diverged_at is not None else "stable"), res.diverged_at)
    hot = np.nonzero(e_pred > e_cap)[0]
    if len(hot) and (step is None or hot[0] < step):
        reason, step = "kinetic energy > 100x the truth's maximum", int(hot[0])
    rho_step = _first_dense_step(mc, res.positions[:stop], step)
    if rho_step is not None:
        reason, step = f"rho-MAE > {RHO_MAE_LIMIT}", rho_step
    return {
        "n_steps": n_steps,
        "n_true": n_true,
        "diverged_at": step,
        "reason": reason if step is not None else "stable",
    }


def _first_dense_step(mc: MetricComputer, frames: np.ndarray, before: int | None, stride: int = 10) -> int | None:
    """The first frame (every `stride`-th, before `before`) whose rho-MAE exceeds RHO_MAE_LIMIT."""
    end = len(frames) if before is None else min(before, len(frames))
    for k in range(0, end, stride):
        mae, _ = mc.density_metrics(frames[k : k + 1])
        if mae[0] > RHO_MAE_LIMIT:
            return k
    return None


def precision_gap(sim: Simulator, traj, ptype, n_steps: int, relax: RelaxParams) -> dict:
    """The same relaxed rollout in float32 and float64 (the model's parameters are float32 in both;
    the integration, relaxation and metrics change precision): position gap in dx per step, and
    the metrics of each."""
    traj = np.asarray(traj)
    out = {}
    for name, dt in (("float32", np.float32), ("float64", np.float64)):
        res = sim.rollout(traj.astype(dt), ptype, n_steps, relax)
        out[name] = res
    a, b = out["float32"].positions.astype(np.float64), out["float64"].positions
    disp = _metric_computer(sim).displacement
    gap = np.sqrt(np.sum(np.asarray(disp(jnp.asarray(a), jnp.asarray(b))) ** 2, axis=-1)).max(axis=1) / float(
        sim.metadata["dx"]
    )
    mc = MetricComputer(sim.metadata, MetricConfig())
    target = np.transpose(traj[:, sim.isl : sim.isl + n_steps], (1, 0, 2))
    m = {k: mc.trajectory(v.positions, target, ptype) for k, v in out.items()}
    names = [n for n in m["float64"].series if n in ("mse", "sinkhorn", "ekin", "rho_mae", "dirichlet", "chamfer")]
    rel = {
        n: abs(m["float32"].time_mean(n) - m["float64"].time_mean(n)) / max(abs(m["float64"].time_mean(n)), 1e-300)
        for n in names
    }
    return {
        "gap_dx_at": {int(k): float(gap[k]) for k in (0, 9, 99, n_steps - 1) if k < len(gap)},
        "metric_rel_diff": rel,
        "diverged": {k: v.diverged_at for k, v in out.items()},
        "relax_only_gap_dx": _relax_only_gap(sim, out["float64"].positions, traj, ptype, relax),
    }


def _relax_only_gap(sim: Simulator, frames: np.ndarray, traj: np.ndarray, ptype, relax: RelaxParams) -> float | None:
    """max |relax_f32(r) - relax_f64(r)| / dx on the first predicted frame (same input)."""
    if not relax.enabled or not np.isfinite(frames[0]).all():
        return None
    rlx, fn = sim.relaxation(np.asarray(ptype, np.int32), relax.viscous)
    prev = np.asarray(traj)[:, sim.isl - 1]
    outs = []
    for dt in (jnp.float32, jnp.float64):
        r, rp = jnp.asarray(frames[0], dt), jnp.asarray(prev, dt)
        nbrs = rlx.allocate(r, 8)
        o, _ = fn(r, rp, nbrs, jnp.asarray(relax.alpha, dt), jnp.asarray(relax.beta, dt), jnp.int32(relax.loops))
        outs.append(np.asarray(o, np.float64))
    d = np.asarray(_metric_computer(sim).displacement(jnp.asarray(outs[0]), jnp.asarray(outs[1])))
    return float(np.sqrt((d**2).sum(-1)).max() / float(sim.metadata["dx"]))
