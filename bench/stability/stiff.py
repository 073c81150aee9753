"""Stiff SPH ground truth: the solver at higher sound speeds and lower viscosity.

2D Taylor-Green at a preset's resolution, with c0 = 10 (the datasets), 20 and 40 u_ref and the
viscosity divided by 10. The step is the largest the time-step criterion allows for that c0 and
viscosity, rounded so a whole number of steps fills one stored frame; a step 1.5x above the
limit is shown to be refused. Reported: the state stays finite, the largest and the mean density
deviation over the run against the weakly compressible band (|rho/rho0 - 1| < BAND, the
relaxation's 0.98-1.02; it should shrink as c0 grows, ~Ma^2), and the kinetic energy against the
analytic decay E0 exp(-16 pi^2 nu t) (at the cpu preset's 25 cells per side, SPH's own
dissipation is visible).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from bench.scenes import FLUID, get_scene
from bench.sph.timestep import TimeStepError, time_step_limits

BAND = 0.02
CASES = ((10.0, 1.0), (20.0, 1.0), (40.0, 1.0), (10.0, 0.1), (40.0, 0.1))  # (c0 / u_ref, viscosity factor)


def stiff_run(preset: str, c_factor: float, nu_factor: float, t_end: float = 0.4) -> dict:
    from bench.scene_setup import initial_velocity, production_config, production_particles, relax_lattice
    from bench.sph.solver import SPHSolver

    base = get_scene("tgv2d")
    scene = dataclasses.replace(base, c_ref_factor=c_factor, viscosity=base.viscosity * nu_factor)
    limits = time_step_limits(scene.dx(preset), scene.c0, scene.u_max, scene.viscosity, scene.g_ext_magnitude)
    substeps = math.ceil(scene.frame_dt / limits.dt)
    dt = scene.frame_dt / substeps
    refused = False
    try:
        production_config(scene, preset, dt=1.5 * limits.dt)
    except TimeStepError:
        refused = True
    config = production_config(scene, preset, dt=dt)
    # as the datasets: a relaxed noisy lattice (a perfect one is tensile-unstable without background pressure)
    r, tags = production_particles(scene, preset, relax_lattice(base, preset, seed=0))
    solver = SPHSolver(config, tags)
    u = np.zeros_like(r)
    u[tags == FLUID] = initial_velocity(scene, r[tags == FLUID])
    state, nbrs = solver.initial_state(r, u)
    frames = int(round(t_end / scene.frame_dt))
    t0 = time.perf_counter()
    worst_rho, mean_rho, energy = 0.0, 0.0, []
    for _ in range(frames):
        state, nbrs = solver.advance(state, nbrs, substeps, where=f"stiff tgv2d c0={c_factor:g}u_ref")
        dev = np.abs(np.asarray(state.rho)[tags == FLUID] - 1.0)
        worst_rho, mean_rho = max(worst_rho, float(dev.max())), max(mean_rho, float(dev.mean()))
        energy.append(0.5 * float(np.mean(np.sum(np.asarray(state.u)[tags == FLUID] ** 2, -1))))
    wall = time.perf_counter() - t0
    t = scene.frame_dt * np.arange(1, frames + 1)
    exact = 0.25 * np.exp(-16 * math.pi**2 * scene.viscosity * t)
    return {
        "c0_over_u_ref": c_factor,
        "viscosity": scene.viscosity,
        "dt": dt,
        "dt_limit": limits.dt,
        "binding": limits.binding(),
        "steps": frames * substeps,
        "above_limit_refused": refused,
        "max_density_deviation": worst_rho,
        "mean_density_deviation": mean_rho,
        "energy_rel_error_end": float(energy[-1] / exact[-1] - 1.0),
        "finite": bool(np.isfinite(np.asarray(state.r)).all()),
        "wall_s": wall,
        "in_band": worst_rho < BAND,
        "ok": refused and dt <= limits.dt and bool(np.isfinite(energy).all()),
    }


def stiff_cases(preset: str) -> list[dict]:
    return [stiff_run(preset, c, n) for c, n in CASES]
