"""Variant / baseline ratios over the steps both sides held, where one of them diverged.

    python benchmarks/common_window_ratios.py reports/verdict [--runs-dir runs] [--scene ldc2d]

paper_vs_ours does not compare the time means of a pair where a rollout diverged (they cover
different steps): a baseline that leaves the domain where the relaxed variant holds reproduces the
stability claim. This script says what the metrics do before that: for every pair of a table row
with its model's baseline (same scene, model and variant family, same seed) in which either side
diverged, the time mean of each metric over rollout steps 1 .. (the earliest first diverged step of
the pair's trajectories) - 1, per trajectory, then the mean over trajectories, as a ratio per seed.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from bench import results as bench_results

METRICS = ("mse", "sinkhorn", "ekin", "rho_mae", "dirichlet")


def window_ratios(frame, scene: str, label: str, base_label: str) -> list[dict]:
    """Per seed: {'seed', 'last', metric: ratio} over the steps both rows held."""
    out = []
    rows = frame[frame["scene"] == scene]
    for seed in sorted(rows["seed"].unique()):
        v = rows[(rows["label"] == label) & (rows["seed"] == seed)]
        b = rows[(rows["label"] == base_label) & (rows["seed"] == seed)]
        if v.empty or b.empty:
            continue
        firsts = [*v["diverged_step"].dropna(), *b["diverged_step"].dropna()]
        if not firsts:
            continue  # neither diverged: paper_vs_ours compares them over the horizon
        last = int(min(firsts)) - 1
        entry = {"seed": int(seed), "last": last}
        for m in METRICS:
            mv, mb = (x[(x["metric"] == m) & (x["step"] <= last)] for x in (v, b))
            a = mv.groupby("trajectory")["value"].mean().mean()
            c = mb.groupby("trajectory")["value"].mean().mean()
            entry[m] = a / c if c and math.isfinite(a) and math.isfinite(c) else float("nan")
        out.append(entry)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("reports", help="a chain's report folder (reports/PRESET) or its results.json")
    ap.add_argument("--runs-dir", help="the run store's folder, if not where the results say")
    ap.add_argument("--scene", help="only this scene")
    args = ap.parse_args(argv)
    source = Path(args.reports)
    frame = bench_results.load(source if source.suffix == ".json" else source / "results.json", runs_dir=args.runs_dir)
    frame = frame[frame["split"] == "test"]
    print("| Scene | Ratio | seeds | steps compared | " + " | ".join(METRICS) + " |")
    print("|---|---|---|---|" + "---|" * len(METRICS))
    for (scene, model), rows in frame.groupby(["scene", "model"]):
        if args.scene and scene != args.scene:
            continue
        # the paper's ratios are over the model's unrelaxed baseline (GNS for GNS_p, GNS_g, GNS_g,p)
        unrelaxed = rows[(rows["variant"] == "baseline") & (rows["relax_kind"] == "none")]
        if unrelaxed.empty:
            continue
        base_label = unrelaxed["label"].iloc[0]
        for label in sorted(set(rows["label"]) - {base_label}):
            per_seed = window_ratios(rows, scene, label, base_label)
            if not per_seed:
                continue
            cells = []
            for m in METRICS:
                values = [e[m] for e in per_seed if e[m] > 0 and math.isfinite(e[m])]
                mean = 10 ** np.mean(np.log10(values)) if values else float("nan")
                spread = f" ({min(values):.2g}-{max(values):.2g})" if len(values) > 1 else ""
                cells.append(f"{mean:.3g}{spread}")
            steps = ", ".join(f"1-{e['last']}" for e in per_seed)
            print(f"| {scene} | {label} / {base_label} | {len(per_seed)} | {steps} | " + " | ".join(cells) + " |")
    print(
        "\nEach ratio: the geometric mean over seeds of (variant / baseline), each the mean over test trajectories of "
        "the time mean over the steps compared (range over seeds in brackets)."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
