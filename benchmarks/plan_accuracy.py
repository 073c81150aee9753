"""How far `bench plan`'s cost estimates are from the measured walls of a finished `bench run all`.

    python benchmarks/plan_accuracy.py --preset cpu --runs-dir runs --data-dir datasets [--scenes tgv3d,rpf3d]

Per stage: the plan's estimated total, the measured total (finished - started of every done record
in the store, the same records the plan lists) and their ratio; per training, both figures. The
constants in bench/harness/cost.py are fitted so that these ratios are near 1 on this machine.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

from bench.harness.plan import plan
from bench.harness.spec import load_benchmark_spec
from bench.harness.store import RunStore


def stage_of(record) -> str:
    c = record.config
    if record.kind == "generate":
        return "datasets"
    if record.kind == "train":
        return "train"
    return "tune" if c.get("split") == "valid" else "evaluate"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--runs-dir", default="runs")
    ap.add_argument("--data-dir", default="datasets")
    ap.add_argument(
        "--scenes", help="comma-separated scenes, as the run's `bench run all --scenes` (default: the spec's)"
    )
    args = ap.parse_args()
    spec = load_benchmark_spec(args.preset, scenes=args.scenes.split(",") if args.scenes else None)
    entries = plan(spec, args.runs_dir, args.data_dir)
    store = RunStore(args.runs_dir)
    measured: dict[str, float] = defaultdict(float)
    for r in store.records():
        if r.status == "done" and r.wall_s is not None and r.config.get("scene") in spec.scenes:
            measured[stage_of(r)] += r.wall_s
    estimated: dict[str, float] = defaultdict(float)
    for e in entries:
        stage = e["stage"].split()[0]
        stage = "evaluate" if stage == "timing" else stage  # the store does not tell timing runs apart
        estimated[stage] += e["est_s"]
        if e["stage"] == "train" and e["key"]:
            r = store.get(e["key"])
            if r is not None and r.status == "done" and r.wall_s is not None:
                wall = r.wall_s
                print(
                    f"  {e['run']:55s} estimated {e['est_s']:6.0f} s  measured {wall:6.0f} s  ratio "
                    f"{wall / e['est_s']:.2f}"
                )
    print(f"\n{'stage':10s} {'estimated':>10s} {'measured':>10s} {'measured/estimated':>19s}")
    for stage in ("datasets", "train", "tune", "evaluate"):
        est, got = estimated.get(stage, 0.0), measured.get(stage, 0.0)
        print(f"{stage:10s} {est / 60:9.1f}m {got / 60:9.1f}m {got / est if est else float('nan'):19.2f}")
    print(json.dumps({"estimated_s": estimated, "measured_s": measured}))


if __name__ == "__main__":
    main()
