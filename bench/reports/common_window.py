"""Variant / baseline ratios over the steps both sides held, for the pairs where one diverged.

paper_vs_ours does not compare the time means of a pair in which a rollout diverged (they cover
different steps): a baseline that leaves the domain where the relaxed variant holds reproduces the
stability claim. What the metrics did before that is told here: for every test row paired with its
model's unrelaxed baseline (same scene and model, same training seed) in which either side
diverged, the time mean of each metric over rollout steps 1 .. (the earliest first diverged step
of the pair's trajectories) - 1, per trajectory, then the mean over trajectories, as a ratio per
seed; over the seeds their geometric mean and range.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

METRICS = ("mse", "sinkhorn", "ekin", "rho_mae", "dirichlet")


def seed_window_ratios(frame, label: str, base_label: str) -> list[dict[str, Any]]:
    """Per seed of one scene's rows (`bench.results.load`'s long frame): {'seed', 'last', metric:
    ratio} over steps 1..last, which both rows held on every trajectory; [] where neither diverged."""
    out = []
    for seed in sorted(frame["seed"].unique()):
        v = frame[(frame["label"] == label) & (frame["seed"] == seed)]
        b = frame[(frame["label"] == base_label) & (frame["seed"] == seed)]
        if v.empty or b.empty:
            continue
        firsts = [*v["diverged_step"].dropna(), *b["diverged_step"].dropna()]
        if not firsts:
            continue  # neither diverged: paper_vs_ours compares them over the horizon
        last = int(min(firsts)) - 1
        entry: dict[str, Any] = {"seed": int(seed), "last": last}
        for m in METRICS:
            mv, mb = (x[(x["metric"] == m) & (x["step"] <= last)] for x in (v, b))
            a = mv.groupby("trajectory")["value"].mean().mean()
            c = mb.groupby("trajectory")["value"].mean().mean()
            entry[m] = float(a / c) if c and math.isfinite(a) and math.isfinite(c) else float("nan")
        out.append(entry)
    return out


def common_window_ratios(results: dict[str, Any], runs_dir: str | Path | None = None) -> list[dict[str, Any]]:
    """Every test pair with a divergence on either side: {'scene', 'model', 'label', 'base_label',
    'seeds': [per seed], 'ratio': {metric: geometric mean over seeds}, 'range': {metric: [lo, hi]}}."""
    from bench import results as bench_results

    frame = bench_results.load(results, runs_dir=runs_dir)
    frame = frame[frame["split"] == "test"]
    pairs = []
    for (scene, model), rows in frame.groupby(["scene", "model"]):
        # the paper's ratios are over the model's unrelaxed baseline (GNS for GNS_p, GNS_g, GNS_g,p)
        unrelaxed = rows[(rows["variant"] == "baseline") & (rows["relax_kind"] == "none")]
        if unrelaxed.empty:
            continue
        base_label = unrelaxed["label"].iloc[0]
        for label in sorted(set(rows["label"]) - {base_label}):
            seeds = seed_window_ratios(rows, label, base_label)
            if not seeds:
                continue
            ratio, spread = {}, {}
            for m in METRICS:
                values = [e[m] for e in seeds if e[m] > 0 and math.isfinite(e[m])]
                ratio[m] = float(10 ** np.mean(np.log10(values))) if values else None
                spread[m] = [min(values), max(values)] if values else None
            pairs.append(
                {
                    "scene": scene,
                    "model": model,
                    "label": label,
                    "base_label": base_label,
                    "seeds": seeds,
                    "ratio": ratio,
                    "range": spread,
                }
            )
    return pairs
