"""Density diffusion (delta-SPH) and particle shifting: the two solver options that act against
pressure noise and particle clustering (bench/sph/density.py, bench/sph/shifting.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from bench.sph.density import density_diffusion_rate  # noqa: E402
from bench.sph.free_surface import SURFACE_DIVERGENCE_GAP, surface_and_near  # noqa: E402
from bench.sph.kernel import QuinticKernel  # noqa: E402
from bench.sph.pairs import pair_geometry  # noqa: E402
from bench.sph.shifting import MAX_SHIFT, shifting_displacement  # noqa: E402

DX = 0.1


def _full_pairs(r: np.ndarray, cutoff: float):
    """A full list (self pairs included), sorted by the receiving particle, as jax-md's Sparse."""
    d = np.linalg.norm(r[:, None] - r[None], axis=-1)
    i, j = np.nonzero(d < cutoff)  # row-major: i ascending
    return pair_geometry(jnp.asarray(r), jnp.asarray(np.stack([j, i])), lambda a, b: a - b, coincide=1e-9 * DX)


def _lattice(nx: int, ny: int) -> np.ndarray:
    x, y = np.meshgrid((np.arange(nx) + 0.5) * DX, (np.arange(ny) + 0.5) * DX, indexing="ij")
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _centre(r: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(r - r.mean(0), axis=1)))


def _diffusion(r, rho, g=None, delta=0.1):
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(r, kernel.cutoff)
    dw = kernel.grad_w(pairs.d)
    fluid = jnp.ones(len(r), bool)
    g_at_r = None if g is None else jnp.tile(jnp.asarray(g), (len(r), 1))
    return np.asarray(
        density_diffusion_rate(jnp.asarray(rho), g_at_r, dw, pairs, fluid, DX**2, delta, DX, 10.0, 1.0, len(r))
    )


def test_density_diffusion_spreads_a_density_excess():
    r = _lattice(11, 11)
    rho = np.ones(len(r))
    k = _centre(r)
    rho[k] = 1.01
    rate = _diffusion(r, rho)
    assert rate[k] < 0  # the excess flows out ...
    near = np.linalg.norm(r - r[k], axis=1) < 1.5 * DX
    near[k] = False
    assert (rate[near] > 0).all()  # ... into the neighbours
    far = np.linalg.norm(r - r[k], axis=1) > 3 * DX
    assert np.abs(rate[far]).max() == 0.0


def test_density_diffusion_leaves_the_hydrostatic_profile():
    """rho = 1 + g (y_top - y) / c0^2 is the weakly compressible fluid at rest under gravity: the
    term must not smooth it away (Molteni's original would, driving a spurious flow)."""
    r = _lattice(9, 9)
    c0, g = 10.0, 1.0
    rho = 1.0 + g * (r[:, 1].max() - r[:, 1]) / c0**2
    np.testing.assert_allclose(_diffusion(r, rho, g=[0.0, -g]), 0.0, atol=1e-12)
    assert np.abs(_diffusion(r, rho, g=None)).max() > 1e-4  # without the correction it acts


def _shift(r, u, walls=None, coefficient=1.0, dt=1e-3):
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(r, kernel.cutoff)
    w, dw = kernel.w(pairs.d), kernel.grad_w(pairs.d)
    fluid = jnp.ones(len(r), bool) if walls is None else jnp.asarray(~walls)
    surface, near = surface_and_near(jnp.ones(len(r)), dw, pairs, fluid, DX**2, 2, len(r))
    return np.asarray(
        shifting_displacement(
            jnp.ones(len(r)),
            jnp.asarray(u),
            w,
            dw,
            pairs,
            fluid,
            surface | near,
            DX**2,
            DX,
            dt,
            coefficient,
            float(kernel.w(DX)),
            len(r),
        )
    )


def test_shifting_moves_a_displaced_particle_back():
    r = _lattice(13, 13)
    k = _centre(r)
    r[k] += [0.3 * DX, 0.1 * DX]  # towards its right neighbour
    u = np.full_like(r, 0.5)
    dr = _shift(r, u)
    assert np.dot(dr[k], [0.3, 0.1]) < 0  # back towards its lattice site
    assert 1e-9 < np.linalg.norm(dr[k]) < 0.3 * DX


def test_shifting_leaves_a_lattice_a_fluid_at_rest_and_the_walls():
    r = _lattice(13, 13)
    np.testing.assert_allclose(_shift(r, np.full_like(r, 0.5))[_centre(r)], 0.0, atol=1e-12)
    rough = r + np.random.default_rng(0).normal(0, 0.1 * DX, r.shape)
    assert np.abs(_shift(rough, np.zeros_like(r))).max() == 0.0  # D = A h |u| dt
    walls = r[:, 1] < 3 * DX
    dr = _shift(rough, np.full_like(r, 0.5), walls=walls)
    assert np.abs(dr[walls]).max() == 0.0 and np.abs(dr[~walls]).max() > 0


