"""Several seeds of one scene: one vmapped solver call against one call per seed, same run.

    python benchmarks/sph_batched.py [--scene tgv2d] [--preset cpu] [--seeds 4] [--steps 500]

Reports steps/s per trajectory both ways and the speed-up of batching. The neighbour lists of
all seeds share one capacity (the largest), so the batched call does the padding work of the
densest seed.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

from bench.scene_setup import (  # noqa: E402
    initial_velocity,
    noisy_lattice,
    prescribed_wall_velocity,
    production_config,
    production_particles,
)
from bench.scenes import FLUID, get_scene  # noqa: E402
from bench.sph.solver import SPHSolver  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="tgv2d")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--block", type=int, default=50)
    args = ap.parse_args()
    scene = get_scene(args.scene)
    _, tags = scene.initial_lattice(args.preset)
    solver = SPHSolver(
        production_config(scene, args.preset, neighbor_skin=0.5), tags, prescribed_wall_velocity(scene, tags)
    )
    starts = []
    for seed in range(args.seeds):
        noisy, noisy_tags = noisy_lattice(scene, args.preset, seed)  # a disordered start per seed, unrelaxed
        r, _ = production_particles(scene, args.preset, noisy[noisy_tags == FLUID])
        starts.append((r, initial_velocity(scene, r) * (tags == FLUID)[:, None]))

    # one call per seed
    states = [solver.initial_state(r, u) for r, u in starts]
    capacity = max(nb.idx.shape[1] for _, nb in states)
    states = [(st, solver.allocate(st.r, extra_capacity=0)) for st, _ in states]
    solver.advance(*states[0], args.block)  # compile
    t0 = time.perf_counter()
    out = []
    for st, nb in states:
        for _ in range(args.steps // args.block):
            st, nb = solver.advance(st, nb, args.block)
        out.append(st)
    jax.block_until_ready(out[-1].r)
    sequential = time.perf_counter() - t0

    # one vmapped call for all seeds: lists padded to the largest capacity
    nbrs = [solver.neighbor_fn.allocate(st.r, extra_capacity=0) for st, _ in states]
    biggest = max(nbrs, key=lambda nb: nb.idx.shape[1])
    nbrs = [solver._update(biggest, st.r) for st, _ in states]
    batch_state = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[st for st, _ in states])
    batch_nbrs = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *nbrs)
    advance = jax.jit(jax.vmap(solver._advance_impl, in_axes=(0, 0, None)), static_argnums=2)
    carry = advance(batch_state, batch_nbrs, args.block)  # compile
    jax.block_until_ready(carry[0].r)
    t0 = time.perf_counter()
    bs, bn = batch_state, batch_nbrs
    for _ in range(args.steps // args.block):
        bs, bn, overflow = advance(bs, bn, args.block)
    jax.block_until_ready(bs.r)
    batched = time.perf_counter() - t0
    assert not bool(jnp.any(overflow)), "overflow in the batched run: raise the capacity"
    n = args.seeds * (args.steps // args.block) * args.block
    print(f"{args.scene} [{args.preset}] N={len(tags)} seeds={args.seeds} capacity={capacity}")
    print(f"  one call per seed: {n / sequential:8.1f} steps/s (all seeds together)")
    print(f"  vmapped batch:     {n / batched:8.1f} steps/s (all seeds together)")
    print(f"  batched / sequential speed-up: {sequential / batched:.2f}x")


if __name__ == "__main__":
    main()
