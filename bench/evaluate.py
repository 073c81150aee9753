"""Evaluate a learned simulator on a split: rollouts of every chunk, the six metrics, timings.

`evaluate` returns an `Evaluation` (per-trajectory metric series, summary, timings, predicted
positions); `write_evaluation` stores it in a folder, atomically (a temporary sibling folder,
then a rename), so a killed run leaves no half-written result:

    summary.json     config, per-metric mean/std/q25/q75 over trajectories, divergence, timings,
                     still_mse (the position MSE of leaving every particle at its last input position)
    metrics.csv      trajectory, metric, step, value (long format; per-step curves come from here)
    timings.csv      trajectory, step, model_s, relax_s
    rollout.npz      predicted positions, (n_traj, n_steps, N, dim) float32 (optional)
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.atomic import atomic_folder
from bench.case.simulator import Simulator
from bench.data.h5format import read_split
from bench.data.windows import eval_chunks
from bench.horizon import standing_still_mse
from bench.metrics.aggregate import summarize
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig, TrajectoryMetrics
from bench.relax import RelaxParams


@dataclass
class Evaluation:
    split: str
    n_steps: int
    relax: RelaxParams
    metric_config: MetricConfig
    trajectories: list[TrajectoryMetrics] = field(default_factory=list)
    model_s: list[np.ndarray] = field(default_factory=list)
    relax_s: list[np.ndarray] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    wall_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        steps = np.concatenate(self.model_s) if self.model_s else np.zeros(0)
        rel = np.concatenate(self.relax_s) if self.relax_s else np.zeros(0)
        # the first step of every trajectory may include compilation: report the median
        return {
            "split": self.split,
            "n_steps": self.n_steps,
            "relax": self.relax.as_dict(),
            "relax_label": self.relax.label(),
            "metric_stride": self.metric_config.stride,
            "metrics": summarize(self.trajectories),
            "trajectories": [{"trajectory": k, "diverged_at": t.diverged_at} for k, t in enumerate(self.trajectories)],
            "timing": {
                "model_s_per_step_median": float(np.median(steps)) if steps.size else None,
                "relax_s_per_step_median": float(np.median(rel)) if rel.size else None,
                "step_s_median": float(np.median(steps + rel)) if steps.size else None,
                "relax_share": float(np.median(rel) / np.median(steps + rel))
                if steps.size and np.median(steps + rel) > 0
                else None,
            },
            "wall_s": self.wall_s,
            **self.info,
        }


def chunks_of(trajs: list, isl: int, n_steps: int, n_trajs: int = -1) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(positions (N, isl + n_steps, dim), particle_type)] of the evaluation chunks of trajectories
    `trajs` (bench.data.h5format.read_split), the first `n_trajs` of them (-1: all)."""
    chunks = eval_chunks([t.position.shape[0] for t in trajs], isl, n_steps)
    if n_trajs >= 0:
        chunks = chunks[:n_trajs]
    return [
        (
            np.swapaxes(trajs[c.trajectory].position[c.start : c.start + isl + n_steps], 0, 1),
            np.asarray(trajs[c.trajectory].particle_type, np.int32),
        )
        for c in chunks
    ]


def split_chunks(dataset_dir: str | Path, split: str, isl: int, n_steps: int, n_trajs: int = -1):
    """[(positions (N, isl + n_steps, dim), particle_type)] of the split's evaluation chunks."""
    return chunks_of(read_split(dataset_dir, split), isl, n_steps, n_trajs)


def evaluate_split(
    sim: Simulator,
    dataset_dir: str | Path,
    split: str = "test",
    relax: RelaxParams = RelaxParams(),
    n_steps: int = 20,
    n_trajs: int = -1,
    metric_config: MetricConfig = MetricConfig(),
    *,
    walls_first: bool = True,
    keep_positions: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Evaluation:
    t_start = time.perf_counter()
    chunks = split_chunks(dataset_dir, split, sim.isl, n_steps, n_trajs)
    # one MetricComputer per simulator and config: its jitted Sinkhorn/density functions compile once
    cache = sim.metric_computers
    if metric_config not in cache:
        cache[metric_config] = MetricComputer(sim.metadata, metric_config)
    mc = cache[metric_config]
    ev = Evaluation(split, n_steps, relax, metric_config)
    # what a reader of the folder needs to find the truth of trajectory k again: split_chunks(
    # dataset, split, input_seq_length, n_steps, n_trajs)[k]
    ev.info.update({"dataset": str(Path(dataset_dir).resolve()), "input_seq_length": sim.isl, "n_trajs": n_trajs})
    still_config = MetricConfig(stride=1, metrics=("mse",))
    if still_config not in cache:
        cache[still_config] = MetricComputer(sim.metadata, still_config)
    still = [standing_still_mse(cache[still_config], traj, ptype, sim.isl, n_steps) for traj, ptype in chunks]
    # the score of leaving every particle where it is, on these chunks: an MSE_n near it says the model
    # has not learnt the flow, whatever its ratios to other variants say
    ev.info["still_mse"] = float(np.mean(still)) if still else None
    for k, (traj, ptype) in enumerate(chunks):
        res = sim.rollout(traj, ptype, n_steps, relax, walls_first=walls_first)
        truth = np.swapaxes(traj[:, sim.isl : sim.isl + n_steps], 0, 1)
        ev.trajectories.append(mc.trajectory(res.positions, truth, ptype, res.diverged_at))
        ev.model_s.append(res.model_s)
        ev.relax_s.append(res.relax_s)
        if keep_positions:
            ev.positions.append(res.positions.astype(np.float32))
        if progress is not None:
            d = ev.trajectories[-1].diverged_at
            progress(f"trajectory {k + 1}/{len(chunks)}" + (f" diverged@{d}" if d is not None else ""))
    ev.wall_s = time.perf_counter() - t_start
    return ev


def _write_csv(path: Path, header: list[str], rows) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def write_evaluation(ev: Evaluation, folder: str | Path) -> Path:
    """Write the evaluation into `folder` atomically (replacing an older one)."""
    folder = Path(folder)
    with atomic_folder(folder) as tmp:
        write_evaluation_files(ev, tmp)
    return folder


def write_evaluation_files(ev: Evaluation, tmp: Path) -> None:
    """The evaluation's files into an existing (temporary) folder; see write_evaluation."""
    (tmp / "summary.json").write_text(
        json.dumps(finite_or_none(ev.summary()), indent=2, default=_json_default, allow_nan=False) + "\n"
    )
    rows = []
    for k, tm in enumerate(ev.trajectories):
        for name, (steps, values) in tm.series.items():
            rows.extend((k, name, int(s), repr(float(v))) for s, v in zip(steps, values))
    _write_csv(tmp / "metrics.csv", ["trajectory", "metric", "step", "value"], rows)
    rows = [
        (k, t, repr(float(m)), repr(float(r)))
        for k, (ms, rs) in enumerate(zip(ev.model_s, ev.relax_s))
        for t, (m, r) in enumerate(zip(ms, rs))
    ]
    _write_csv(tmp / "timings.csv", ["trajectory", "step", "model_s", "relax_s"], rows)
    if ev.positions:
        np.savez_compressed(tmp / "rollout.npz", positions=np.stack(ev.positions))


def finite_or_none(o):
    """NaN/inf -> None, so summary.json stays strict JSON."""
    if isinstance(o, dict):
        return {k: finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_or_none(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)}")
