"""Scene setups for the ground-truth solver: configurations, initial velocities, relaxed lattices.

What differs from jax-sph, on purpose:
- the initial lattice noise (0.25 dx, Gaussian) is clipped to ±0.5 dx so that no fluid particle
  starts inside a wall layer;
- TGV velocities are evaluated at the relaxed positions, not at the lattice positions the
  relaxation started from (jax-sph evaluates them before swapping the relaxed positions in);
- the relaxation uses summation density for every scene (jax-sph keeps DAM's continuity
  equation there too); it only has to produce a homogeneous, isotropic start.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from bench.particle_types import FLUID, MOVING_WALL
from bench.scenes import Scene
from bench.sph.solver import SPHConfig, SPHSolver
from bench.sph.timestep import check_time_step, time_step_limits

RELAXATION_NOISE = 0.25  # std of the initial lattice noise, in dx (jax-sph r0_noise_factor)


def production_config(scene: Scene, preset: str, **overrides) -> SPHConfig:
    """The scene's production-run configuration; a dt override is checked against the stability limit."""
    config = SPHConfig(
        dim=scene.dim,
        dx=scene.dx(preset),
        dt=scene.dt(preset),
        box=scene.box(preset),
        periodic=scene.periodic,
        c0=scene.c0,
        viscosity=scene.viscosity,
        p_bg=scene.p_bg_factor * scene.c0**2,
        density_evolution=scene.density_evolution,
        artificial_alpha=scene.artificial_alpha,
        **scene.solver_scheme(preset),
        force=scene.force_fn(xp=jnp),
    )
    config = dataclasses.replace(config, **overrides)
    limits = time_step_limits(config.dx, config.c0, scene.u_max, config.viscosity, scene.g_ext_magnitude)
    check_time_step(config.dt, limits, what=f"{scene.name} dt")
    return config


def relaxation_scene(scene: Scene) -> Scene:
    """The geometry the initial lattice is relaxed in: DAM relaxes its water column alone, in a
    tank of its own size (as jax-sph does); the other scenes relax in their own domain."""
    if scene.fluid_size == scene.tank_size:
        return scene
    return dataclasses.replace(scene, tank_size=scene.fluid_size)


def relaxation_config(scene: Scene, preset: str, **overrides) -> SPHConfig:
    rs = relaxation_scene(scene)
    config = dataclasses.replace(
        production_config(rs, preset),
        p_bg=scene.relax_p_bg_factor * scene.c0**2,
        density_evolution=False,
        artificial_alpha=0.0,
        tensile_correction=0.0,
        density_diffusion=0.0,
        particle_shifting=0.0,
        bulk_summation=False,
        force=None,
        tvf=1.0,
    )
    return dataclasses.replace(config, **overrides)


def noisy_lattice(scene: Scene, preset: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The relaxation scene's lattice with clipped Gaussian noise on the fluid particles."""
    rs = relaxation_scene(scene)
    r, tags = rs.initial_lattice(preset)
    dx = scene.dx(preset)
    rng = np.random.default_rng(seed)
    noise = np.clip(rng.normal(0.0, RELAXATION_NOISE * dx, r.shape), -0.5 * dx, 0.5 * dx)
    noise[tags != FLUID] = 0.0
    r = r + noise
    box = np.asarray(rs.box(preset))
    r = np.where(np.asarray(scene.periodic), np.mod(r, box), r)
    return r, tags


def relaxation_solver(scene: Scene, preset: str, **overrides) -> SPHSolver:
    _, tags = relaxation_scene(scene).initial_lattice(preset)
    return SPHSolver(relaxation_config(scene, preset, **overrides), tags)


def relax_lattice(
    scene: Scene,
    preset: str,
    seed: int,
    steps: int | None = None,
    block: int = 100,
    solver: SPHSolver | None = None,
    **overrides,
) -> np.ndarray:
    """Fluid positions after the transport-velocity relaxation (fluid particles, lattice order).

    Pass `solver` (from `relaxation_solver`) to reuse one compiled solver across seeds.
    """
    r, tags = noisy_lattice(scene, preset, seed)
    steps = scene.preset(preset).relax_steps if steps is None else steps
    solver = relaxation_solver(scene, preset, **overrides) if solver is None else solver
    state, nbrs = solver.initial_state(r)
    done = 0
    while done < steps:
        n = min(block, steps - done)
        state, nbrs = solver.advance(state, nbrs, n, where=f"{scene.name} relaxation step {done}")
        done += n
    return np.asarray(state.r)[tags == FLUID]


def initial_velocity(scene: Scene, r: np.ndarray) -> np.ndarray:
    """The production run's initial fluid velocity: the Taylor-Green field (TGV) or zero."""
    if scene.initial_velocity != "taylor_green":
        return np.zeros_like(r)
    if scene.dim == 2:
        x, y = r[:, 0], r[:, 1]
        k = 2.0 * math.pi
        return np.stack([-np.cos(k * x) * np.sin(k * y), np.sin(k * x) * np.cos(k * y)], axis=-1)
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    return np.stack([np.sin(x) * np.cos(y) * np.cos(z), -np.cos(x) * np.sin(y) * np.cos(z), np.zeros_like(x)], axis=-1)


def prescribed_wall_velocity(scene: Scene, tags: np.ndarray) -> np.ndarray:
    u = np.zeros((len(tags), scene.dim))
    if scene.has_moving_lid:
        u[tags == MOVING_WALL] = scene.lid_velocity
    return u


def production_particles(scene: Scene, preset: str, relaxed_fluid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The simulation's particles with the relaxed fluid positions swapped in."""
    r, tags = scene.initial_lattice(preset)
    r = r.copy()
    r[tags == FLUID] = relaxed_fluid
    return r, tags
