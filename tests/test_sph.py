import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad

jax.config.update("jax_enable_x64", True)

from bench.scene_setup import initial_velocity, production_config, production_particles, relax_lattice  # noqa: E402
from bench.scenes import FLUID, get_scene  # noqa: E402
from bench.sph.kernel import QuinticKernel  # noqa: E402
from bench.sph.solver import SimulationError, SPHSolver  # noqa: E402
from bench.sph.timestep import TimeStepError  # noqa: E402


def test_kernel_normalisation():
    k2, k3 = QuinticKernel(2, 0.7), QuinticKernel(3, 0.7)
    integral_2d, _ = quad(lambda r: float(k2.w(r)) * 2 * np.pi * r, 0, 3 * 0.7)
    integral_3d, _ = quad(lambda r: float(k3.w(r)) * 4 * np.pi * r * r, 0, 3 * 0.7)
    assert integral_2d == pytest.approx(1.0, abs=1e-10)
    assert integral_3d == pytest.approx(360 / 359, abs=1e-10)  # Morris' constant, 1.0028 as the reference


def test_kernel_gradient_is_derivative():
    k = QuinticKernel(2, 1.0)
    r = jnp.linspace(0.0, 3.5, 57)
    np.testing.assert_allclose(k.grad_w(r), jax.vmap(jax.grad(k.w))(r), atol=1e-12)
    assert float(k.grad_w(0.0)) == 0.0 and float(k.w(3.0)) == 0.0


@pytest.mark.parametrize("name,expected", [("tgv2d", 1.000063), ("tgv3d", 1.002765)])
def test_lattice_summation_density(name, expected):
    scene = get_scene(name)
    r, tags = scene.initial_lattice("tiny")
    solver = SPHSolver(production_config(scene, "tiny"), tags)
    state, _ = solver.initial_state(r)
    np.testing.assert_allclose(state.rho, expected, atol=2e-6)


def test_perfect_periodic_lattice_stays_at_rest():
    scene = get_scene("rpf2d")  # periodic, with a background pressure
    r, tags = scene.initial_lattice("tiny")
    solver = SPHSolver(production_config(scene, "tiny", force=None), tags)
    state, nbrs = solver.initial_state(r)
    state, nbrs = solver.advance(state, nbrs, 300)
    assert float(jnp.max(jnp.abs(state.u))) < 1e-12
    np.testing.assert_allclose(state.r, r, atol=1e-12)


def test_momentum_conserved_in_periodic_box():
    scene = get_scene("tgv2d")
    r, tags = scene.initial_lattice("tiny")
    rng = np.random.default_rng(3)
    dx = scene.dx("tiny")
    r = np.mod(r + rng.uniform(-0.3, 0.3, r.shape) * dx, 1.0)
    u = rng.normal(0, 0.5, r.shape)
    solver = SPHSolver(production_config(scene, "tiny"), tags)
    state, nbrs = solver.initial_state(r, u)
    p0 = np.asarray(state.u).sum(0)
    state, nbrs = solver.advance(state, nbrs, 200)
    assert float(jnp.max(jnp.abs(state.u - u))) > 1e-2  # the particles did interact
    np.testing.assert_allclose(np.asarray(state.u).sum(0), p0, atol=1e-11)


def test_wall_keeps_fluid_out():
    scene = get_scene("dam2d")
    r, tags = scene.initial_lattice("tiny")
    solver = SPHSolver(production_config(scene, "tiny"), tags)
    state, nbrs = solver.initial_state(r)
    dx = scene.dx("tiny")
    lowest = []
    for _ in range(10):  # 1.5 time units: the column collapses onto the floor and runs along it
        state, nbrs = solver.advance(state, nbrs, 100)
        lowest.append(float(np.asarray(state.r)[tags == FLUID, 1].min()))
    fluid = np.asarray(state.r)[tags == FLUID]
    assert fluid[:, 0].max() > 2.0 + 3 * dx + dx  # the front has moved: gravity acted
    assert min(lowest) > 3 * dx, "fluid went into the floor's wall layers"
    assert fluid[:, 0].min() > 3 * dx


