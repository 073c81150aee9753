"""Evaluate a learned simulator on a split: rollouts of every chunk, the six metrics, timings.

`evaluate` returns an `Evaluation` (per-trajectory metric series, summary, timings, predicted
positions); `write_evaluation` stores it in a folder, atomically (a temporary sibling folder,
then a rename), so a killed run leaves no half-written result:

    summary.json     config, per-metric mean/std/q25/q75 over trajectories, divergence, timings,
                     still_mse (the position MSE of leaving every particle at its last input position)
    metrics.csv      trajectory, metric, step, frame, value (long format; per-step curves come from here)
    timings.csv      trajectory, step, frame, model_s, relax_s
    rollout.npz      the predictions with what they are compared with (optional): positions and truth
                     (n_traj, n_steps, N, dim) float32, last_input (n_traj, N, dim), particle_type
                     (n_traj, N), step (n_steps,), frame and time (n_traj, n_steps),
                     dataset_trajectory (n_traj,)

One numbering in every file: rollout step k = 1..n_steps is the k-th predicted frame (step 0 is the
last input frame); its dataset frame is its index in dataset trajectory `dataset_trajectory`
(the first frame of its evaluation chunk + input_seq_length - 1 + k), and its time is frame *
dt * write_every. summary.json's "diverged_step" and "first_diverged_step" are rollout steps.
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
from bench.data.windows import Window, eval_chunks
from bench.frame_kinematics import frame_time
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
    # per trajectory: its dataset trajectory and the dataset frame of step 1
    windows: list[tuple[int, int]] = field(default_factory=list)
    # what rollout.npz keeps beside the predictions (with the positions only)
    truths: list[np.ndarray] = field(default_factory=list)
    last_inputs: list[np.ndarray] = field(default_factory=list)
    particle_types: list[np.ndarray] = field(default_factory=list)
    frame_time: float | None = None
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
            "trajectories": [
                {
                    "trajectory": k,
                    **self._window(k),
                    "diverged_step": None if t.diverged_at is None else t.diverged_at + 1,
                }
                for k, t in enumerate(self.trajectories)
            ],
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

    def _window(self, k: int) -> dict[str, int]:
        if k >= len(self.windows):
            return {}
        trajectory, first = self.windows[k]
        return {"dataset_trajectory": int(trajectory), "first_frame": int(first)}

    def frame(self, k: int, index: int) -> int | str:
        """The dataset frame of step index+1 of trajectory k ("" where the window is not known)."""
        return self.windows[k][1] + index if k < len(self.windows) else ""


def chunks_of(trajs: list, isl: int, n_steps: int, n_trajs: int = -1) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(positions (N, isl + n_steps, dim), particle_type)] of the evaluation chunks of trajectories
    `trajs` (bench.data.h5format.read_split), the first `n_trajs` of them (-1: all)."""
    chunks = chunk_windows([t.position.shape[0] for t in trajs], isl, n_steps, n_trajs)
    return [
        (
            np.swapaxes(trajs[c.trajectory].position[c.start : c.start + isl + n_steps], 0, 1),
            np.asarray(trajs[c.trajectory].particle_type, np.int32),
        )
        for c in chunks
    ]


def chunk_windows(lengths: list[int], isl: int, n_steps: int, n_trajs: int = -1) -> list[Window]:
    """Where the evaluation chunks of trajectories of these lengths lie, the first `n_trajs` (-1: all)."""
    chunks = eval_chunks(lengths, isl, n_steps)
    return chunks if n_trajs < 0 else chunks[:n_trajs]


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
    trajs = read_split(dataset_dir, split)
    chunks = chunks_of(trajs, sim.isl, n_steps, n_trajs)
    windows = chunk_windows([t.position.shape[0] for t in trajs], sim.isl, n_steps, n_trajs)
    # one MetricComputer per simulator and config: its jitted Sinkhorn/density functions compile once
    cache = sim.metric_computers
    if metric_config not in cache:
        cache[metric_config] = MetricComputer(sim.metadata, metric_config)
    mc = cache[metric_config]
    ev = Evaluation(split, n_steps, relax, metric_config)
    ev.windows = [(w.trajectory, w.start + sim.isl) for w in windows]
    ev.frame_time = frame_time(sim.metadata)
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
        # a diverged rollout stops: the steps it never ran are not times of zero
        ran = n_steps if res.diverged_at is None else res.diverged_at + 1
        ev.model_s.append(res.model_s[:ran])
        ev.relax_s.append(res.relax_s[:ran])
        if keep_positions:
            ev.positions.append(res.positions.astype(np.float32))
            ev.truths.append(truth.astype(np.float32))
            ev.last_inputs.append(traj[:, sim.isl - 1].astype(np.float32))
            ev.particle_types.append(np.asarray(ptype, np.int32))
        if progress is not None:
            d = ev.trajectories[-1].diverged_at
            progress(f"trajectory {k + 1}/{len(chunks)}" + (f" diverged at step {d + 1}" if d is not None else ""))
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
    # the series hold 0-based indices into the steps: step = index + 1
    rows = []
    for k, tm in enumerate(ev.trajectories):
        for name, (steps, values) in tm.series.items():
            rows.extend((k, name, int(s) + 1, ev.frame(k, int(s)), repr(float(v))) for s, v in zip(steps, values))
    _write_csv(tmp / "metrics.csv", ["trajectory", "metric", "step", "frame", "value"], rows)
    rows = [
        (k, t + 1, ev.frame(k, t), repr(float(m)), repr(float(r)))
        for k, (ms, rs) in enumerate(zip(ev.model_s, ev.relax_s))
        for t, (m, r) in enumerate(zip(ms, rs))
    ]
    _write_csv(tmp / "timings.csv", ["trajectory", "step", "frame", "model_s", "relax_s"], rows)
    if ev.positions:
        np.savez_compressed(tmp / "rollout.npz", **rollout_arrays(ev))


def rollout_arrays(ev: Evaluation) -> dict[str, np.ndarray]:
    """rollout.npz's arrays: the predictions, and (where the evaluation kept them) the truth, the
    last input frame, the particle types and the numbering of the steps."""
    positions = np.stack(ev.positions)
    out = {"positions": positions, "step": np.arange(1, positions.shape[1] + 1, dtype=np.int32)}
    if len(ev.truths) == len(ev.positions):
        out.update(
            truth=np.stack(ev.truths),
            last_input=np.stack(ev.last_inputs),
            particle_type=np.stack(ev.particle_types),
        )
    if len(ev.windows) == len(ev.positions):
        frames = np.array([[first + i for i in range(positions.shape[1])] for _, first in ev.windows], np.int32)
        out.update(frame=frames, dataset_trajectory=np.array([t for t, _ in ev.windows], np.int32))
        if ev.frame_time is not None:
            out["time"] = frames * ev.frame_time
    return out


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
