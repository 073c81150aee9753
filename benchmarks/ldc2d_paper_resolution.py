"""LDC2D at the paper resolution (dx = 0.02, 3136 particles): centreline u(y) against Ghia et al.

    python benchmarks/ldc2d_paper_resolution.py [--t-end 40] [--t-average 10]

Runs the production solver from a relaxed lattice to t_end, averages the SPH velocity u of the
fluid particles within dx of x = 0.5 over the last t_average, and prints the max deviation from
Ghia's table at the interior points (the `cpu` preset gives 0.060 at dx = 0.04).
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from bench.scene_setup import prescribed_wall_velocity, production_config, production_particles, relax_lattice  # noqa: E402
from bench.scenes import FLUID, N_WALL_LAYERS, get_scene  # noqa: E402
from bench.sph.solver import SPHSolver  # noqa: E402
from bench.validation import GHIA_U, GHIA_Y  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-end", type=float, default=40.0)
    ap.add_argument("--t-average", type=float, default=10.0)
    ap.add_argument("--relax-steps", type=int, default=2000)
    args = ap.parse_args()
    scene, preset = get_scene("ldc2d"), "paper"
    dx, dt = scene.dx(preset), scene.dt(preset)
    t0 = time.time()
    relaxed = relax_lattice(scene, preset, seed=123, steps=args.relax_steps, neighbor_skin=0.5)
    r, tags = production_particles(scene, preset, relaxed)
    solver = SPHSolver(production_config(scene, preset, neighbor_skin=0.5), tags, prescribed_wall_velocity(scene, tags))
    state, nbrs = solver.initial_state(r)
    block = 250  # 0.1 time units
    n_blocks = int(round(args.t_end / (block * dt)))
    n_avg = int(round(args.t_average / (block * dt)))
    ys, us = [], []
    fluid = tags == FLUID
    for k in range(n_blocks):
        state, nbrs = solver.advance(state, nbrs, block)
        if k >= n_blocks - n_avg:
            pos = np.asarray(state.r)[fluid] - N_WALL_LAYERS * dx
            near = np.abs(pos[:, 0] - 0.5) < dx
            ys.append(pos[near, 1])
            us.append(np.asarray(state.u)[fluid][near, 0])
    y, u = np.concatenate(ys), np.concatenate(us)
    edges = np.arange(0.0, 1.0 + 1e-12, dx)
    centres = 0.5 * (edges[1:] + edges[:-1])
    which = np.clip(np.digitize(y, edges) - 1, 0, len(centres) - 1)
    counts = np.bincount(which, minlength=len(centres))
    profile = np.bincount(which, weights=u, minlength=len(centres)) / np.maximum(counts, 1)
    interior = (GHIA_Y > 0) & (GHIA_Y < 1)
    yy = np.concatenate([[0.0], centres[counts > 0], [1.0]])
    uu = np.concatenate([[0.0], profile[counts > 0], [1.0]])
    dev = np.abs(np.interp(GHIA_Y[interior], yy, uu) - GHIA_U[interior])
    print(
        f"ldc2d paper resolution: t_end {args.t_end}, averaged over the last {args.t_average}; {time.time() - t0:.0f} s"
    )
    print(f"max |u - u_Ghia| at interior points: {dev.max():.4f} (at y = {GHIA_Y[interior][dev.argmax()]:.4f})")


if __name__ == "__main__":
    main()