def test_tgv_decays_at_about_the_right_rate():
    scene = get_scene("tgv2d")
    preset = "cpu"
    relaxed = relax_lattice(scene, preset, seed=0, steps=300)
    r, tags = production_particles(scene, preset, relaxed)
    solver = SPHSolver(production_config(scene, preset), tags)
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r))
    energies = []
    for _ in range(6):  # 300 steps, t = 0.24
        state, nbrs = solver.advance(state, nbrs, 50)
        energies.append(0.5 * float(jnp.mean(jnp.sum(state.u**2, -1))))
    exact = 0.25 * np.exp(-16 * np.pi**2 * 0.24 / 100)
    assert np.all(np.diff(energies) < 0)
    assert 0.85 * exact < energies[-1] < 1.02 * exact


def test_coincident_particles_give_finite_forces():
    scene = get_scene("tgv2d")
    r, tags = scene.initial_lattice("tiny")
    r[1] = r[0]  # exactly overlapping: r = 0
    solver = SPHSolver(production_config(scene, "tiny"), tags)
    state, nbrs = solver.initial_state(r)
    state, nbrs = solver.advance(state, nbrs, 20)
    assert np.isfinite(np.asarray(state.r)).all() and np.isfinite(np.asarray(state.u)).all()


def test_particle_outside_domain_is_named():
    scene = get_scene("ldc2d")
    r, tags = scene.initial_lattice("tiny")
    k = int(np.flatnonzero(tags == FLUID)[5])
    r[k, 1] = -0.05
    solver = SPHSolver(production_config(scene, "tiny"), tags)
    with pytest.raises(SimulationError, match=f"particle {k} \\(tag 0\\) left the domain on axis y"):
        solver.initial_state(r)


def test_dt_above_stability_limit_is_refused():
    scene = get_scene("tgv2d")
    with pytest.raises(TimeStepError, match=r"exceeds the stable SPH step .*\(binding: convective"):
        production_config(scene, "tiny", dt=0.01)
    with pytest.raises(TimeStepError, match="binding: viscous"):
        production_config(scene, "tiny", viscosity=10.0)


def test_neighbour_overflow_reallocates_and_matches(caplog):
    scene = get_scene("tgv2d")
    lattice, tags = scene.initial_lattice("tiny")
    config = production_config(scene, "tiny")
    solver = SPHSolver(dataclasses.replace(config, capacity_multiplier=1.0), tags)
    tight = solver.allocate(lattice)  # exactly the lattice's pairs, no room to spare
    r = 0.5 + 0.9 * (lattice - 0.5)  # a compressed block: more neighbours per particle than the lattice
    state, _ = solver.initial_state(r)
    with caplog.at_level(logging.INFO, logger="bench.sph.solver"):
        got, nbrs = solver.advance(state, tight, 50)
    assert solver.reallocations >= 1 and "neighbour list overflow" in caplog.text
    assert nbrs.idx.shape[1] > tight.idx.shape[1]
    reference = SPHSolver(config, tags)
    ref_state, ref_nbrs = reference.initial_state(r)
    ref_state, _ = reference.advance(ref_state, ref_nbrs, 50)
    assert float(jnp.max(jnp.abs(ref_state.r - r))) > 1e-3  # the block expanded: a real dynamic test
    np.testing.assert_allclose(got.r, ref_state.r, atol=1e-12)


def test_neighbour_skin_gives_the_same_trajectory():
    scene = get_scene("ldc2d")
    r, tags = scene.initial_lattice("tiny")
    from bench.scene_setup import prescribed_wall_velocity

    results = []
    for skin in (0.0, 0.5):
        solver = SPHSolver(
            production_config(scene, "tiny", neighbor_skin=skin), tags, prescribed_wall_velocity(scene, tags)
        )
        state, nbrs = solver.initial_state(r)
        state, _ = solver.advance(state, nbrs, 400)
        results.append(np.asarray(state.r))
    assert np.abs(results[0] - r).max() > 1e-3  # the lid stirred the cavity
    np.testing.assert_allclose(results[1], results[0], atol=1e-10)


def test_very_low_viscosity_stays_finite_and_bounded():
    # from a perfect lattice there is no compression energy to release: with (almost) no viscosity
    # the kinetic energy can only be exchanged with compression, never exceed its initial value
    scene = get_scene("tgv2d")
    r, tags = scene.initial_lattice("tiny")
    solver = SPHSolver(production_config(scene, "tiny", viscosity=1e-7), tags)
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r))
    e0 = float(jnp.sum(state.u**2))
    state, nbrs = solver.advance(state, nbrs, 1000)
    assert np.isfinite(np.asarray(state.u)).all()
    e1 = float(jnp.sum(state.u**2))
    assert 0.3 * e0 < e1 <= 1.01 * e0


