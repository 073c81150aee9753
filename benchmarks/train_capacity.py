"""Training step time against the neighbour-list capacity multiplier, same run, same data.

The trainer grows its list on an overflow and redoes the step, so the multiplier only sets how many
padded edge slots every message-passing layer computes; this measures what that padding costs
(LagrangeBench uses 2.0 on the walled scenes, 1.25 elsewhere).

    python benchmarks/train_capacity.py [--data-dir datasets] [--steps 40] [--multipliers 2.0,1.25]
    # cpu-preset models (GNS-5-64, SEGNN-3-32) on the cpu datasets of dam2d and ldc3d
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from bench.data.assemble import dataset_path
from bench.scenes import SCENES
from bench.train.recipes import train_config
from bench.train.trainer import Trainer


def step_time(dataset: Path, scene: str, model: str, multiplier: float, steps: int) -> dict:
    base = train_config("cpu", model, scene)
    config = dataclasses.replace(
        base,
        capacity_multiplier=multiplier,
        step_max=0,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
    )
    trainer = Trainer(config, str(dataset))
    state = trainer.init_state()
    for s in range(3):  # compile and settle the list capacity
        trainer.update(state, trainer.batch(s), 0)
    jax.block_until_ready(state.params)
    t0 = time.perf_counter()
    for s in range(3, 3 + steps):
        trainer.update(state, trainer.batch(s), 0)
    jax.block_until_ready(state.params)
    receivers = np.asarray(state.nbrs.idx[1])
    n = int(state.nbrs.reference_position.shape[0])  # padding slots hold index N
    return {
        "ms_per_step": (time.perf_counter() - t0) / steps * 1e3,
        "slots": int(receivers.size),
        "edges": int((receivers < n).sum()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", default="datasets")
    ap.add_argument("--scenes", default="dam2d,ldc3d")
    ap.add_argument("--models", default="gns,segnn")
    ap.add_argument("--multipliers", default="2.0,1.25")
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args()
    mults = [float(m) for m in args.multipliers.split(",")]
    print("| scene | model | multiplier | edge slots | real edges | ms/step | speed-up vs first |")
    print("|---|---|---|---|---|---|---|")
    for scene in args.scenes.split(","):
        dataset = dataset_path(Path(args.data_dir), SCENES[scene], "cpu")
        for model in args.models.split(","):
            first = None
            for m in mults:
                r = step_time(dataset, scene, model, m, args.steps)
                first = first or r["ms_per_step"]
                print(
                    f"| {scene} | {model} | {m} | {r['slots']} | {r['edges']} | {r['ms_per_step']:.1f} | "
                    f"{first / r['ms_per_step']:.2f}x |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