def _position_divergence(r: np.ndarray) -> np.ndarray:
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(r, kernel.cutoff)
    terms = -np.asarray(kernel.grad_w(pairs.d)) * np.asarray(pairs.d) * DX**2
    return np.bincount(np.asarray(pairs.i), weights=terms, minlength=len(r))


def _concentration(r: np.ndarray) -> np.ndarray:
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(r, kernel.cutoff)
    return np.bincount(np.asarray(pairs.i), weights=np.asarray(kernel.w(pairs.d)) * DX**2, minlength=len(r))


def test_position_divergence_tells_the_surface_where_the_concentration_does_not():
    """The surface test the shifting uses (div r < dim - 0.5): on a block roughened by 0.1 dx the
    top row and the interior stay apart in div r in every draw, and overlap in C in most."""
    r = _lattice(21, 12)
    mid = (r[:, 0] > 0.4) & (r[:, 0] < 1.7)
    top, inner = mid & (r[:, 1] > 1.1), mid & (r[:, 1] > 0.4) & (r[:, 1] < 0.8)
    overlaps = 0
    for seed in range(4):
        rough = r + np.random.default_rng(seed).normal(0, 0.1 * DX, r.shape)
        div_r, conc = _position_divergence(rough), _concentration(rough)
        assert div_r[top].max() < 2 - SURFACE_DIVERGENCE_GAP < div_r[inner].min()
        overlaps += conc[top].max() > conc[inner].min()
    assert overlaps >= 2


def test_shifting_at_a_free_surface_moves_only_along_it():
    """The top rows of a roughened block: the surface row and the rows within the kernel's reach of
    it are shifted only along the surface, so the block does not swell out of it; deeper inside the
    shift goes every way."""
    r = _lattice(21, 12)
    rough = r + np.random.default_rng(1).normal(0, 0.1 * DX, r.shape)
    dr = _shift(rough, np.full_like(r, 0.5))
    surface = _position_divergence(rough) < 2 - SURFACE_DIVERGENCE_GAP  # the block's four sides
    top = rough[:, 1].max()
    mid = np.abs(rough[:, 0] - rough[:, 0].mean()) < 5 * DX
    upper = mid & (rough[:, 1] > top - 5 * DX)
    assert (surface & upper).sum() >= 8 and (rough[surface & upper, 1] > top - 2 * DX).all()
    band = mid & (rough[:, 1] > top - 3 * DX)  # the surface row and the two below it
    assert (band & ~surface).sum() >= 5 and np.linalg.norm(dr[band & surface], axis=1).min() > 0
    # no part along the plain concentration gradient, computed here apart
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(rough, kernel.cutoff)
    g = (np.asarray(kernel.grad_w(pairs.d)) * np.asarray(pairs.inv_d))[:, None] * np.asarray(pairs.r_ij) * DX**2
    grad_c = np.stack([np.bincount(np.asarray(pairs.i), weights=g[:, a], minlength=len(r)) for a in (0, 1)], 1)
    along = np.sum(dr[band] * grad_c[band], axis=1) / np.linalg.norm(grad_c[band], axis=1)
    assert np.abs(along).max() < 1e-9 * np.abs(dr[band]).max()
    # so the rows at the surface are not pushed out through it on average
    assert dr[band, 1].mean() < 0.2 * np.linalg.norm(dr[band], axis=1).mean()
    deep = mid & (rough[:, 1] < top - 5 * DX) & (rough[:, 1] > 5 * DX)
    along_deep = np.sum(dr[deep] * grad_c[deep], axis=1) / np.linalg.norm(grad_c[deep], axis=1)
    assert np.abs(along_deep).max() > 0.1 * np.abs(dr[deep]).max()  # inside: not projected


@pytest.mark.parametrize("cap_hit", [False, True])
def test_shifting_is_capped_per_step(cap_hit):
    r = _lattice(13, 13)
    k = _centre(r)
    r[k] += [0.4 * DX, 0.0]
    dt = 1.0 if cap_hit else 1e-4
    dr = _shift(r, np.full_like(r, 1.0), dt=dt)
    size = np.linalg.norm(dr[k])
    if cap_hit:
        assert size == pytest.approx(MAX_SHIFT * DX)
    else:
        assert 1e-9 < size < MAX_SHIFT * DX


