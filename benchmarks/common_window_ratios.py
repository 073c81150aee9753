"""Variant / baseline ratios over the steps both sides held, where one of them diverged.

    python benchmarks/common_window_ratios.py reports/verdict [--runs-dir runs] [--scene ldc2d]

The chain's paper_vs_ours shows these ratios beside its stability verdicts (bench/reports/
common_window.py computes them); this prints them for every metric, seed by seed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.reports.common_window import METRICS, common_window_ratios


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("reports", help="a chain's report folder (reports/PRESET) or its results.json")
    ap.add_argument("--runs-dir", help="the run store's folder, if not where the results say")
    ap.add_argument("--scene", help="only this scene")
    args = ap.parse_args(argv)
    source = Path(args.reports)
    results = json.loads((source if source.suffix == ".json" else source / "results.json").read_text())
    print("| Scene | Ratio | seeds | steps compared | " + " | ".join(METRICS) + " |")
    print("|---|---|---|---|" + "---|" * len(METRICS))
    for pair in common_window_ratios(results, args.runs_dir):
        if args.scene and pair["scene"] != args.scene:
            continue
        cells = []
        for m in METRICS:
            mean, spread = pair["ratio"][m], pair["range"][m]
            if mean is None:
                cells.append("n/a")
                continue
            cells.append(f"{mean:.3g}" + (f" ({spread[0]:.2g}-{spread[1]:.2g})" if len(pair["seeds"]) > 1 else ""))
        steps = ", ".join(f"1-{e['last']}" for e in pair["seeds"])
        print(
            f"| {pair['scene']} | {pair['label']} / {pair['base_label']} | {len(pair['seeds'])} | {steps} | "
            + " | ".join(cells)
            + " |"
        )
    print(
        "\nEach ratio: the geometric mean over seeds of (variant / baseline), each the mean over test trajectories of "
        "the time mean over the steps compared (range over seeds in brackets)."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
