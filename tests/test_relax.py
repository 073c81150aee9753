"""The Neural SPH relaxation (bench.relax) on hand-made particle sets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.geometry.box import DxGeometry
from bench.relax import Relaxation, RelaxationConfigError, RelaxParams
from bench.scenes import FLUID, SOLID_WALL

jax.config.update("jax_enable_x64", True)

DX = 0.05


def lattice(nx, ny, dx=DX, offset=(0.0, 0.0)):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([(i.ravel() + 0.5) * dx + offset[0], (j.ravel() + 0.5) * dx + offset[1]], axis=1)


def geometry(box, periodic, dx=DX):
    return DxGeometry(dim=2, dx=dx, lower=(0.0, 0.0), box=tuple(b / dx for b in box), periodic=periodic, frame_time=1.0)


def relax(rlx, r, r_prev=None, alpha=0.01, beta=0.0, loops=1):
    r = jnp.asarray(r)
    r_prev = r if r_prev is None else jnp.asarray(r_prev)
    nbrs = rlx.allocate(r)
    out, nbrs = rlx.relax(r, r_prev, nbrs, alpha, beta, loops, viscous=beta > 0)
    assert not bool(nbrs.did_buffer_overflow)
    return np.asarray(out)


def periodic_box(n=16):
    return Relaxation(geometry((n * DX, n * DX), (True, True)), np.zeros(n * n, int), has_walls=False)


def test_perfect_periodic_lattice_does_not_move():
    """rho = 1.00006 != 1 everywhere, but by symmetry every pressure gradient cancels."""
    r = lattice(16, 16)
    rlx = periodic_box(16)
    out = relax(rlx, r, alpha=0.05, loops=5)
    np.testing.assert_allclose(out, r, rtol=0, atol=1e-12)


def test_two_close_particles_move_apart():
    r = lattice(16, 16)
    a, b = 8 * 16 + 8, 9 * 16 + 8  # neighbours along x
    r[a, 0] += 0.25 * DX
    r[b, 0] -= 0.25 * DX  # now 0.5 dx apart
    out = relax(periodic_box(16), r, alpha=0.01)
    gap_before = r[b, 0] - r[a, 0]
    gap_after = out[b, 0] - out[a, 0]
    assert gap_after > gap_before + 1e-4 * DX
    # and they separate symmetrically (momentum of the pair is conserved by the pair force)
    np.testing.assert_allclose(out[a, 0] - r[a, 0], -(out[b, 0] - r[b, 0]), rtol=1e-6)


def density_mae(rlx, r):
    r_hat = rlx.geometry.to_dx(jnp.asarray(r))
    nbrs = rlx.allocate(jnp.asarray(r))
    rho = rlx.density(r_hat, nbrs.idx)
    return float(jnp.mean(jnp.abs(rho - 1.0)))


def test_compressed_cluster_density_error_falls_monotonically():
    n = 16
    r = lattice(n, n)
    centre = np.array([n * DX / 2, n * DX / 2])
    d = r - centre
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    r = centre + d * np.where(dist < 4 * DX, 0.85, 1.0)  # squeeze a disc of radius 4 dx
    rlx = periodic_box(n)
    maes = [density_mae(rlx, r)]
    for _ in range(8):
        r = relax(rlx, r, alpha=0.005, loops=1)
        maes.append(density_mae(rlx, r))
    # the disc has rho ~ 1.38, clipped to 1.02 (p <= 2): the push is bounded, the decrease slow but steady
    assert maes[0] > 2e-3, maes
    assert all(b < a for a, b in zip(maes, maes[1:])), maes


def walled_channel(nx=12, ny=12, layers=1):
    """Fluid lattice in a box walled along y, periodic in x; `layers` wall rows below and above."""
    fluid = lattice(nx, ny, offset=(0.0, layers * DX))
    walls = np.concatenate([lattice(nx, layers), lattice(nx, layers, offset=(0.0, (ny + layers) * DX))])
    r = np.concatenate([fluid, walls])
    tags = np.array([FLUID] * len(fluid) + [SOLID_WALL] * len(walls))
    box = (nx * DX, (ny + 2 * layers) * DX)
    return r, tags, Relaxation(geometry(box, (True, False)), tags, has_walls=True)


def test_walls_never_move_and_fluid_is_pushed_away_not_through():
    r, tags, rlx = walled_channel(layers=3)
    fluid = tags == FLUID
    bottom_row = fluid & (r[:, 1] < 3 * DX + DX)
    r_in = r.copy()
    r_in[bottom_row, 1] -= 0.3 * DX  # first fluid row pushed 0.3 dx towards the bottom wall
    out = relax(rlx, r_in, alpha=0.02, loops=10)
    np.testing.assert_array_equal(out[~fluid], r_in[~fluid])
    assert np.all(out[bottom_row, 1] > r_in[bottom_row, 1]), "the compressed row is pushed away from the wall"
    top_wall_row = r[~fluid, 1].max()
    wall_row = r[~fluid, 1][r[~fluid, 1] < 3 * DX].max()
    assert np.all(out[fluid, 1] > wall_row) and np.all(out[fluid, 1] < top_wall_row)


def test_free_surface_particles_feel_no_suction():
    """A fluid slab with a free top surface in a periodic box: the outer rows are under-supported
    (rho ~ 0.78); with the threshold their pressure is 0, without it they are sucked inwards."""
    nx, ny = 16, 8
    r = lattice(nx, ny)
    box = (nx * DX, 3 * ny * DX)  # the slab fills the bottom third; empty space above and below
    r[:, 1] += ny * DX
    tags = np.zeros(len(r), int)
    top = r[:, 1] > r[:, 1].max() - 0.5 * DX
    with_threshold = Relaxation(geometry(box, (True, True)), tags, has_walls=False)
    without = Relaxation(geometry(box, (True, True)), tags, has_walls=False, rho_threshold=0.0)
    moved_with = np.abs(relax(with_threshold, r, alpha=0.01) - r)[top].max()
    moved_without = np.abs(relax(without, r, alpha=0.01) - r)[top].max()
    assert moved_without > 0.05 * DX
    assert moved_with < 0.02 * moved_without, (moved_with, moved_without)


def test_no_relaxation_is_the_identity_and_loops_are_iterations():
    r = lattice(16, 16) + np.random.default_rng(0).normal(0, 0.05 * DX, (256, 2))
    rlx = periodic_box(16)
    np.testing.assert_allclose(relax(rlx, r, alpha=0.01, loops=0), r, rtol=0, atol=1e-15)
    once_twice = relax(rlx, relax(rlx, r, alpha=0.01), alpha=0.01)
    np.testing.assert_allclose(relax(rlx, r, alpha=0.01, loops=2), once_twice, atol=1e-14)


def test_viscous_term_damps_relative_velocity():
    r_prev = lattice(16, 16)
    r = r_prev.copy()
    k = 8 * 16 + 8
    r[k, 0] += 0.1 * DX  # one particle moving relative to its (resting) neighbours
    rlx = periodic_box(16)
    out_p = relax(rlx, r, r_prev, alpha=0.01)
    out_pv = relax(rlx, r, r_prev, alpha=0.01, beta=1.0)
    # the viscous term pulls the moving particle back, its neighbours along
    assert out_pv[k, 0] < out_p[k, 0]


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(loops=-1), "loops"),
        (dict(loops=1, alpha=-0.01), "alpha"),
        (dict(loops=0, alpha=0.01), "loops=0"),
        (dict(loops=2, alpha=0.0), "alpha=0"),
        (dict(loops=1, alpha=float("nan")), "alpha"),
    ],
)
def test_bad_relaxation_parameters_are_refused(kwargs, match):
    with pytest.raises(RelaxationConfigError, match=match):
        RelaxParams(**kwargs)


@pytest.mark.parametrize("walled", [False, True], ids=["periodic (jax-md list)", "walled (bench cell list)"])
def test_rollout_starts_reuse_the_list_shape_and_give_the_fresh_lists_result(walled):
    """Every new buffer size recompiles the jitted relaxation: starts of later rollouts take the
    previous start's sizes when they hold the new frame, and relax exactly as a fresh list would."""
    rng = np.random.default_rng(0)
    if walled:
        r0, tags, rlx = walled_channel(layers=3)
    else:
        r0, rlx = lattice(16, 16), periodic_box(16)
        tags = np.zeros(len(r0), int)
    fluid = (tags == FLUID)[:, None]
    frames = [np.where(fluid, r0 + rng.normal(0, 0.05 * DX, r0.shape), r0) for _ in range(2)]
    traces = []
    relax_jit = jax.jit(lambda r, nbrs: (traces.append(1), rlx.relax(r, r, nbrs, 0.01, 0.0, 2))[1])
    shapes = []
    for r in frames:
        nbrs = rlx.first_list(jnp.asarray(r))
        shapes.append(nbrs.idx.shape)
        out, after = relax_jit(jnp.asarray(r), nbrs)
        assert not bool(after.did_buffer_overflow)
        fresh, _ = rlx.relax(jnp.asarray(r), jnp.asarray(r), rlx.allocate(jnp.asarray(r)), 0.01, 0.0, 2)
        np.testing.assert_allclose(np.asarray(out), np.asarray(fresh), rtol=0, atol=1e-12)
    assert shapes[0] == shapes[1]
    assert len(traces) == 1, "the second rollout start recompiled the relaxation"
    # a list grown in a rollout becomes the next start's size
    bigger = rlx.allocate(jnp.asarray(frames[0]), extra_capacity=64)
    rlx.keep_list(bigger)
    assert rlx.first_list(jnp.asarray(frames[1])).idx.shape == bigger.idx.shape
