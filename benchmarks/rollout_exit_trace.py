"""Where a rollout leaves a walled domain: roll a checkpoint out on a split's chunks (no
relaxation) and, for each that diverged, follow the fluid particle farthest past a stored wall
layer in the last sane frame over the steps before, beside the truth's same particle.

    python benchmarks/rollout_exit_trace.py RUN/best DATASET [--split test] [--steps 395] [--before 10]

docs/findings.md ("DAM 2D GNS trained 3x longer") has what it showed on the verdict DAM GNS.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # as every bench task runs

from bench.case.simulator import load_simulator  # noqa: E402
from bench.evaluate import split_chunks  # noqa: E402
from bench.particle_types import FLUID  # noqa: E402
from bench.relax import RelaxParams  # noqa: E402

SIDES = ("x-", "x+", "y-", "y+", "z-", "z+")  # per axis: lower wall, upper wall


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("dataset")
    ap.add_argument("--split", default="test")
    ap.add_argument("--steps", type=int, default=395)
    ap.add_argument("--before", type=int, default=10, help="steps shown before the exit")
    args = ap.parse_args(argv)
    sim, _ = load_simulator(args.checkpoint, args.dataset)
    dx = float(sim.metadata["dx"])
    for c, (traj, ptype) in enumerate(split_chunks(args.dataset, args.split, sim.isl, args.steps)):
        res = sim.rollout(traj, ptype, args.steps, RelaxParams())
        if res.diverged_at is None:
            print(f"chunk {c}: held {args.steps} steps")
            continue
        k, fluid = res.diverged_at, np.asarray(ptype) == FLUID
        layer = np.asarray(traj)[~fluid, 0]
        lo, hi = layer.min(axis=0), layer.max(axis=0)  # the stored wall layers' planes per axis
        last = res.positions[max(k - 1, 0)]
        # distance past each layer, in dx, in the order of SIDES
        past = np.concatenate([np.stack([lo[a] - last[:, a], last[:, a] - hi[a]], 1) for a in range(last.shape[1])], 1)
        past = past / dx
        past[~fluid] = -np.inf
        p, side = np.unravel_index(np.argmax(past), past.shape)
        print(
            f"chunk {c}: diverged at step {k + 1} ({res.diverged_how}); particle {p} was {past[p, side]:+.2f} dx "
            f"past the {SIDES[side]} wall layer at step {k}"
        )
        axis, upper = side // 2, side % 2 == 1
        plane = hi[axis] if upper else lo[axis]
        for s in range(max(0, k - args.before), k):
            model, truth = res.positions[s, p], np.asarray(traj)[p, sim.isl + s]
            depth = [(x - plane) / dx * (1 if upper else -1) for x in (model[axis], truth[axis])]
            print(
                f"   step {s + 1}: model ({', '.join(f'{v:.3f}' for v in model)}) "
                f"truth ({', '.join(f'{v:.3f}' for v in truth)}); "
                f"past the layer: model {depth[0]:+.2f} dx, truth {depth[1]:+.2f} dx"
            )


if __name__ == "__main__":
    main()
