"""Rollout time with the two graph-list growth policies, same run, same checkpoint and trajectory.

`bench.case.graph.grow` enlarges only the buffer that ran short (0.5.1). Before, every
overflow grew the cell slots and the pair buffer together, so a model that pushes fluid through
a wall (the particles pile into the clipped edge cells) inflated the pair buffer with padding that
every later step computes. This runs one rollout with each policy (the old one by calling `grow`
without the overflow bits) and reports wall time, re-allocations and the final buffer sizes.
Each policy runs twice: the first pays the compilations of its buffer sizes, the second shows
the steady cost.

    python benchmarks/rollout_grow_policy.py --checkpoint runs/train/cpu/dam2d_gns_g-<key>/best \
        --dataset datasets/cpu/2D_DAM_1622_0.8kevery50 [--split valid] [--steps 195]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from bench.case import graph as nb
from bench.case.simulator import load_simulator
from bench.evaluate import split_chunks


def run(sim, traj, ptype, steps: int, policy: str) -> dict:
    real_grow = nb.grow
    sizes = []

    def grow(spec, old, r, growth=nb.GROWTH, short=None):
        new = real_grow(spec, old, r, growth, short=None if policy == "both buffers" else short)
        sizes.append(nb.capacity(new))
        return new

    nb.grow = grow
    try:
        t0 = time.perf_counter()
        res = sim.rollout(traj, ptype, steps)
        wall = time.perf_counter() - t0
    finally:
        nb.grow = real_grow
    return {
        "wall_s": wall,
        "reallocations": res.reallocations,
        "final": sizes[-1] if sizes else None,
        "median_step_ms": 1e3 * float(np.median(res.model_s)),
        "diverged_at": res.diverged_at,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--split", default="valid")
    ap.add_argument("--steps", type=int, default=195)
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)  # as every bench task
    sim, _ = load_simulator(args.checkpoint, args.dataset)
    traj, ptype = split_chunks(args.dataset, args.split, sim.isl, args.steps, 1)[0]
    first = nb.capacity(nb.allocate(sim.graph, traj[:, sim.isl - 1]))
    print(f"first list: {first}")
    results = {}
    for policy in ("both buffers", "short buffer only"):
        for rep in (1, 2):
            r = run(sim, traj, ptype, args.steps, policy)
            results[(policy, rep)] = r
            print(
                f"{policy:18s} run {rep}: {r['wall_s']:6.1f} s, {r['reallocations']} re-allocations, final "
                f"{r['final']}, "
                f"median step {r['median_step_ms']:.1f} ms, diverged at {r['diverged_at']}"
            )
    for rep in (1, 2):
        ratio = results[("both buffers", rep)]["wall_s"] / results[("short buffer only", rep)]["wall_s"]
        print(f"run {rep}: both-buffers / short-only wall = {ratio:.2f}")


if __name__ == "__main__":
    main()
