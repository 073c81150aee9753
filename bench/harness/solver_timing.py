"""Ground-truth cost for Table 4: wall time of the SPH solver for one stored frame
(write_every solver steps) of a scene at a preset, after compilation, float64 as the datasets.

The median over `repeats` timings of `frames` frames each, as one short timing on a shared host
is noisy. `bench run all` stores the result as a run (kind "solver_timing"), so a resumed chain's
Table 4 divides by the number it measured before rather than by a new one."""

from __future__ import annotations

import statistics
import time
from typing import Any

FRAMES, REPEATS = 2, 5  # what `bench run all` times: the median of REPEATS timings of FRAMES frames


def solver_timing(scene_name: str, preset: str, frames: int = FRAMES, repeats: int = REPEATS) -> dict[str, Any]:
    """{"ms_per_frame": median over the repeats, "repeats_ms": each repeat's ms per frame, "frames",
    "repeats"}; the first advance (compilation) is not timed."""
    import jax

    from bench.scene_setup import initial_velocity, prescribed_wall_velocity, production_config
    from bench.scenes import get_scene
    from bench.sph.solver import SPHSolver

    if frames < 1 or repeats < 1:
        raise ValueError(f"solver timing needs frames >= 1 and repeats >= 1, got frames={frames}, repeats={repeats}")
    scene = get_scene(scene_name)
    p = scene.preset(preset)
    r, tags = scene.initial_lattice(preset)
    solver = SPHSolver(production_config(scene, preset, neighbor_skin=0.5), tags, prescribed_wall_velocity(scene, tags))
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r) * (tags == 0)[:, None])
    state, nbrs = solver.advance(state, nbrs, p.write_every)  # compile
    jax.block_until_ready(state.r)
    per_frame = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(frames):
            state, nbrs = solver.advance(state, nbrs, p.write_every)
        jax.block_until_ready(state.r)
        per_frame.append((time.perf_counter() - t0) / frames * 1e3)
    return {"ms_per_frame": statistics.median(per_frame), "repeats_ms": per_frame, "frames": frames, "repeats": repeats}