@pytest.mark.parametrize(
    "name,stage,backend",
    [
        ("dam2d", "production", "auto"),  # walls, gravity in the wall pressure, artificial viscosity
        ("ldc2d", "production", "cells"),  # a moving lid
        ("rpf2d", "production", "jaxmd"),  # an external force, background pressure
        ("tgv2d", "relaxation", "auto"),
    ],  # the transport-velocity terms
)
def test_half_pair_list_gives_the_full_lists_physics(name, stage, backend):
    from bench.scene_setup import prescribed_wall_velocity, relaxation_config

    scene = get_scene(name)
    r, tags = scene.initial_lattice("tiny")
    fluid = tags == FLUID
    dx = scene.dx("tiny")
    rng = np.random.default_rng(5)
    r = r + np.where(fluid[:, None], rng.uniform(-0.2, 0.2, r.shape) * dx, 0.0)
    box = np.asarray(scene.box("tiny"))
    r = np.where(np.asarray(scene.periodic), np.mod(r, box), r)
    u = np.where(fluid[:, None], rng.normal(0.0, 0.3, r.shape), 0.0)
    make_config = production_config if stage == "production" else relaxation_config
    states, capacity = {}, {}
    for half in (False, True):
        solver = SPHSolver(
            make_config(scene, "tiny", neighbor_backend=backend, half_pairs=half),
            tags,
            prescribed_wall_velocity(scene, tags),
        )
        state, nbrs = solver.initial_state(r, u)
        later, nbrs = solver.advance(state, nbrs, 20)
        states[half], capacity[half] = (state, later), nbrs.idx.shape[1]
    assert capacity[True] < 0.55 * capacity[False]  # each pair once
    for full, half in zip(states[False], states[True]):
        for field, a, b in zip(full._fields, full, half):
            scale = max(float(jnp.max(jnp.abs(a))), 1.0)
            assert float(jnp.max(jnp.abs(a - b))) < 1e-12 * scale, field
    assert float(jnp.max(jnp.abs(states[False][1].u - u))) > 1e-3  # the 20 steps did move the fluid


@pytest.mark.parametrize("d_over_dx, pulls", [(0.3, False), (0.6, False), (1.6, True), (2.4, True)])
def test_tensile_correction_parts_a_close_pair_under_tension_and_keeps_the_pull_at_range(d_over_dx, pulls):
    """Two fluid particles at one negative pressure: the pressure term pulls them together at
    every distance; Monaghan's artificial pressure (epsilon 0.2) turns that into a push where the
    pair is closer than about dx, and leaves a (weaker) pull beyond, where tension is physical."""
    from bench.sph.forces import pair_coefficient, pair_pressure, pressure_viscous_acceleration, tensile_pressure
    from bench.sph.pairs import pair_geometry

    dx = 0.1
    kernel = QuinticKernel(2, dx)
    r = jnp.array([[0.0, 0.0], [d_over_dx * dx, 0.0]])
    idx = jnp.array([[0], [1]])  # half list: the pair (j = 0, i = 1) once
    pairs = pair_geometry(r, idx, lambda a, b: a - b, coincide=1e-9 * dx, half=True)
    rho, p = jnp.ones(2), jnp.full(2, -3.0)
    w, dw = kernel.w(pairs.d), kernel.grad_w(pairs.d)
    coef = pair_coefficient(rho, dw, pairs, dx**2, 2)

    def push_on_1(extra):  # the x-acceleration of particle 1, which sits at +x of particle 0
        return float(pressure_viscous_acceleration(rho, p, jnp.zeros((2, 2)), coef, pairs, 0.0, 2, None, extra)[1, 0])

    plain = push_on_1(None)
    corrected = push_on_1(tensile_pressure(pair_pressure(rho, p, pairs, 2), w, float(kernel.w(dx)), 0.2))
    assert plain < 0  # tension: particle 1 is pulled towards particle 0
    if pulls:
        assert plain < corrected < 0
    else:
        assert corrected > 0


def test_tensile_correction_leaves_positive_pressure_alone():
    from bench.sph.forces import tensile_pressure

    p_tilde = jnp.array([-2.0, 0.0, 3.0])
    w = jnp.array([1.0, 1.0, 1.0])
    out = np.asarray(tensile_pressure(p_tilde, w, 0.5, 0.2))  # W / W(dx) = 2
    np.testing.assert_allclose(out, [0.2 * 2.0 * 2.0**4, 0.0, 0.0])
