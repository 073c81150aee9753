"""Replicate seeds, one after another or vmapped in one jitted step: which trains k seeds faster?

Each seed has its own parameters, optimiser state, batch order and noise; the vmapped step maps
the training step over all of them at once (one compilation, one dispatch per step for k seeds).
Both ways run in this process on the same dataset and recipe, after compilation, so their ratio
is a same-run measurement.

    python benchmarks/seed_batching.py --dataset DATASET [--preset cpu] [--model gns] [--seeds 3] [--steps 20]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--model", default="gns", choices=("gns", "segnn"))
    ap.add_argument("--variant", default="baseline")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=20)
    args = ap.parse_args()

    from bench.data.metadata import load_metadata
    from bench.scenes import scene_from_metadata
    from bench.train.recipes import train_config
    from bench.train.trainer import Trainer

    scene = scene_from_metadata(load_metadata(args.dataset)).name
    trainers = [
        Trainer(train_config(args.preset, args.model, scene, variant=args.variant, seed=s), args.dataset)
        for s in range(args.seeds)
    ]
    states = [t.init_state() for t in trainers]
    t0 = trainers[0]
    fn = t0.fns["train_step"]

    def inputs(t, st, step):
        b = t.batch(step)
        return b.positions, b.particle_type, t.step_keys(st.key, step, len(b.positions))

    # one after another (what k trainings in one process do), each seed's own step
    for t, st in zip(trainers, states):
        t.update(st, t.batch(0), 0)  # compile and size the lists
    jax.block_until_ready([st.params for st in states])
    start = time.perf_counter()
    for step in range(1, args.steps + 1):
        for t, st in zip(trainers, states):
            t.update(st, t.batch(step), 0)
    jax.block_until_ready([st.params for st in states])
    sequential = (time.perf_counter() - start) / args.steps

    # vmapped: parameters, optimiser states, batches and keys stacked over seeds
    nbrs = max((st.nbrs for st in states), key=lambda n: n.idx.shape[1])
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    params, opt = stack([st.params for st in states]), stack([st.opt_state for st in states])
    vstep = jax.jit(
        jax.vmap(fn, in_axes=(0, 0, None, None, 0, 0, 0, None)),
    )

    def vmapped(step, params, opt):
        pos, pt, keys = zip(*(inputs(t, st, step) for t, st in zip(trainers, states)))
        return vstep(params, opt, t0.stats, nbrs, jnp.stack(pos), jnp.stack(pt), jnp.stack(keys), jnp.int32(0))

    params, opt, loss, overflow = vmapped(args.steps + 1, params, opt)  # compile
    jax.block_until_ready(params)
    start = time.perf_counter()
    for step in range(args.steps + 2, 2 * args.steps + 2):
        params, opt, loss, overflow = vmapped(step, params, opt)
    jax.block_until_ready(params)
    batched = (time.perf_counter() - start) / args.steps
    assert not np.any(np.asarray(overflow)), "a neighbour buffer ran short in the vmapped step"
    out = {
        "dataset": args.dataset,
        "model": args.model,
        "seeds": args.seeds,
        "sequential_s_per_step_of_all_seeds": sequential,
        "vmapped_s_per_step_of_all_seeds": batched,
        "vmapped_speedup": sequential / batched,
        "cpu_count": os.cpu_count(),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
