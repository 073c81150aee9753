"""The rollout metrics (bench.metrics) on hand-made clouds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.metrics.aggregate import per_step_curves, summarize
from bench.metrics.chamfer import chamfer_distance
from bench.metrics.divergence import first_diverged_step, walls_crossed
from bench.metrics.kinetic_energy import kinetic_energy
from bench.metrics.position import position_mse
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig, TrajectoryMetrics
from bench.metrics.sinkhorn import sinkhorn_divergence, sinkhorn_divergence_info
from bench.metrics.sinkhorn_ott import sinkhorn_divergence_ott
from bench.sph.space import box_space

jax.config.update("jax_enable_x64", True)

DX = 0.05
BOX = (1.0, 1.0)


def lattice(n=20, dx=DX):
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.stack([(i.ravel() + 0.5) * dx, (j.ravel() + 0.5) * dx], axis=1)


def metadata(periodic=True, n=20):
    return {
        "dim": 2,
        "dx": DX,
        "dt": 0.01,
        "write_every": 10,
        "bounds": [[0.0, n * DX], [0.0, n * DX]],
        "periodic_boundary_conditions": [periodic, periodic, False],
    }


def test_position_mse_of_a_uniform_shift_is_d_squared_per_dimension():
    disp, _ = box_space(BOX, (True, True))
    x = lattice()
    d = np.array([0.01, -0.02])
    mse = position_mse(jnp.asarray(x + d)[None], jnp.asarray(x)[None], disp)
    np.testing.assert_allclose(float(mse[0]), np.sum(d**2) / 2, rtol=1e-12)
    assert float(position_mse(jnp.asarray(x)[None], jnp.asarray(x)[None], disp)[0]) == 0.0


def blob(n=300, centre=(0.5, 0.5), width=0.08, seed=0):
    """A Gaussian cloud: unlike a uniform one, its translates differ at Sinkhorn's blur scale
    (eps = 0.05 mean cost, blur ~ 0.09 here; a translated uniform cloud on a torus is unchanged)."""
    return np.mod(np.random.default_rng(seed).normal(centre, width, (n, 2)), 1.0)


def test_periodic_wraparound_does_not_inflate_mse_sinkhorn_or_chamfer():
    x = blob()
    shifted = x + np.array([0.05, 0.0])
    wrapped = np.mod(shifted + np.array([0.45, 0.0]), 1.0)  # a shift that crosses the seam ...
    base = np.mod(x + np.array([0.45, 0.0]), 1.0)  # ... compared with the truth shifted the same way
    disp, _ = box_space(BOX, (True, True))
    m1 = float(position_mse(jnp.asarray(shifted)[None], jnp.asarray(x)[None], disp)[0])
    m2 = float(position_mse(jnp.asarray(wrapped)[None], jnp.asarray(base)[None], disp)[0])
    np.testing.assert_allclose(m2, m1, rtol=1e-9)
    s1 = float(sinkhorn_divergence(jnp.asarray(shifted), jnp.asarray(x), BOX, (True, True)))
    s2 = float(sinkhorn_divergence(jnp.asarray(wrapped), jnp.asarray(base), BOX, (True, True)))
    np.testing.assert_allclose(s2, s1, rtol=1e-3)
    c1 = chamfer_distance(shifted, x, (0, 0), BOX, (True, True))
    c2 = chamfer_distance(wrapped, base, (0, 0), BOX, (True, True))
    np.testing.assert_allclose(c2, c1, rtol=1e-9)
    # without periodicity the seam crossing would count (sanity of the test)
    disp_free, _ = box_space(BOX, (False, False))
    assert float(position_mse(jnp.asarray(wrapped)[None], jnp.asarray(base)[None], disp_free)[0]) > 10 * m1


def test_sinkhorn_is_zero_for_identical_clouds_symmetric_and_grows_with_a_shift():
    x = jnp.asarray(blob())
    zero = float(sinkhorn_divergence(x, x, BOX, (True, True)))
    assert abs(zero) < 1e-6
    values = []
    for d in (0.01, 0.03, 0.1):
        y = jnp.mod(x + jnp.array([d, 0.0]), 1.0)
        a = float(sinkhorn_divergence(x, y, BOX, (True, True)))
        b = float(sinkhorn_divergence(y, x, BOX, (True, True)))
        np.testing.assert_allclose(a, b, rtol=1e-3)
        values.append(a)
    assert 0 < values[0] < values[1] < values[2]


@pytest.mark.parametrize("periodic", [(True, True), (False, False)])
def test_fused_sinkhorn_equals_ott_converged_and_does_not_depend_on_the_block(periodic):
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.uniform(0, 1, (500, 2)))
    y = jnp.mod(x + jnp.asarray(rng.normal(0, 0.02, (500, 2))), 1.0)[:450]  # unequal sizes too
    ott_dense = float(sinkhorn_divergence_ott(x, y, BOX, periodic, batch_size=None, threshold=1e-8))
    fused = sinkhorn_divergence_info(x, y, BOX, periodic, threshold=1e-7)
    assert np.all(np.asarray(fused.errors) <= 1e-7)
    np.testing.assert_allclose(float(fused.divergence), ott_dense, rtol=1e-4)
    other_block = float(sinkhorn_divergence(x, y, BOX, periodic, threshold=1e-7, block=96))  # 96 divides neither
    np.testing.assert_allclose(other_block, float(fused.divergence), rtol=1e-9)
    # the over-relaxed xy iteration (no Anderson) reaches the same value, in more iterations
    plain = sinkhorn_divergence_info(x, y, BOX, periodic, threshold=1e-7, anderson=0)
    assert np.all(np.asarray(plain.errors) <= 1e-7)
    np.testing.assert_allclose(float(plain.divergence), ott_dense, rtol=1e-4)
    assert int(fused.iterations[0]) <= int(plain.iterations[0])


def test_fused_sinkhorn_falls_back_to_the_exact_log_sum_exp_where_the_kernel_underflows():
    # near points carry small weights, the heavy weight sits far away: every term of the one-pass
    # float32 sum underflows, and the rows must be recomputed exactly rather than come back as inf
    from bench.metrics.sinkhorn import _Geometry, softmin

    rng = np.random.default_rng(2)
    x = rng.uniform(0.0, 0.2, (2, 40))
    y = np.concatenate([x + rng.normal(0, 0.01, x.shape), [[0.9], [0.9]]], axis=1)
    h = np.concatenate([np.full(40, -120.0), [0.0]])
    eps = 0.01
    geom = _Geometry(jnp.asarray(BOX), (False, False), 16, jnp.float32)
    got = np.asarray(softmin(jnp.asarray(eps), jnp.asarray(x), jnp.asarray(y), jnp.asarray(h), geom))
    c = ((x[:, :, None] - y[:, None, :]) ** 2).sum(0)
    z = h[None, :] - c / eps
    want = -eps * (z.max(1) + np.log(np.exp(z - z.max(1, keepdims=True)).sum(1)))
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_fused_sinkhorn_at_a_small_epsilon_still_matches_ott():
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.uniform(0, 1, (200, 2)))
    y = jnp.mod(x + jnp.asarray(rng.normal(0, 0.01, (200, 2))), 1.0)
    kw = dict(epsilon_scale=5e-3)  # below 0.01 the kernel runs in float64
    fused = sinkhorn_divergence_info(x, y, BOX, (False, False), threshold=1e-7, max_iterations=5000, **kw)
    assert np.all(np.asarray(fused.errors) <= 1e-7)
    ref = float(sinkhorn_divergence_ott(x, y, BOX, (False, False), batch_size=None, threshold=1e-8, **kw))
    np.testing.assert_allclose(float(fused.divergence), ref, rtol=1e-5)


def test_sinkhorn_of_one_particle_on_itself_is_zero_not_nan():
    x = jnp.asarray([[0.3, 0.4]])
    assert float(sinkhorn_divergence(x, x, BOX, (True, True))) == 0.0
    y = jnp.asarray([[0.3, 0.5]])
    # |d|^2; the float32 kernel holds ~7 digits
    np.testing.assert_allclose(float(sinkhorn_divergence(x, y, BOX, (True, True))), 0.01, rtol=1e-6)


def test_sinkhorn_rejects_empty_or_mismatched_clouds():
    x = jnp.zeros((5, 2))
    with pytest.raises(ValueError, match="empty"):
        sinkhorn_divergence(x[:0], x, BOX, (True, True))
    with pytest.raises(ValueError, match="one dimension"):
        sinkhorn_divergence(x, jnp.zeros((5, 3)), BOX, (True, True))


def test_chamfer_of_a_small_shift_is_twice_the_shift():
    x = lattice()
    d = 0.2 * DX
    c = chamfer_distance(x + np.array([d, 0.0]), x, (0, 0), BOX, (True, True))
    np.testing.assert_allclose(c, 2 * d, rtol=1e-9)
    assert chamfer_distance(x, x, (0, 0), BOX, (True, True)) == 0.0
    # walled box: a particle far outside is still found (no wrapping)
    c_out = chamfer_distance(
        np.concatenate([x, [[5.0, 0.5]]]), np.concatenate([x, [[0.5, 0.5]]]), (0, 0), BOX, (False, False)
    )
    assert c_out > 0


def test_kinetic_energy_has_no_half_and_uses_frame_time():
    disp, _ = box_space(BOX, (True, True))
    x = lattice()
    v = np.array([0.1, 0.0])
    frame_time = 0.1
    traj = np.stack([np.mod(x + k * frame_time * v, 1.0) for k in range(3)])
    e = kinetic_energy(jnp.asarray(traj), disp, frame_time, DX)
    np.testing.assert_allclose(np.asarray(e), DX**2 * len(x) * 0.01, rtol=1e-9)


def test_density_metrics_of_a_perfect_lattice_and_a_cluster():
    mc = MetricComputer(metadata())
    x = lattice()
    mae, dirichlet = mc.density_metrics(x[None])
    assert mae[0] < 1e-4  # the lattice sum 1.00006
    assert dirichlet[0] < 1e-20  # every gradient cancels by symmetry
    clustered = x.copy()
    clustered[:40] = clustered[:40] * 0.5 + 0.25  # compress a block of particles
    mae_c, dirichlet_c = mc.density_metrics(clustered[None])
    assert mae_c[0] > 100 * mae[0] and dirichlet_c[0] > 1e-6


def test_trajectory_metrics_are_zero_for_the_truth_and_flag_divergence():
    mc = MetricComputer(metadata(), MetricConfig(stride=2))
    x = lattice()
    rng = np.random.default_rng(2)
    truth = np.stack([np.mod(x + rng.normal(0, 0.001, x.shape) + 0.001 * k, 1.0) for k in range(6)])
    ptype = np.zeros(len(x), int)
    tm = mc.trajectory(truth, truth, ptype)
    assert tm.diverged_at is None
    for name in ("mse", "mse_fluid", "ekin", "chamfer"):
        assert np.all(tm.series[name][1] == 0.0), name
    assert np.all(np.abs(tm.series["sinkhorn"][1]) < 1e-6)
    bad = truth.copy()
    bad[3:] = np.nan
    tm_bad = mc.trajectory(bad, truth, ptype)
    assert tm_bad.diverged_at == 3
    assert len(tm_bad.series["mse"][1]) == 3 and np.isfinite(tm_bad.series["mse"][1]).all()
    hot = truth.copy()
    hot[4] = np.mod(hot[3] + 0.3 * rng.normal(size=x.shape), 1.0)  # 100x the kinetic energy at pair (3, 4)
    assert mc.trajectory(hot, truth, ptype).diverged_at is not None


def test_fluid_beyond_the_walls_is_diverged_a_wall_particle_or_a_periodic_axis_is_not():
    # a walled box of 26 dx whose bounds enclose 3 wall layers: the stored layer lies 2.5 dx inside
    # them, the fluid lattice 1 dx inside that. dam2d GNS_g put fluid 1.7 box lengths out, well
    # inside the former half-a-box-length allowance for a tank of length 5.6; the 0.9.0 chain's
    # ldc3d GNS put fluid 4.8 dx past the stored layer, inside the former allowance of 2 dx beyond
    # the bounds
    mc = MetricComputer(metadata(periodic=False, n=26), MetricConfig(stride=2))
    upper = 26 * DX
    layer = upper - 2.5 * DX
    x = lattice() + 3 * DX
    truth = np.stack([x] * 6)
    ptype = np.zeros(len(x), int)
    ptype[:20] = 1  # a row of wall particles
    assert mc.trajectory(truth, truth, ptype).diverged_at is None
    left = truth.copy()
    left[2:, 30, 0] = upper + 3 * DX  # a fluid particle 3 dx past the outer face, from frame 2 on
    assert mc.trajectory(left, truth, ptype).diverged_at == 2
    through = truth.copy()
    # 2.2 dx past the stored layer, still inside the bounds (from frame 2: the energy, sampled on
    # the frame pairs (0, 1), (2, 3), ..., sees no jump)
    through[2:, 30, 0] = layer + 2.2 * DX
    assert mc.trajectory(through, truth, ptype).diverged_at == 2
    grazing = truth.copy()
    grazing[2:, 30, 0] = layer + 1.5 * DX  # 1.5 dx past the layer: within the allowance
    assert mc.trajectory(grazing, truth, ptype).diverged_at is None
    wall_out = truth.copy()
    wall_out[2:, 5, 1] = -3 * DX  # a wall particle is not fluid leaving the tank
    assert mc.trajectory(wall_out, truth, ptype).diverged_at is None
    periodic = MetricComputer(metadata(periodic=True, n=26), MetricConfig(stride=2))
    assert periodic.trajectory(left, truth, ptype).diverged_at is None
    assert (
        first_diverged_step(left, [0, 0], [upper, upper], [True, False], DX) is None
    )  # out along a periodic axis only
    assert first_diverged_step(left, [0, 0], [upper, upper], [False, True], DX) == 2


def test_walls_crossed_names_the_walls_fluid_left_through():
    upper = 26 * DX
    frame = lattice() + 3 * DX
    fluid = np.ones(len(frame), bool)
    walls = dict(lower=[0, 0], upper=[upper, upper], periodic=[False, False], dx=DX)
    assert walls_crossed(frame, **walls, fluid=fluid) == []
    frame[30, 0] = upper + 3 * DX  # beyond the right wall
    frame[31, 1] = -3 * DX  # beyond the floor
    assert walls_crossed(frame, **walls, fluid=fluid) == ["x+", "y-"]
    fluid[31] = False  # a wall particle below the floor is no exit
    assert walls_crossed(frame, **walls, fluid=fluid) == ["x+"]
    assert walls_crossed(frame, **{**walls, "periodic": [True, False]}, fluid=fluid) == []
    frame[30, 0] = upper - 26 * DX - 3 * DX  # the same particle beyond the left wall instead
    assert walls_crossed(frame, **walls) == ["x-", "y-"]


def test_aggregation_time_mean_then_quantiles_and_divergence_count():
    a = TrajectoryMetrics({"mse": (np.arange(4), np.array([1.0, 1.0, 1.0, 1.0]))})
    b = TrajectoryMetrics({"mse": (np.arange(2), np.array([3.0, 5.0]))}, diverged_at=2)
    s = summarize([a, b])
    assert s["mse"]["mean"] == pytest.approx(2.5) and s["mse"]["n"] == 2
    assert s["mse"]["q25"] == pytest.approx(1.75) and s["mse"]["q75"] == pytest.approx(3.25)
    # diverged_at is the index of the first diverged step: rollout step 3
    assert s["diverged"] == {"count": 1, "first_diverged_step": 3, "n_trajectories": 2}
    curves = per_step_curves([a, b], "mse")
    np.testing.assert_array_equal(curves["count"], [2, 2, 1, 1])
    np.testing.assert_allclose(curves["mean"], [2.0, 3.0, 1.0, 1.0])


class _ScriptedSimulator:
    """A stand-in for bench.case.simulator.Simulator whose rollout returns given frames."""

    def __init__(self, frames, diverged_at=None, diverged_how=None):
        self.frames, self.diverged_at, self.diverged_how = frames, diverged_at, diverged_how

    def rollout(self, traj, ptype, n_steps, relax):
        from bench.case.simulator import RolloutResult

        zeros = np.zeros(n_steps)
        return RolloutResult(self.frames, zeros, zeros, self.diverged_at, 0, self.diverged_how)


def test_the_horizon_probe_says_how_a_rollout_diverged_energy_where_only_the_metrics_saw_it():
    from bench.horizon import HorizonProbe

    isl, n_steps = 2, 6
    x = lattice()
    rng = np.random.default_rng(3)
    frames = np.stack([np.mod(x + 0.002 * k + rng.normal(0, 0.0005, x.shape), 1.0) for k in range(isl + n_steps)])
    ptype = np.zeros(len(x), int)
    probe = HorizonProbe(metadata(), [(np.transpose(frames, (1, 0, 2)), ptype)], isl, n_steps)
    truth = frames[isl:]

    (exact,) = probe.outcomes(_ScriptedSimulator(truth))
    assert exact.held and exact.diverged_how is None and exact.mse == 0.0 < exact.still_mse

    hot = truth.copy()  # 100x the kinetic energy from step 4 on: the rollout itself saw nothing
    hot[4:] = np.mod(hot[3] + 0.3 * rng.normal(size=x.shape), 1.0)
    (energy,) = probe.outcomes(_ScriptedSimulator(hot))
    assert energy.diverged_at is not None and energy.diverged_how == "energy" and not energy.held

    crossed = truth.copy()  # the rollout stopped where fluid crossed a wall: its own word is kept
    crossed[3:] = np.nan
    (walls,) = probe.outcomes(_ScriptedSimulator(crossed, diverged_at=3, diverged_how="x+"))
    assert walls.diverged_at == 3 and walls.diverged_how == "x+" and not walls.held
