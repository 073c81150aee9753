"""LagrangeBench preprocessing (bench.case.features) against hand-computed numpy values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.case.features import (
    FeatureConfig,
    NormalizationStats,
    build_features,
    feature_config,
    integrate,
    normalization_stats,
    target_acceleration,
)
from bench.scenes import FLUID, MOVING_WALL, PAD, SOLID_WALL, get_scene
from bench.sph.space import box_space
from bench.train.noise import random_walk_noise

ISL = 6


def _metadata(case="TGV", dim=2, bounds=None, pbc=None, radius=0.1, **stats):
    bounds = bounds or [[0.0, 1.0]] * dim
    meta = {
        "case": case,
        "dim": dim,
        "bounds": bounds,
        # jax-sph writes [True]*3 even for walled scenes: the scene must override it
        "periodic_boundary_conditions": pbc or [True, True, True],
        "default_connectivity_radius": radius,
        "vel_mean": [0.0] * dim,
        "vel_std": [1.0] * dim,
        "acc_mean": [0.0] * dim,
        "acc_std": [1.0] * dim,
    }
    meta.update(stats)
    return meta


def _min_image(d, box, periodic):
    d = np.asarray(d, dtype=np.float64)
    return np.where(periodic, d - box * np.round(d / box), d)


# ---- 1. integrate inverts target_acceleration -------------------------------------------------------
@pytest.mark.parametrize("unroll", [0, 2])
def test_integrate_inverts_target_across_periodic_seam(unroll):
    rng = np.random.default_rng(0)
    box = np.array([1.0, 2.0])
    periodic = np.array([True, True])
    n, t = 64, ISL + 3
    start = rng.uniform(0, box, size=(1, n, 2))
    vel = rng.normal(0, 3e-3, size=(1, n, 2)) + rng.normal(0, 1e-3, size=(t, n, 2)).cumsum(0)
    traj = start + np.concatenate([np.zeros((1, n, 2)), vel[1:]]).cumsum(0)
    # particle 0 crosses the x seam at the predicted frame: 0.995 -> 0.998 -> 1.001 (wraps to 0.001)
    frame = ISL + unroll
    traj[:, 0, 0] = 0.995 + 0.003 * (np.arange(t) - frame + 2) + 1e-4 * (np.arange(t) - frame + 2) ** 2
    traj[:, 0, 1] = 0.5
    traj = np.mod(traj, box).transpose(1, 0, 2).astype(np.float32)  # (N, T, dim)
    assert traj[0, frame - 1, 0] > 0.99 and traj[0, frame, 0] < 0.01  # the seam is crossed

    meta = _metadata(
        dim=2,
        bounds=[[0.0, 1.0], [0.0, 2.0]],
        case="FOREIGN",
        pbc=[True, True],
        acc_mean=[1e-5, -2e-5],
        acc_std=[3e-4, 5e-4],
    )
    stats = normalization_stats(meta, noise_std=3e-4)
    disp, shift = box_space(box, periodic)
    target = target_acceleration(jnp.asarray(traj), stats, disp, ISL, unroll)

    # the normalised target by hand
    p0, p1, p2 = (traj[:, ISL - 2 + unroll + k].astype(np.float64) for k in range(3))
    acc = _min_image(p2 - p1, box, periodic) - _min_image(p1 - p0, box, periodic)
    std = np.sqrt(np.array([3e-4, 5e-4]) ** 2 + 3e-4**2)
    np.testing.assert_allclose(np.asarray(target), (acc - np.array([1e-5, -2e-5])) / std, atol=1e-3)

    window = jnp.asarray(traj[:, : ISL + unroll])
    nxt = np.asarray(integrate(target, window, stats, disp, shift))
    assert nxt.dtype == np.float32
    np.testing.assert_allclose(_min_image(nxt - traj[:, frame], box, periodic), 0.0, atol=1e-5)
    assert np.all((nxt >= 0) & (nxt < box))  # wrapped back into the box
    assert nxt[0, 0] < 0.01


def test_integrate_adds_external_acceleration():
    box, periodic = np.array([1.0, 1.0]), np.array([True, True])
    disp, shift = box_space(box, periodic)
    stats = NormalizationStats(*(jnp.asarray(v) for v in ([0.0, 0.0], [2.0, 2.0], [0.0, 0.0], [1.0, 1.0])))
    window = jnp.asarray([[[0.5, 0.5], [0.51, 0.52]]], dtype=jnp.float32)
    ext = jnp.asarray([[1e-3, -2e-3]], dtype=jnp.float32)
    nxt = integrate(jnp.asarray([[0.5, 0.25]]), window, stats, disp, shift, external_acc=ext)
    # v = (0.01, 0.02) + (1.0, 0.5) + (1e-3, -2e-3); x = mod(0.51 + vx, 1), mod(0.52 + vy, 1)
    np.testing.assert_allclose(np.asarray(nxt), [[(0.51 + 1.011) % 1.0, (0.52 + 0.518) % 1.0]], atol=1e-6)


# ---- 2. vel_hist and isotropic statistics ---------------------------------------------------------
def test_vel_hist_layout_and_normalisation():
    rng = np.random.default_rng(1)
    n = 10
    box = np.array([1.0, 1.0])
    pos = rng.uniform(0.2, 0.8, size=(n, ISL, 2)).astype(np.float32)
    pos[3, :, 0] = [0.97, 0.99, 0.01, 0.03, 0.05, 0.07]  # crosses the periodic x seam
    meta = _metadata(vel_mean=[0.1, -0.2], vel_std=[0.5, 2.0])
    stats = normalization_stats(meta, noise_std=0.3)
    cfg = feature_config(meta, get_scene("tgv2d"), magnitude_features=True)
    f = build_features(jnp.asarray(pos), jnp.zeros(n, jnp.int32), jnp.arange(n), jnp.arange(n), stats, cfg)

    std = np.sqrt(np.array([0.5, 2.0]) ** 2 + 0.09)
    expected = np.zeros((n, (ISL - 1) * 2))
    for k in range(ISL - 1):
        v = _min_image(pos[:, k + 1].astype(np.float64) - pos[:, k], box, True)
        expected[:, 2 * k] = (v[:, 0] - 0.1) / std[0]
        expected[:, 2 * k + 1] = (v[:, 1] + 0.2) / std[1]
    np.testing.assert_allclose(np.asarray(f["vel_hist"]), expected, atol=1e-5)
    np.testing.assert_allclose(f["vel_hist"][3, 0::2], (0.02 - 0.1) / std[0], atol=1e-4)  # seam: +0.02, not -0.98
    mag = np.hypot(expected[:, 0::2], expected[:, 1::2])
    np.testing.assert_allclose(np.asarray(f["vel_mag"]), mag, atol=1e-5)
    assert "bound" not in f and "force" not in f


def test_isotropic_stats_by_hand():
    meta = _metadata(vel_mean=[1.0, 3.0], vel_std=[1.0, 3.0], acc_mean=[-1.0, 0.0], acc_std=[2.0, 4.0])
    iso = normalization_stats(meta, noise_std=0.5, isotropic=True)
    # isotropic before inflation: vel std sqrt((1 + 9)/2) = sqrt(5), then sqrt(5 + 0.25)
    np.testing.assert_allclose(iso.vel_mean, [2.0, 2.0])
    np.testing.assert_allclose(iso.vel_std, [np.sqrt(5.25)] * 2, rtol=1e-6)
    np.testing.assert_allclose(iso.acc_mean, [-0.5, -0.5])
    np.testing.assert_allclose(iso.acc_std, [np.sqrt(10.25)] * 2, rtol=1e-6)
    aniso = normalization_stats(meta, noise_std=0.5, isotropic=False)
    np.testing.assert_allclose(aniso.vel_mean, [1.0, 3.0])
    np.testing.assert_allclose(aniso.vel_std, [np.sqrt(1.25), np.sqrt(9.25)], rtol=1e-6)
    np.testing.assert_allclose(aniso.acc_std, [np.sqrt(4.25), np.sqrt(16.25)], rtol=1e-6)


# ---- 3. bound only along non-periodic axes -----------------------------------------------------------
@pytest.mark.parametrize(
    "case, dim, columns",
    [("LDC", 2, (0, 1)), ("LDC", 3, (0, 1)), ("TGV", 2, ()), ("TGV", 3, ())],
)
def test_bound_only_for_non_periodic_axes(case, dim, columns):
    lo, hi, r = np.array([0.0, 0.0, 0.0])[:dim], np.array([1.2, 1.5, 0.5])[:dim], 0.1
    meta = _metadata(case=case, dim=dim, bounds=[[a, b] for a, b in zip(lo, hi)], radius=r)
    cfg = feature_config(meta, None)
    rng = np.random.default_rng(2)
    n = 12
    last = rng.uniform(lo, hi, size=(n, dim))
    last[0, 0] = 0.03  # 0.3 R from the lower x wall
    last[1, 1] = hi[1] - 0.05  # 0.5 R below the upper y wall
    last[2, 0] = -0.02  # outside the lower x wall: negative distance
    last[3, 1] = hi[1] + 0.5  # far outside: clipped to -1
    pos = np.repeat(last[:, None], ISL, axis=1).astype(np.float32)
    pos[:, 0] += 0.01  # earlier frames must not matter
    f = build_features(
        jnp.asarray(pos), jnp.zeros(n, jnp.int32), jnp.arange(n), jnp.arange(n), normalization_stats(meta), cfg
    )
    if not columns:
        assert "bound" not in f
        return
    cols = list(columns)
    expected = np.clip(np.concatenate([last[:, cols] - lo[cols], hi[cols] - last[:, cols]], axis=1) / r, -1, 1)
    assert f["bound"].shape == (n, 2 * len(cols)) == (n, 4)
    np.testing.assert_allclose(np.asarray(f["bound"]), expected, atol=1e-5)
    assert np.all(np.abs(np.asarray(f["bound"])) <= 1.0)
    assert f["bound"][0, 0] == pytest.approx(0.3, abs=1e-5)
    assert f["bound"][1, 3] == pytest.approx(0.5, abs=1e-4)
    assert f["bound"][2, 0] == pytest.approx(-0.2, abs=1e-5)
    assert f["bound"][3, 3] == -1.0


def test_wall_distance_from_the_stored_layer_sees_the_wall_before_fluid_crosses_it(make_dataset):
    # a cpu-scale walled dataset: the bounds lie 2.5 dx beyond the one stored wall layer, more than
    # one radius (1.45 dx), so LagrangeBench's bound feature reads 1 for every fluid particle inside;
    # measured from the stored layer it says how far the wall is, up to wall_distance_reach radii
    from bench.data.h5format import read_split
    from bench.data.metadata import load_metadata

    folder, _, _ = make_dataset("dam2d", n_runs=3, n_frames=8)
    meta = load_metadata(folder)
    traj = read_split(folder, "train")[0]
    fluid = traj.particle_type == FLUID
    pos = jnp.asarray(traj.position[:ISL].swapaxes(0, 1))
    ptype = jnp.asarray(traj.particle_type)
    idx = jnp.arange(len(fluid))
    stats = normalization_stats(meta)
    plain = build_features(pos, ptype, idx, idx, stats, feature_config(meta, None))["bound"]
    assert np.all(np.asarray(plain)[fluid] == 1.0)
    layered = build_features(
        pos, ptype, idx, idx, stats, feature_config(meta, None, wall_distance="wall_layer", wall_distance_reach=4.0)
    )["bound"]
    layered = np.asarray(layered)
    dx, r = float(meta["dx"]), float(meta["default_connectivity_radius"])
    lo, hi = np.asarray(meta["bounds"])[:, 0] + 2.5 * dx, np.asarray(meta["bounds"])[:, 1] - 2.5 * dx
    last = traj.position[ISL - 1]
    expected = np.clip(np.concatenate([last - lo, hi - last], axis=1) / r, -1.0, 4.0)
    np.testing.assert_allclose(layered, expected, atol=1e-5)
    # the stored wall layer itself is at distance 0 on its axis, the fluid next to it about 1 dx away
    wall_rows = np.asarray(traj.position[ISL - 1])[~fluid]
    assert np.min(np.abs(wall_rows - lo[None]).min(axis=1)) < 1e-5
    near = layered[fluid].min(axis=1)
    assert near.min() == pytest.approx(dx / r, abs=0.15) and np.mean(near < 4.0) > 0.3
    with pytest.raises(ValueError, match="wall_distance"):
        feature_config(meta, None, wall_distance="walls")


def test_force_feature_from_scene():
    meta = _metadata(case="RPF", dim=2, bounds=[[0.0, 1.0], [0.0, 2.0]])
    cfg = feature_config(meta, get_scene("rpf2d"))
    pos = np.zeros((2, ISL, 2), np.float32)
    pos[:, :, 0] = 0.5
    pos[0, :, 1], pos[1, :, 1] = 0.4, 1.6
    pos[0, :-1, 1] = 1.6  # only the most recent frame counts
    f = build_features(
        jnp.asarray(pos), jnp.zeros(2, jnp.int32), jnp.arange(2), jnp.arange(2), normalization_stats(meta), cfg
    )
    np.testing.assert_allclose(np.asarray(f["force"]), [[1.0, 0.0], [-1.0, 0.0]])
    assert "force" not in build_features(
        jnp.asarray(pos),
        jnp.zeros(2, jnp.int32),
        jnp.arange(2),
        jnp.arange(2),
        normalization_stats(meta),
        feature_config(meta, None),
    )


# ---- 4. random-walk noise --------------------------------------------------------------------------
def test_random_walk_noise():
    n, t, sigma = 20000, ISL + 3, 3e-4
    box, periodic = np.array([1.0, 1.0]), np.array([True, True])
    _, shift = box_space(box, periodic)
    rng = np.random.default_rng(3)
    pos = np.repeat(rng.uniform(0, 1, size=(n, 1, 2)), t, axis=1)
    pos += rng.normal(0, 1e-3, size=pos.shape).cumsum(1)
    pos = np.mod(pos, 1.0).astype(np.float32)
    ptype = np.full(n, FLUID, np.int32)
    ptype[:300] = SOLID_WALL
    ptype[300:400] = MOVING_WALL
    ptype[400:500] = PAD
    key = jax.random.PRNGKey(7)
    noisy = np.asarray(random_walk_noise(key, jnp.asarray(pos), jnp.asarray(ptype), sigma, ISL, shift_fn=shift))
    noise = _min_image(noisy.astype(np.float64) - pos, box, periodic)  # (N, T, dim)

    assert noisy.shape == pos.shape and np.all((noisy >= 0) & (noisy < 1))
    np.testing.assert_array_equal(noisy[:500], pos[:500])  # kinematic particles untouched
    fluid = noise[500:]
    np.testing.assert_allclose(fluid[:, 0], 0.0, atol=1e-7)  # the first frame carries no noise
    for k in range(ISL, t):  # frames after the window: the last input frame's noise
        np.testing.assert_allclose(fluid[:, k], fluid[:, ISL - 1], atol=2e-7)
    # noise_std is the std of the last velocity noise (a random walk of isl-1 steps)
    last_vel_noise = fluid[:, ISL - 1] - fluid[:, ISL - 2]
    assert np.std(last_vel_noise) == pytest.approx(sigma, rel=0.03)
    assert abs(np.mean(last_vel_noise)) < 0.03 * sigma
    # position noise integrates it: var = sigma²/5 · (1² + ... + 5²) = 11 sigma²
    assert np.std(fluid[:, ISL - 1]) == pytest.approx(np.sqrt(11) * sigma, rel=0.03)
    first_vel_noise = fluid[:, 1] - fluid[:, 0]
    assert np.std(first_vel_noise) == pytest.approx(sigma / np.sqrt(ISL - 1), rel=0.03)

    again = np.asarray(random_walk_noise(key, jnp.asarray(pos), jnp.asarray(ptype), sigma, ISL, shift_fn=shift))
    np.testing.assert_array_equal(again, noisy)
    other = np.asarray(
        random_walk_noise(jax.random.PRNGKey(8), jnp.asarray(pos), jnp.asarray(ptype), sigma, ISL, shift_fn=shift)
    )
    assert not np.array_equal(other[500:], noisy[500:])


# ---- 5. edges --------------------------------------------------------------------------------------
def test_edges_padding_and_relative_displacement():
    r = 0.1
    meta = _metadata(case="LDC", dim=3, bounds=[[0.0, 1.0], [0.0, 1.0], [0.0, 0.5]], radius=r)
    cfg = feature_config(meta, None)
    assert cfg.periodic == (False, False, True)
    n = 4
    last = np.array([[0.5, 0.5, 0.02], [0.55, 0.48, 0.48], [0.02, 0.5, 0.25], [0.98, 0.5, 0.25]])
    pos = np.repeat(last[:, None], ISL, axis=1).astype(np.float32)
    senders = np.array([0, 1, 2, 3, 0, n, 2, n])
    receivers = np.array([1, 0, 3, 2, 0, 1, n, n])
    f = build_features(
        jnp.asarray(pos),
        jnp.zeros(n, jnp.int32),
        jnp.asarray(senders),
        jnp.asarray(receivers),
        normalization_stats(meta),
        cfg,
    )
    rel = np.asarray(f["rel_disp"])
    dist = np.asarray(f["rel_dist"])
    assert rel.shape == (8, 3) and dist.shape == (8, 1)
    # edge 0: receiver 1 - sender 0 = (0.05, -0.02, 0.46 -> -0.04 through the periodic z seam)
    np.testing.assert_allclose(rel[0], np.array([0.05, -0.02, -0.04]) / r, atol=1e-5)
    np.testing.assert_allclose(rel[1], -rel[0], atol=1e-5)
    # x is walled: 0.98 - 0.02 = 0.96, not the minimum image -0.04
    np.testing.assert_allclose(rel[2], np.array([0.96, 0.0, 0.0]) / r, atol=1e-5)
    np.testing.assert_allclose(dist[:4, 0], np.linalg.norm(rel[:4], axis=1), atol=1e-5)
    np.testing.assert_allclose(rel[4], 0.0)  # self-edge
    np.testing.assert_array_equal(rel[5:], 0.0)  # padding edges (index N)
    np.testing.assert_array_equal(dist[5:], 0.0)
    np.testing.assert_array_equal(np.asarray(f["senders"]), senders)
    np.testing.assert_array_equal(np.asarray(f["receivers"]), receivers)

    # the self-edge's zero distance has a finite gradient (safe norm)
    def total(p):
        return build_features(
            p, jnp.zeros(n, jnp.int32), jnp.asarray(senders), jnp.asarray(receivers), normalization_stats(meta), cfg
        )["rel_dist"].sum()

    assert np.all(np.isfinite(np.asarray(jax.grad(total)(jnp.asarray(pos)))))


def test_feature_config_is_static_and_jittable():
    meta = _metadata(case="LDC", dim=2, bounds=[[0.0, 1.2], [0.0, 1.2]], radius=0.05)
    cfg = feature_config(meta, None)
    assert isinstance(cfg, FeatureConfig) and cfg.periodic == (False, False) and cfg.box == (1.2, 1.2)
    hash(cfg)
    stats = normalization_stats(meta, 3e-4)
    pos = jnp.full((3, ISL, 2), 0.6, jnp.float32)
    jitted = jax.jit(build_features, static_argnums=5)
    f = jitted(pos, jnp.zeros(3, jnp.int32), jnp.arange(3), jnp.arange(3), stats, cfg)
    assert f["vel_hist"].shape == (3, 10) and f["bound"].shape == (3, 4)


@pytest.mark.parametrize(
    "case, dim, pbc, scene_axes, lagrangebench_axes",
    [
        ("LDC", 2, [True, True, True], (False, False), (True, True)),  # LagrangeBench's published LDC2D
        ("LDC", 3, [False, False, True], (False, False, True), (True, True, True)),  # ours: walls x, y; z periodic
        ("LDC", 2, [False, False], (False, False), (False, False)),  # ours: honest flags
        ("TGV", 2, [True, True, True], (True, True), (True, True)),
    ],
)
def test_lagrangebench_feature_periodicity_reads_the_flags_as_lagrangebench(
    case, dim, pbc, scene_axes, lagrangebench_axes
):
    """LagrangeBench wraps every axis as soon as one flag is periodic and builds `bound` only when
    none is: an imported LagrangeBench model must see those inputs; the scene mode keeps walls."""
    from bench.data.metadata import model_periodicity

    meta = _metadata(case=case, dim=dim, pbc=pbc, bounds=[[0.0, 1.0]] * dim)
    assert model_periodicity(meta, "scene") == scene_axes
    assert model_periodicity(meta, "lagrangebench") == lagrangebench_axes
    n = 5
    pos = jnp.asarray(np.random.default_rng(0).uniform(0.1, 0.9, (n, ISL, dim)), jnp.float32)
    for mode, axes in (("scene", scene_axes), ("lagrangebench", lagrangebench_axes)):
        cfg = feature_config(meta, None, periodic=model_periodicity(meta, mode))
        f = build_features(pos, jnp.zeros(n, jnp.int32), jnp.arange(n), jnp.arange(n), normalization_stats(meta), cfg)
        walled = sum(not a for a in axes)
        assert (f["bound"].shape[1] if "bound" in f else 0) == 2 * walled, (mode, axes)
    with pytest.raises(ValueError, match="feature periodicity 'jax'"):
        model_periodicity(meta, "jax")
