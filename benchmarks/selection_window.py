"""Which checkpoint each finished training kept, and which it would keep if its validations ran the
selection rollouts only from a share of the training on (TrainConfig.select_rollouts_from), with
the validation seconds that would save. Replays each train_log.jsonl through the loop's own rule
(bench.train.loop.better_checkpoint); a validation before the share counts as holding nothing.

    python benchmarks/selection_window.py RUNS_DIR [--from 0.5 0.75]

RUNS_DIR: a run store's root (its train/ folders are searched), or any folder above train logs.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from bench.horizon import HorizonOutcome
from bench.train.loop import TRAIN_LOG, better_checkpoint


def validations(log: Path) -> list[dict]:
    with open(log) as f:
        return [e for e in map(json.loads, f) if "val_loss" in e]


def held(entry: dict) -> int:
    if "diverged_step" not in entry:
        return 0
    outcomes = zip(entry["diverged_step"], entry["horizon_mse"], entry["still_mse"])
    return sum(HorizonOutcome(d, m, s).held for d, m, s in outcomes)


def kept(entries: list[dict], step_max: int, share: float) -> tuple[int, int, float]:
    """(step, chunks held, validation MSE) of the checkpoint the loop keeps when the validations
    before share x step_max hold nothing."""
    best = (0, 0, math.inf)
    for e in entries:
        h = held(e) if e["step"] >= share * step_max else 0
        if better_checkpoint(h, e["val_loss"], best[1], best[2]):
            best = (e["step"], h, e["val_loss"])
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs_dir", type=Path)
    ap.add_argument("--from", dest="shares", type=float, nargs="+", default=[0.5, 0.75])
    args = ap.parse_args()
    logs = sorted(args.runs_dir.rglob(TRAIN_LOG))
    if not logs:
        raise SystemExit(f"{args.runs_dir}: no {TRAIN_LOG} below it; give a run store's root")
    print("training | steps | wall s | selection s | kept now | " + " | ".join(f"from {s:g}" for s in args.shares))
    for log in logs:
        entries = validations(log)
        config = json.loads((log.parent / "config.json").read_text()) if (log.parent / "config.json").is_file() else {}
        step_max = int(config.get("step_max", entries[-1]["step"] if entries else 0))
        if not entries or entries[-1]["step"] < step_max:
            continue  # unfinished
        now = kept(entries, step_max, config.get("select_rollouts_from", 0.0))
        eval_s = [b["eval_s"] - a for a, b in zip([0.0] + [e["eval_s"] for e in entries], entries)]
        cells = []
        for share in args.shares:
            step, h, val = kept(entries, step_max, share)
            # what the skipped rollouts cost: a validation's seconds less its share of the 20-step loss
            saved = sum(s for e, s in zip(entries, eval_s) if e["step"] < share * step_max and "diverged_step" in e)
            same = "same" if step == now[0] else f"step {step} (held {h}, val {val:.3g})"
            cells.append(f"{same}, saves <= {saved:.0f} s ({saved / entries[-1]['wall_s']:.0%})")
        print(
            f"{log.parent.name} | {step_max} | {entries[-1]['wall_s']:.0f} | {entries[-1]['eval_s']:.0f} | "
            f"step {now[0]} (held {now[1]}, val {now[2]:.3g}) | " + " | ".join(cells)
        )


if __name__ == "__main__":
    main()
