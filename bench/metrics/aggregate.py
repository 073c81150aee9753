"""Aggregation over trajectories, as the paper's tables: the time mean per trajectory, then the
mean, std and 0.25/0.75 quantiles over trajectories; and per-step curves (mean and quantile band
over the trajectories that reached that step).

A diverged trajectory enters with its time mean up to the divergence; the summary carries the
number of diverged trajectories and the earliest divergence step, so tables can flag it
("diverged@137") instead of averaging in NaN.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from bench.metrics.rollout_metrics import TrajectoryMetrics


def summarize(trajs: Sequence[TrajectoryMetrics]) -> dict[str, dict[str, float]]:
    """metric -> {mean, std, q25, q75, n, values (per trajectory)}; plus "diverged" -> {count,
    first_diverged_step (the earliest rollout step, 1-based, at which a trajectory diverged),
    n_trajectories}."""
    out: dict[str, dict[str, float]] = {}
    names = sorted({k for t in trajs for k in t.series})
    for name in names:
        # per trajectory, in trajectory order (None: not scored or not finite), so two runs on the
        # same test chunks can be compared trajectory by trajectory
        per_traj = [float(t.time_mean(name)) if name in t.series else float("nan") for t in trajs]
        kept = [None if not np.isfinite(v) else v for v in per_traj]
        values = np.array([v for v in per_traj if np.isfinite(v)])
        if values.size == 0:
            out[name] = {"mean": float("nan"), "std": float("nan"), "q25": float("nan"), "q75": float("nan"), "n": 0}
            out[name]["values"] = kept
            continue
        out[name] = {
            "mean": float(values.mean()),
            "std": float(values.std()),
            "q25": float(np.quantile(values, 0.25)),
            "q75": float(np.quantile(values, 0.75)),
            "n": int(values.size),
            "values": kept,
        }
    steps = [t.diverged_at for t in trajs if t.diverged_at is not None]
    first = min(steps) + 1 if steps else None  # diverged_at is an index into the steps
    out["diverged"] = {"count": len(steps), "first_diverged_step": first, "n_trajectories": len(trajs)}
    return out


def per_step_curves(trajs: Sequence[TrajectoryMetrics], name: str) -> dict[str, np.ndarray]:
    """steps, mean, q25, q75 and count per step over the trajectories that have that step."""
    by_step: dict[int, list[float]] = {}
    for t in trajs:
        if name not in t.series:
            continue
        for s, v in zip(*t.series[name]):
            by_step.setdefault(int(s), []).append(float(v))
    steps = np.array(sorted(by_step), dtype=int)
    vals = [np.asarray(by_step[s]) for s in steps]
    return {
        "step": steps,
        "mean": np.array([v.mean() for v in vals]),
        "q25": np.array([np.quantile(v, 0.25) for v in vals]),
        "q75": np.array([np.quantile(v, 0.75) for v in vals]),
        "count": np.array([len(v) for v in vals]),
    }


def first_diverged_step(diverged: dict) -> int | None:
    """The earliest diverged rollout step (1-based) of a summary's "diverged" record; records
    written before it was named so hold "first_step", the 0-based index into the steps."""
    if diverged.get("first_diverged_step") is not None:
        return int(diverged["first_diverged_step"])
    if diverged.get("first_step") is not None:
        return int(diverged["first_step"]) + 1
    return None


def trajectory_diverged_step(entry: dict) -> int | None:
    """The diverged rollout step (1-based) of a summary's per-trajectory entry, None where it held;
    entries written before it was named so hold "diverged_at", the 0-based index into the steps."""
    if "diverged_step" in entry:
        return None if entry["diverged_step"] is None else int(entry["diverged_step"])
    return None if entry.get("diverged_at") is None else int(entry["diverged_at"]) + 1


def metrics_csv_steps(columns) -> int:
    """What to add to a metrics.csv's "step" column to get rollout steps (1-based): files with a
    "frame" column hold them; older ones the 0-based index into the steps."""
    return 0 if "frame" in columns else 1
