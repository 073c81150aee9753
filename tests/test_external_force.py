"""External-force treatment (`_g`), bench.case.external_force, against values derived independently."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate
from scipy.special import erf

from bench.case.external_force import (
    force_scale,
    kernel_h_for_sigma,
    kernel_smoothed_force,
    quintic_axis_std,
    resolve_force_treatment,
    rpf_erf_force,
    smoothing_sigma,
)
from bench.case.features import integrate as integrate_frame
from bench.case.features import normalization_stats, target_acceleration
from bench.scenes import get_scene
from bench.sph.space import box_space

jax.config.update("jax_enable_x64", True)

# the real LagrangeBench metadata values (neuralsph.md §0, paper Appendix D)
RPF2D_VEL_STD = [0.035877, 0.000685]
RPF3D_VEL_STD = [0.073901, 0.001400, 0.001137]
NOISE = 3e-4


def _meta(case, dim, dt, write_every, bounds, vel_std=None):
    return {
        "case": case,
        "dim": dim,
        "dt": dt,
        "write_every": write_every,
        "bounds": bounds,
        "periodic_boundary_conditions": [True, True, True],
        "vel_mean": [0.0] * dim,
        "vel_std": vel_std or [1e-3] * dim,
        "acc_mean": [0.0] * dim,
        "acc_std": [1e-4] * dim,
    }


RPF2D_META = _meta("RPF", 2, 5e-4, 100, [[0.0, 1.0], [0.0, 2.0]], RPF2D_VEL_STD)
RPF3D_META = _meta("RPF", 3, 1e-3, 100, [[0.0, 1.0], [0.0, 2.0], [0.0, 0.5]], RPF3D_VEL_STD)
DAM2D_META = _meta("DAM", 2, 3e-4, 100, [[0.0, 5.486], [0.0, 2.12]], [0.01, 0.01])


def _y_line(dim, ys, x=0.3, z=0.2):
    r = np.zeros((len(ys), dim))
    r[:, 0], r[:, 1] = x, ys
    if dim == 3:
        r[:, 2] = z
    return jnp.asarray(r)


# ---- scale and sigma ----------------------------------------------------------------------------
def test_force_scale_paper_values():
    assert force_scale(RPF2D_META) == pytest.approx(0.0025, rel=1e-12)
    assert force_scale(RPF3D_META) == pytest.approx(0.01, rel=1e-12)
    assert force_scale(DAM2D_META) == pytest.approx(0.0009, rel=1e-12)


def test_smoothing_sigma_rpf():
    s2 = smoothing_sigma(RPF2D_META, NOISE)
    s3 = smoothing_sigma(RPF3D_META, NOISE)
    assert s2 == pytest.approx(math.sqrt((0.035877**2 + 0.000685**2) / 2 + NOISE**2), rel=1e-12)
    assert s3 == pytest.approx(math.sqrt((0.073901**2 + 0.0014**2 + 0.001137**2) / 3 + NOISE**2), rel=1e-12)
    assert abs(s2 - 0.0254) < 1e-4  # the reference's ≈0.0254
    assert abs(s3 - 0.043) < 5e-4  # the reference's ≈0.043


# ---- a. free fall -------------------------------------------------------------------------------
def _free_fall_frames(x0, g, dt, write_every, n_frames):
    """Per-SPH-step semi-implicit Euler (v += dt g; x += dt v) from rest, stored every write_every steps."""
    x, v = x0.copy(), np.zeros_like(x0)
    frames = [x.copy()]
    for _ in range(n_frames - 1):
        for _ in range(write_every):
            v = v + dt * g
            x = x + dt * v
        frames.append(x.copy())
    return np.stack(frames)  # (T, N, dim)


def test_free_fall_g_target_is_zero():
    scene = get_scene("dam2d")
    dt, m = scene.dt("tiny"), scene.preset("tiny").write_every
    meta = _meta("DAM", 2, dt, m, scene.bounds("tiny"))
    grid = np.stack(np.meshgrid(np.arange(6) * 0.1 + 0.5, np.arange(4) * 0.1 + 0.5, indexing="ij"), -1).reshape(-1, 2)
    g = np.array([0.0, -scene.g_ext_magnitude])
    frames = _free_fall_frames(grid, g, dt, m, n_frames=8)

    acc = frames[2:] - 2.0 * frames[1:-1] + frames[:-2]  # (T-2, N, 2) per-frame second differences
    expected = (m * dt) ** 2 * g  # computed here, not by the module
    np.testing.assert_allclose(acc, np.broadcast_to(expected, acc.shape), rtol=0, atol=1e-14)
    assert np.abs(acc[..., 1]).min() > 1e-6  # the raw target is far from zero

    ft = resolve_force_treatment(scene, meta, "g")
    for k in range(acc.shape[0]):
        target = ft.subtract_from_target(jnp.asarray(acc[k]), jnp.asarray(frames[k + 1]))
        assert float(jnp.abs(target).max()) < 1e-14


# ---- b. smoothed RPF force ----------------------------------------------------------------------
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("sigma", [0.025375, 0.042681, 0.05])
def test_rpf_erf_force_values(dim, sigma):
    f = rpf_erf_force(sigma, dim)
    out = np.asarray(f(_y_line(dim, [0.0, 1.0, 2.0, 0.5, 1.5])))
    np.testing.assert_allclose(out[:, 0], [0.0, 0.0, 0.0, 1.0, -1.0], atol=1e-6)
    np.testing.assert_array_equal(out[:, 1:], 0.0)
    u = np.linspace(0.0, 1.0, 101)
    plus = np.asarray(f(_y_line(dim, 1.0 + u)))[:, 0]
    minus = np.asarray(f(_y_line(dim, 1.0 - u)))[:, 0]
    np.testing.assert_allclose(plus, -minus, atol=1e-12)  # odd about y = 1


def _square_wave_convolution(y, sigma):
    """∫ sq(y - z) N(z; 0, σ²) dz by quadrature, sq = +1 on [0, 1], -1 on (1, 2), period 2."""

    def sq(t):
        return 1.0 if np.mod(t, 2.0) <= 1.0 else -1.0

    def integrand(z):
        return sq(y - z) * np.exp(-0.5 * (z / sigma) ** 2) / (sigma * np.sqrt(2 * np.pi))

    jumps = sorted(y - j for j in np.arange(-20.0, 20.0) if abs(y - j) < 12 * sigma)
    return integrate.quad(integrand, -12 * sigma, 12 * sigma, points=jumps, limit=400, epsabs=1e-12)[0]


def test_rpf_erf_force_periodic_images_wide_sigma():
    sigma = 0.3  # wide enough that the images of the neighbouring periods matter
    f = rpf_erf_force(sigma, 2)
    ys = np.array([0.0, 0.1, 0.5, 0.9, 1.0, 1.3, 1.9, 2.0, 2.4, -0.3, 7.3, -11.6])  # also far outside [0, 2)
    got = np.asarray(f(_y_line(2, ys)))[:, 0]
    want = np.array([_square_wave_convolution(y, sigma) for y in ys])
    np.testing.assert_allclose(got, want, atol=1e-8)
    np.testing.assert_allclose(got[[0, 4, 7]], 0.0, atol=1e-6)
    # the three-term form (paper, Eq. 8 extended) is off at y = 0 and 2 for this sigma
    s = np.sqrt(2) * sigma
    three = [erf(y / s) - erf((y - 1) / s) + erf((y - 2) / s) for y in (0.0, 2.0)]
    assert min(abs(t) for t in three) > 1e-4


# ---- c. kernel route vs erf ---------------------------------------------------------------------
def _quintic(q):
    return np.maximum(3 - q, 0) ** 5 - 6 * np.maximum(2 - q, 0) ** 5 + 15 * np.maximum(1 - q, 0) ** 5


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_quintic_axis_std(dim):
    m0 = integrate.quad(lambda q: _quintic(q) * q ** (dim - 1), 0, 3, points=[1, 2])[0]
    m2 = integrate.quad(lambda q: _quintic(q) * q ** (dim + 1), 0, 3, points=[1, 2])[0]
    assert quintic_axis_std(dim) == pytest.approx(math.sqrt(m2 / m0 / dim), rel=1e-10)


@pytest.mark.parametrize("name, meta", [("rpf2d", RPF2D_META), ("rpf3d", RPF3D_META)])
def test_kernel_route_matches_erf(name, meta):
    scene = get_scene(name)
    dim, sigma = scene.dim, smoothing_sigma(meta, NOISE)
    r = _y_line(dim, np.linspace(0.0, 2.0, 2001))
    want = np.asarray(rpf_erf_force(sigma, dim)(r))
    raw = scene.force_fn(jnp)

    h = kernel_h_for_sigma(sigma, dim)
    smoothed = jax.jit(jax.vmap(kernel_smoothed_force(raw, h, dim, scene.tank_size, scene.periodic)))
    got = np.asarray(smoothed(r))
    assert np.abs(got - want).max() < 0.02  # relative to |f| = 1

    # with h = sigma the quintic kernel spreads over only 0.69 sigma: far off the erf form
    narrow = kernel_smoothed_force(raw, sigma, dim, scene.tank_size, scene.periodic)
    assert np.abs(np.asarray(narrow(r)) - want).max() > 0.1


@pytest.mark.parametrize("smoothing", ["none", "erf", "kernel"])
def test_constant_gravity_is_unchanged_by_smoothing(smoothing):
    scene = get_scene("dam2d")
    ft = resolve_force_treatment(scene, DAM2D_META, "g", smoothing=smoothing, sigma=0.05)
    r = jnp.asarray(np.random.default_rng(0).uniform([0.1, 0.1], [5.3, 2.0], size=(50, 2)))
    np.testing.assert_allclose(np.asarray(ft.smoothed_force_fn(r)), np.broadcast_to([0.0, -1.0], (50, 2)), atol=1e-13)
    np.testing.assert_allclose(np.asarray(ft.add_to_prediction(r)), np.broadcast_to([0.0, -9e-4], (50, 2)), atol=1e-16)


# ---- d. variants ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["tgv2d", "ldc2d"])
def test_g_variant_without_force_raises(name):
    meta = _meta(get_scene(name).case, 2, 4e-4, 100, [[0.0, 1.0], [0.0, 1.0]])
    with pytest.raises(ValueError) as err:
        resolve_force_treatment(get_scene(name), meta, "g")
    msg = str(err.value)
    assert name in msg and "no external force" in msg
    for ok in ("rpf2d", "rpf3d", "dam2d"):
        assert ok in msg


@pytest.mark.parametrize("name, meta", [("tgv2d", _meta("TGV", 2, 4e-4, 100, [[0, 1], [0, 1]])), ("rpf2d", RPF2D_META)])
def test_baseline_is_noop(name, meta):
    scene = get_scene(name)
    ft = resolve_force_treatment(scene, meta, "baseline")
    acc = jnp.asarray(np.random.default_rng(1).normal(size=(7, 2)))
    r = jnp.asarray(np.random.default_rng(2).uniform(0, 1, size=(7, 2)))
    assert ft.subtract_from_target(acc, r) is acc
    assert ft.add_to_prediction(r) is None
    if scene.has_external_force:
        np.testing.assert_array_equal(np.asarray(ft.input_feature_fn(r)), np.asarray(scene.force_fn(jnp)(r)))
    else:
        assert ft.input_feature_fn is None


def test_input_feature_smoothed_by_default_and_switchable():
    scene = get_scene("rpf2d")
    ft = resolve_force_treatment(scene, RPF2D_META, "g", noise_std=NOISE)
    r = _y_line(2, [1.0, 1.01, 0.5])
    np.testing.assert_allclose(np.asarray(ft.input_feature_fn(r))[:, 0], np.asarray(ft.smoothed_force_fn(r))[:, 0])
    assert abs(float(ft.input_feature_fn(r)[0, 0])) < 1e-12  # smoothed: 0 on the jump, raw: +1
    raw = dataclasses.replace(ft, input_feature="raw")
    np.testing.assert_array_equal(np.asarray(raw.input_feature_fn(r))[:, 0], [1.0, -1.0, 1.0])
    hash(ft)  # usable as a static jit argument


# ---- e. round trip -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, meta, smoothing",
    [
        ("rpf2d", RPF2D_META, "erf"),
        ("rpf2d", RPF2D_META, "kernel"),
        ("rpf3d", RPF3D_META, "erf"),
        ("dam2d", DAM2D_META, None),
    ],
)
def test_round_trip(name, meta, smoothing):
    scene = get_scene(name)
    ft = resolve_force_treatment(scene, meta, "g", smoothing=smoothing, noise_std=NOISE)
    rng = np.random.default_rng(3)
    hi = np.asarray(meta["bounds"])[:, 1]
    r = jnp.asarray(rng.uniform(0.0, hi, size=(40, scene.dim)))
    a = jnp.asarray(rng.normal(0.0, 1e-3, size=(40, scene.dim)))
    sub = ft.subtract_from_target(a, r)
    assert float(jnp.abs(sub - a).max()) > 1e-4  # something was subtracted
    np.testing.assert_allclose(np.asarray(sub + ft.add_to_prediction(r)), np.asarray(a), rtol=0, atol=1e-15)


def test_round_trip_through_target_and_integrate():
    """The normalised `_g` target fed back through features.integrate reproduces the true next frame."""
    scene = get_scene("rpf2d")
    ft = resolve_force_treatment(scene, RPF2D_META, "g", noise_std=NOISE)
    disp, shift = box_space((1.0, 2.0), (True, True))
    stats = normalization_stats(RPF2D_META, NOISE)
    rng = np.random.default_rng(4)
    x0 = rng.uniform([0, 0], [1, 2], size=(30, 2))
    steps = rng.normal(0.0, 0.01, size=(7, 30, 2))
    pos = np.mod(x0[:, None] + np.cumsum(steps, axis=0).swapaxes(0, 1), [1.0, 2.0])  # (N, 7, 2)
    pos = jnp.asarray(pos)
    isl = 6
    r_t = pos[:, isl - 1]
    target = ft.subtract_from_normalized_target(target_acceleration(pos, stats, disp, isl), r_t, stats)
    raw_acc = disp(pos[:, isl], pos[:, isl - 1]) - disp(pos[:, isl - 1], pos[:, isl - 2])
    want = (ft.subtract_from_target(raw_acc, r_t) - stats.acc_mean) / stats.acc_std
    np.testing.assert_allclose(np.asarray(target), np.asarray(want), rtol=1e-10, atol=1e-9)
    nxt = integrate_frame(target, pos[:, :isl], stats, disp, shift, external_acc=ft.add_to_prediction(r_t))
    np.testing.assert_allclose(np.asarray(disp(nxt, pos[:, isl])), 0.0, atol=1e-13)
