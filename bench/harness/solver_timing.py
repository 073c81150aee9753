"""Ground-truth cost for Table 4: wall time of the SPH solver for one stored frame
(write_every solver steps) of a scene at a preset, after compilation, float64 as the datasets."""

from __future__ import annotations

import time

import jax


def solver_ms_per_frame(scene_name: str, preset: str, frames: int = 2) -> float:
    from bench.scenes import get_scene
    from bench.sph.setups import initial_velocity, prescribed_wall_velocity, production_config
    from bench.sph.solver import SPHSolver

    scene = get_scene(scene_name)
    p = scene.preset(preset)
    r, tags = scene.initial_lattice(preset)
    solver = SPHSolver(production_config(scene, preset, neighbor_skin=0.5), tags, prescribed_wall_velocity(scene, tags))
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r) * (tags == 0)[:, None])
    state, nbrs = solver.advance(state, nbrs, p.write_every)  # compile
    jax.block_until_ready(state.r)
    t0 = time.perf_counter()
    for _ in range(frames):
        state, nbrs = solver.advance(state, nbrs, p.write_every)
    jax.block_until_ready(state.r)
    return (time.perf_counter() - t0) / frames * 1e3