@pytest.mark.parametrize("shifting", [0.0, 2.0])
def test_the_carried_density_follows_the_shift(shifting):
    """A roughened periodic block moving as a whole: advection leaves the density alone, so all
    the summation density's change over steps is the shift's; the continuity density must see it
    (otherwise the fluid's pressure is blind to the compression the shift makes)."""
    from bench.sph.density import summation_density

    n_side = 16
    r = _lattice(n_side, n_side) + np.random.default_rng(3).normal(0, 0.15 * DX, (n_side**2, 2))
    box = (n_side * DX, n_side * DX)
    solver = _fluid_solver(len(r), dt=0.002, box=box, periodic=(True, True), particle_shifting=shifting)
    u = np.tile([1.0, 0.5], (len(r), 1))
    state, nbrs = solver.initial_state(np.mod(r, box), u)

    def summation(positions):
        pairs = _periodic_pairs(np.asarray(positions), box)
        return np.asarray(summation_density(QuinticKernel(2, DX).w(pairs.d), pairs, DX**2, len(r)))

    before = summation(state.r)
    state, nbrs = solver.advance(state, nbrs, 5)
    d_sum = summation(state.r) - before
    d_carried = np.asarray(state.rho) - 1.0
    if shifting == 0.0:
        np.testing.assert_allclose(d_sum, 0.0, atol=1e-10)  # rigid motion: nothing to follow
        np.testing.assert_allclose(d_carried, 0.0, atol=1e-10)
        return
    assert np.abs(d_sum).max() > 1e-3  # the shift did rearrange the particles
    assert np.corrcoef(d_sum, d_carried)[0, 1] > 0.9
    assert np.abs(d_carried - d_sum).max() < 0.3 * np.abs(d_sum).max()


def _periodic_pairs(r: np.ndarray, box):
    from scipy.spatial import cKDTree

    tree = cKDTree(np.mod(r, box), boxsize=box)
    coo = tree.sparse_distance_matrix(tree, 3 * DX, output_type="coo_matrix")
    order = np.lexsort((coo.col, coo.row))
    i, j = coo.row[order], coo.col[order]

    def displacement(a, b):
        d = a - b
        return d - jnp.asarray(box) * jnp.round(d / jnp.asarray(box))

    return pair_geometry(jnp.asarray(np.mod(r, box)), jnp.asarray(np.stack([j, i])), displacement, coincide=1e-9 * DX)


@pytest.mark.parametrize("bulk_summation", [False, True])
def test_bulk_summation_ties_the_density_to_the_particles_inside_and_not_at_the_surface(bulk_summation):
    """A roughened free block at rest: the continuity density stays at 1 wherever the particles
    are; with bulk_summation the particles beyond the kernel's reach of the surface take the
    summation density of their neighbours instead, and those at and near the surface keep the
    carried one (their summation density is low by the cut-off support)."""
    from bench.sph.density import summation_density

    r = _lattice(20, 16) + np.random.default_rng(4).normal(0, 0.05 * DX, (320, 2)) + 1.0
    solver = _fluid_solver(len(r), dt=1e-3, box=(4.0, 4.0), periodic=(False, False), bulk_summation=bulk_summation)
    state, nbrs = solver.initial_state(r)
    state, nbrs = solver.advance(state, nbrs, 1)
    kernel = QuinticKernel(2, DX)
    pairs = _full_pairs(np.asarray(state.r), kernel.cutoff)
    rho_sum = np.asarray(summation_density(kernel.w(pairs.d), pairs, DX**2, len(r)))
    surface, near = (
        np.asarray(a)
        for a in surface_and_near(
            jnp.ones(len(r)), kernel.grad_w(pairs.d), pairs, jnp.ones(len(r), bool), DX**2, 2, len(r)
        )
    )
    inside = ~surface & ~near
    carried = np.asarray(state.rho)
    assert inside.sum() > 40 and surface.sum() > 40
    assert np.abs(rho_sum[inside] - 1).max() > 5e-3  # the roughness shows in the summation density
    # the pressure inside sets the block moving a little; the carried density at the surface stays
    np.testing.assert_allclose(carried[~inside], 1.0, atol=1e-4)
    if bulk_summation:
        np.testing.assert_allclose(carried[inside], rho_sum[inside], rtol=1e-12)
    else:
        np.testing.assert_allclose(carried[inside], 1.0, atol=1e-4)
    assert rho_sum[surface].max() < 0.97  # what the surface would have got


def _fluid_solver(n: int, **config):
    """A solver for n fluid particles (no walls) with the continuity equation, c0 10, no viscosity."""
    from bench.sph.solver import SPHConfig, SPHSolver

    cfg = SPHConfig(dim=2, dx=DX, c0=10.0, viscosity=0.0, density_evolution=True, **config)
    return SPHSolver(cfg, np.zeros(n, int))


@pytest.mark.parametrize("option", [{"density_diffusion": 0.1}, {"bulk_summation": True}])
def test_the_continuity_options_need_the_continuity_equation(option):
    from bench.sph.solver import SPHConfig, SPHSolver

    cfg = SPHConfig(dim=2, dx=DX, dt=1e-3, box=(1.0, 1.0), periodic=(True, True), c0=10.0, viscosity=0.0, **option)
    with pytest.raises(ValueError, match=f"SPHConfig.{next(iter(option))} acts on the continuity density"):
        SPHSolver(cfg, np.zeros(4, int))
