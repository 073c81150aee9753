"""What the relaxation does to the ground truth itself: the oracle model (the true acceleration of
every step) rolled out with a relaxation setting, two ways.

- teacher forcing: every step starts from the true window, so each frame is the relaxation applied
  to one true frame (one step's damage);
- free running: the oracle's accelerations integrated from the rollout's own (relaxed) window, so
  the relaxation's displacements accumulate as they would under a perfect model.

Without relaxation both reproduce the truth to round-off (tests/test_rollout.py). Per setting and
mode: the position drift from the truth (RMS and max over fluid particles, in dx), the density
error (rho-MAE, the truth's own beside it), fluid particles nearer a wall particle than half a dx
(crossing into the wall) and beyond the stored wall layer (leaked), and the first diverged step.
If the truth drifts or leaks under a setting, a model relaxed with that setting cannot hold it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from bench.case.config import CaseConfig
from bench.case.learned_case import LearnedCase
from bench.case.simulator import OracleModel, Simulator, oracle_params_for_step
from bench.data.h5format import read_split
from bench.metrics.divergence import outside_walls
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig
from bench.particle_types import FLUID
from bench.relax import RelaxParams

NEAR_WALL_DX = 0.5  # a fluid particle this close to a wall particle has crossed into the wall


@dataclass
class TruthRelaxation:
    setting: str  # RelaxParams.label()
    mode: str  # "teacher forcing" | "free running"
    n_steps: int
    drift_rms_dx: float  # RMS over steps and fluid particles of |x - truth| / dx
    drift_max_dx: float
    rho_mae: float  # time mean of the relaxed frames' density error
    rho_mae_truth: float  # the same of the true frames
    near_wall: int  # the most fluid particles within NEAR_WALL_DX dx of a wall particle in one frame
    near_wall_truth: int
    leaked: int  # the most fluid particles beyond the stored wall layer in one frame
    diverged_at: int | None


def oracle_simulator(dataset: str | Path) -> Simulator:
    """A Simulator of `dataset` whose model returns the ground truth's acceleration (the `_g`
    treatment where the scene has a force, so the force is added back as in a `_g` rollout)."""
    from bench.data.metadata import load_metadata
    from bench.scenes import scene_from_metadata

    scene = scene_from_metadata(load_metadata(dataset))
    variant = "g" if scene is not None and scene.has_external_force else "baseline"
    case = LearnedCase.resolve(CaseConfig(variant=variant, noise_std=0.0), dataset)
    return Simulator(
        OracleModel(), None, case.stats, case.fcfg, case.graph, case.force, case.metadata, case.scene, case.isl
    )


def _near_wall(frames: np.ndarray, walls: np.ndarray, fluid: np.ndarray, dx: float) -> int:
    """The most fluid particles, over frames, within NEAR_WALL_DX dx of a wall particle of that frame."""
    if not walls.any():
        return 0
    worst = 0
    for frame in frames:
        if not np.isfinite(frame).all():
            break
        tree = cKDTree(frame[walls])
        d, _ = tree.query(frame[fluid], k=1, distance_upper_bound=NEAR_WALL_DX * dx)
        worst = max(worst, int(np.isfinite(d).sum()))
    return worst


def truth_under_relaxation(
    dataset: str | Path,
    settings: Sequence[RelaxParams],
    split: str = "test",
    n_trajs: int = 1,
    n_steps: int | None = None,
) -> list[TruthRelaxation]:
    """The checks of the module docstring for each setting, on the first n_trajs trajectories of
    the split (the results of each setting and mode pooled over them: means of the means, the
    largest counts, the earliest divergence)."""
    sim = oracle_simulator(dataset)
    md = sim.metadata
    dx = float(md["dx"])
    bounds = np.asarray(md["bounds"], float)
    lower, upper = bounds[:, 0], bounds[:, 1]
    periodic = np.asarray(sim.geometry.periodic)
    trajs = read_split(dataset, split)[:n_trajs]
    if not trajs:
        raise ValueError(f"{dataset}: the {split} split holds no trajectory")
    mc = MetricComputer(md, MetricConfig(stride=1, metrics=("mse", "rho_mae")))
    out = []
    for relax in settings:
        for mode in ("teacher forcing", "free running"):
            pooled = []
            for traj in trajs:
                pos = np.swapaxes(traj.position, 0, 1).astype(np.float64)  # (N, T, dim)
                steps = pos.shape[1] - sim.isl if n_steps is None else min(n_steps, pos.shape[1] - sim.isl)
                ptype = np.asarray(traj.particle_type)
                res = sim.rollout(
                    pos,
                    ptype,
                    steps,
                    relax,
                    params_for_step=oracle_params_for_step(sim, pos),
                    teacher_forcing=mode == "teacher forcing",
                )
                truth = np.swapaxes(pos[:, sim.isl : sim.isl + steps], 0, 1)
                fluid = ptype == FLUID
                n_ok = steps if res.diverged_at is None else int(res.diverged_at)
                got, ref = res.positions[:n_ok], truth[:n_ok]
                drift = np.linalg.norm(got[:, fluid] - ref[:, fluid], axis=-1) / dx
                tm = mc.trajectory(res.positions, truth, ptype, res.diverged_at)
                tt = mc.trajectory(truth, truth, ptype)
                pooled.append(
                    (
                        float(np.sqrt(np.mean(drift**2))) if drift.size else float("nan"),
                        float(drift.max()) if drift.size else float("nan"),
                        float(np.nanmean(tm.series["rho_mae"][1])),
                        float(np.nanmean(tt.series["rho_mae"][1])),
                        _near_wall(got, ~fluid, fluid, dx),
                        _near_wall(ref, ~fluid, fluid, dx),
                        int(outside_walls(got, lower, upper, periodic, dx, fluid).sum()) if n_ok else 0,
                        res.diverged_at if res.diverged_at is not None else tm.diverged_at,
                        steps,
                    )
                )
            cols = list(zip(*pooled))
            diverged = [d for d in cols[7] if d is not None]
            out.append(
                TruthRelaxation(
                    setting=relax.label(),
                    mode=mode,
                    n_steps=min(cols[8]),
                    drift_rms_dx=float(np.mean(cols[0])),
                    drift_max_dx=float(np.max(cols[1])),
                    rho_mae=float(np.mean(cols[2])),
                    rho_mae_truth=float(np.mean(cols[3])),
                    near_wall=int(max(cols[4])),
                    near_wall_truth=int(max(cols[5])),
                    leaked=int(max(cols[6])),
                    diverged_at=min(diverged) if diverged else None,
                )
            )
    return out


def markdown(rows: Sequence[TruthRelaxation], dataset: str | Path) -> str:
    head = (
        "| setting | mode | steps | drift RMS [dx] | drift max [dx] | rho-MAE | rho-MAE truth | "
        f"fluid < {NEAR_WALL_DX} dx of a wall | same, truth | beyond the walls | diverged at |"
    )
    lines = [f"## The ground truth under relaxation ({Path(dataset).name})", "", head, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r.setting} | {r.mode} | {r.n_steps} | {r.drift_rms_dx:.3g} | {r.drift_max_dx:.3g} | "
            f"{r.rho_mae:.3g} | {r.rho_mae_truth:.3g} | {r.near_wall} | {r.near_wall_truth} | {r.leaked} | "
            f"{'held' if r.diverged_at is None else f'step {r.diverged_at + 1}'} |"
        )
    lines += [
        "",
        "diverged at: the rollout's first diverged step (1-based; non-finite, or a fluid particle through the wall; "
        "the log names which); the rollout stops there, so the drift, the wall counts and 'beyond the "
        "walls' cover the frames before it.",
    ]
    return "\n".join(lines) + "\n"
