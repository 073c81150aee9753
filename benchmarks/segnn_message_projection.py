"""SEGNN's first message product projected at the nodes against the edge concatenation built first.

Same model, same parameters, same graph: one jitted training step (forward, backward) and one
inference step of SEGNN-L-U (default SEGNN-10-64) on a random 2D particle graph of N particles
with about `--degree` neighbours each, float32, the two variants timed interleaved in one process
so that a busy machine slows both alike. Reports medians and the ratio gather-first / node-level.

    python benchmarks/segnn_message_projection.py [--n 2500] [--degree 20] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from bench.models.segnn import segnn_for


def random_graph(n: int, degree: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    senders = rng.integers(0, n, n * degree)
    receivers = rng.integers(0, n, n * degree)
    disp = rng.normal(size=(n * degree, 2)).astype(np.float32) * 0.05
    return {
        "vel_hist": jnp.asarray(rng.normal(size=(n, 10)).astype(np.float32)),
        "rel_disp": jnp.asarray(disp),
        "rel_dist": jnp.asarray(np.linalg.norm(disp, axis=1, keepdims=True)),
        "senders": jnp.asarray(senders, jnp.int32),
        "receivers": jnp.asarray(receivers, jnp.int32),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2500)
    ap.add_argument("--degree", type=int, default=20)
    ap.add_argument("--latent", type=int, default=64)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args(argv)
    feats = random_graph(args.n, args.degree)
    ptype = jnp.zeros(args.n, jnp.int32)
    node_level = segnn_for(2, scalar_units=args.latent, num_mp_steps=args.layers)
    gather_first = node_level.clone(node_level_messages=False)
    params = node_level.init(jax.random.PRNGKey(0), feats, ptype)
    target = jnp.zeros((args.n, 2), jnp.float32)

    def steps(model):
        # the graph is an argument, not a closed-over constant XLA would fold
        def loss(p, f):
            return jnp.mean((model.apply(p, f, ptype)["acc"] - target) ** 2)

        train = jax.jit(jax.value_and_grad(loss))
        infer = jax.jit(lambda p, f: model.apply(p, f, ptype)["acc"])
        jax.block_until_ready(train(params, feats))
        jax.block_until_ready(infer(params, feats))
        return {
            "train": lambda: jax.block_until_ready(train(params, feats)),
            "infer": lambda: jax.block_until_ready(infer(params, feats)),
        }

    variants = {"node_level": steps(node_level), "gather_first": steps(gather_first)}
    times = {v: {k: [] for k in ("train", "infer")} for v in variants}
    for _ in range(args.repeats):
        for v, fns in variants.items():
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                times[v][k].append(time.perf_counter() - t0)
    med = {v: {k: float(np.median(t)) for k, t in d.items()} for v, d in times.items()}
    report = {
        "n": args.n,
        "edges": args.n * args.degree,
        "model": f"SEGNN-{args.layers}-{args.latent}",
        "median_s": med,
        "ratio_gather_first_over_node_level": {
            k: med["gather_first"][k] / med["node_level"][k] for k in ("train", "infer")
        },
    }
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
