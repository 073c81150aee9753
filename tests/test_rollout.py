"""Rollouts (bench.case.simulator): an oracle reproduces the stored trajectory; relaxation and divergence."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.case.simulator import OracleModel, Simulator, oracle_params_for_step
from bench.data.h5format import read_split
from bench.metrics.rollout_metrics import MetricComputer, MetricConfig
from bench.relax import RelaxationConfigError, RelaxParams
from bench.scenes import FLUID
from bench.train.config import TrainConfig
from bench.train.trainer import Trainer

jax.config.update("jax_enable_x64", True)

TINY = dict(
    latent_size=8,
    num_mp_steps=1,
    noise_std=0.0,
    step_max=0,
    pushforward_steps=(-1,),
    pushforward_unrolls=(0,),
    pushforward_probs=(1,),
)


def simulator(folder, variant="baseline", oracle=False):
    trainer = Trainer(TrainConfig(variant=variant, **TINY), folder)
    params = trainer.init_state().params
    sim = Simulator.from_case(trainer.case, params)
    if oracle:
        sim = Simulator(
            OracleModel(), None, sim.stats, sim.fcfg, sim.graph, sim.force, sim.metadata, sim.scene, sim.isl
        )
    return sim, trainer


def oracle_case(folder):
    """(simulator with the oracle model, test trajectory, its positions (N, T, dim) in float64,
    rollout steps it holds, the oracle's params_for_step)."""
    sim, _ = simulator(folder, oracle=True)
    traj = read_split(folder, "test")[0]
    pos = np.swapaxes(traj.position, 0, 1).astype(np.float64)
    return sim, traj, pos, pos.shape[1] - sim.isl, oracle_params_for_step(sim, pos)


@pytest.mark.parametrize(
    "scene,variant", [("tgv2d", "baseline"), ("ldc2d", "baseline"), ("rpf2d", "g"), ("dam2d", "g")]
)
def test_oracle_rollout_reproduces_the_stored_trajectory(make_dataset, scene, variant):
    folder, _, _ = make_dataset(scene, n_runs=3, n_frames=30)
    sim, _ = simulator(folder, variant, oracle=True)
    traj = read_split(folder, "test")[0]
    pos = np.swapaxes(traj.position, 0, 1).astype(np.float64)  # (N, T, dim)
    n_steps = pos.shape[1] - sim.isl
    res = sim.rollout(pos, traj.particle_type, n_steps, params_for_step=oracle_params_for_step(sim, pos))
    truth = np.swapaxes(pos[:, sim.isl :], 0, 1)
    assert res.diverged_at is None
    # positions are O(1); float64 round-off accumulates over the steps
    np.testing.assert_allclose(res.positions, truth, rtol=0, atol=1e-12)
    assert res.model_s.shape == (n_steps,) and np.all(res.model_s > 0) and np.all(res.relax_s == 0)


def test_relaxed_rollout_keeps_walls_on_the_truth_and_times_the_relaxation(make_dataset):
    folder, _, _ = make_dataset("ldc2d", n_runs=3, n_frames=20)
    sim, _ = simulator(folder)
    traj = read_split(folder, "test")[0]
    pos = np.swapaxes(traj.position, 0, 1).astype(np.float64)
    walls = traj.particle_type != FLUID
    for walls_first in (True, False):
        res = sim.rollout(pos, traj.particle_type, 8, RelaxParams(loops=2, alpha=0.01), walls_first=walls_first)
        assert res.diverged_at is None
        np.testing.assert_array_equal(res.positions[:, walls], np.swapaxes(pos[walls, sim.isl : sim.isl + 8], 0, 1))
        assert np.all(res.relax_s > 0)
    # float32 positions (as stored) stay float32 through the relaxation, with jax_enable_x64 on
    res32 = sim.rollout(pos.astype(np.float32), traj.particle_type, 4, RelaxParams(loops=2, alpha=0.01))
    assert res32.positions.dtype == np.float32 and res32.diverged_at is None
    plain = sim.rollout(pos, traj.particle_type, 8)
    relaxed = sim.rollout(pos, traj.particle_type, 8, RelaxParams(loops=2, alpha=0.01))
    assert np.abs(relaxed.positions - plain.positions)[:, ~walls].max() > 0


def test_a_too_large_alpha_is_flagged_diverged_not_nan(make_dataset):
    folder, _, _ = make_dataset("tgv2d", n_runs=3, n_frames=40)
    sim, traj, pos, n_steps, oracle = oracle_case(folder)
    res = sim.rollout(pos, traj.particle_type, n_steps, RelaxParams(loops=5, alpha=50.0), params_for_step=oracle)
    mc = MetricComputer(sim.metadata, MetricConfig(stride=1))
    truth = np.swapaxes(pos[:, sim.isl :], 0, 1)
    tm = mc.trajectory(res.positions, truth, traj.particle_type, res.diverged_at)
    assert tm.diverged_at is not None and tm.diverged_at < n_steps
    for name, (_, values) in tm.series.items():
        assert np.isfinite(values).all(), name
    # a small alpha on the oracle stays sane
    ok = sim.rollout(pos, traj.particle_type, n_steps, RelaxParams(loops=1, alpha=0.001), params_for_step=oracle)
    assert mc.trajectory(ok.positions, truth, traj.particle_type, ok.diverged_at).diverged_at is None


def test_fluid_pushed_through_a_wall_stops_the_rollout_there(make_dataset):
    # the oracle, except that at step 3 one fluid particle is kicked 3 dx past the right bound (the
    # outer face of the wall layers): far less than the half box length the old test allowed
    folder, _, _ = make_dataset("ldc2d", n_runs=3, n_frames=30)
    sim, traj, pos, n_steps, oracle = oracle_case(folder)
    fluid = np.flatnonzero(traj.particle_type == FLUID)
    j = fluid[np.argmax(pos[fluid, sim.isl + 3, 0])]
    upper, dx = sim.fcfg.bounds_hi[0], float(sim.metadata["dx"])
    kick = (upper - pos[j, sim.isl + 3, 0] + 3 * dx) / float(sim.stats.acc_std[0])

    def kicked(t):
        acc = oracle(t)
        return acc.at[j, 0].add(kick) if t == 3 else acc

    res = sim.rollout(pos, traj.particle_type, n_steps, params_for_step=kicked)
    assert res.diverged_at == 3 and res.diverged_how == "x+"
    assert np.isfinite(res.positions[:3]).all() and np.isnan(res.positions[3:]).all()
    assert upper + 2 * dx < upper + 0.5 * (upper - sim.fcfg.bounds_lo[0])  # the old test would not have seen it


def test_a_model_that_clusters_the_fluid_stops_the_rollout_there(make_dataset):
    # the oracle, except that step 3 squeezes every particle 10x toward the box centre (100x the
    # density): the next step's graph would need ~100x the pairs; the rollout is diverged at step 4
    # instead of growing the list toward N^2 (each size recompiling the model step)
    from bench.case import graph as nb

    folder, _, _ = make_dataset("tgv2d", n_runs=3, n_frames=30)
    sim, traj, pos, n_steps, oracle = oracle_case(folder)
    truth3 = pos[:, sim.isl + 3]
    centre = 0.5 * (np.asarray(sim.fcfg.bounds_lo) + np.asarray(sim.fcfg.bounds_hi))
    squeezed = centre + 0.1 * (truth3 - centre)
    squeeze = jnp.asarray((squeezed - truth3) / np.asarray(sim.stats.acc_std))

    def clustering(t):
        acc = oracle(t)
        return acc + squeeze if t == 3 else acc

    res = sim.rollout(pos, traj.particle_type, n_steps, params_for_step=clustering)
    assert res.diverged_at == 4 and res.diverged_how == "collapsed"
    np.testing.assert_allclose(res.positions[3], squeezed, rtol=0, atol=1e-9)  # the step did cluster them
    assert np.isfinite(res.positions[:4]).all() and np.isnan(res.positions[4:]).all()
    assert 0 < res.reallocations <= int(np.ceil(np.log(nb.COLLAPSE_FACTOR) / np.log(1.5))) + 1


def test_an_evaluation_reports_the_mse_of_standing_still_on_its_chunks(make_dataset):
    # the reference every MSE_n is read against: every particle left at its last input position,
    # computed here by hand from the stored chunks (LDC: no periodic axis, so no minimum image)
    from bench.evaluate import evaluate_split, split_chunks

    folder, _, _ = make_dataset("ldc2d", n_runs=3, n_frames=20)
    sim, _ = simulator(folder)
    n_steps = 8
    ev = evaluate_split(sim, folder, "test", n_steps=n_steps, metric_config=MetricConfig(stride=4, metrics=("mse",)))
    by_hand = []
    for traj, _ in split_chunks(folder, "test", sim.isl, n_steps):
        truth, last = traj[:, sim.isl : sim.isl + n_steps], traj[:, sim.isl - 1 : sim.isl]
        by_hand.append(np.mean((truth - last) ** 2))
    assert len(by_hand) >= 1 and np.mean(by_hand) > 0
    summary = ev.summary()
    np.testing.assert_allclose(summary["still_mse"], np.mean(by_hand), rtol=1e-6)
    # a real model's own MSE is a different number (the reference is not the model's score)
    assert summary["metrics"]["mse"]["mean"] != pytest.approx(summary["still_mse"], rel=1e-3)


@pytest.mark.parametrize("scene", ["tgv2d", "dam2d"])
def test_relaxation_momentum_carries_its_fraction_of_the_displacement_into_velocity(make_dataset, scene):
    # with the oracle, each frame is the relaxation of (last frame + the model's velocity), the model's
    # velocity being the window's last plus the true acceleration. The window's velocity after a
    # relaxed step is the model's plus f x the relaxation's displacement: f = 1 (the authors') is the
    # stored frames' difference, f = 0 (without momentum) leaves the truth's own velocity, whatever
    # the relaxation did before
    folder, _, _ = make_dataset(scene, n_runs=3, n_frames=20)
    sim, traj, pos, _, oracle = oracle_case(folder)
    ptype, n, isl = traj.particle_type, 8, sim.isl
    fluid = ptype == FLUID
    disp, shift = sim.graph.space()
    _, relax_fn = sim.relaxation(ptype, False)
    rlx_nbrs = sim.relaxation(ptype, False)[0].allocate(jnp.asarray(pos[:, isl - 1]), extra_capacity=8)
    truth = jnp.asarray(np.swapaxes(pos, 0, 1))  # (T, N, dim)
    setting = dict(loops=2, alpha=0.05)

    def relaxed(r, prev, t):
        r = jnp.where(jnp.asarray(fluid)[:, None], r, truth[isl + t])  # walls first, as the rollout
        return relax_fn(r, prev, rlx_nbrs, 0.05, 0.0, 2)[0]

    positions = {}
    for momentum in (False, 0.5, True):
        res = sim.rollout(pos, ptype, n, RelaxParams(**setting, momentum=momentum), params_for_step=oracle)
        assert res.diverged_at is None
        positions[momentum] = res.positions
        last, velocity = truth[isl - 1], disp(truth[isl - 1], truth[isl - 2])
        for t in range(n):
            true_acc = disp(truth[isl + t], truth[isl + t - 1]) - disp(truth[isl + t - 1], truth[isl + t - 2])
            model_velocity = velocity + true_acc
            predicted = shift(last, model_velocity)
            expected = relaxed(predicted, last, t)
            np.testing.assert_allclose(res.positions[t], expected, rtol=0, atol=1e-10, err_msg=f"{momentum=} {t=}")
            velocity = model_velocity + float(momentum) * disp(expected, predicted)
            if momentum is True:  # the stored frames' own difference
                np.testing.assert_allclose(velocity, disp(expected, last), rtol=0, atol=1e-10)
            elif momentum is False:  # the truth's own velocity
                np.testing.assert_allclose(velocity, disp(truth[isl + t], truth[isl + t - 1]), rtol=0, atol=1e-10)
            last = expected
    # the fraction is its own rollout: it differs from both ends
    assert np.abs(positions[0.5] - positions[True]).max() > 1e-8
    assert np.abs(positions[0.5] - positions[False]).max() > 1e-8
    assert RelaxParams(**setting, momentum=False).label() == "l2_a0.05_nm"
    assert RelaxParams(**setting, momentum=0.0).label() == "l2_a0.05_nm"
    assert RelaxParams(**setting, momentum=0.5).label() == "l2_a0.05_m0.5"
    assert RelaxParams(**setting, momentum=0.5).as_dict()["momentum"] == 0.5
    assert RelaxParams(**setting, momentum=1.0) == RelaxParams(**setting)  # 1 is the authors'
    assert RelaxParams(**setting).as_dict() == {"loops": 2, "alpha": 0.05, "beta": 0.0}  # the keys of the default


@pytest.mark.parametrize("bad", [1.5, -0.1, float("nan"), "half"])
def test_a_momentum_outside_zero_to_one_is_refused(bad):
    with pytest.raises(RelaxationConfigError, match="fraction in \\[0, 1\\]"):
        RelaxParams(2, 0.05, momentum=bad)
    with pytest.raises(RelaxationConfigError, match="loops=0"):
        RelaxParams(momentum=0.5)


def test_carry_displacement_moves_every_frame_and_keeps_the_velocities_across_a_periodic_bound(make_dataset):
    folder, _, _ = make_dataset("tgv2d", n_runs=3, n_frames=12)
    sim, traj, pos, _, _ = oracle_case(folder)
    ptype = traj.particle_type
    rlx, _ = sim.relaxation(ptype, False)
    disp, _ = sim.graph.space()
    window = jnp.asarray(pos[:, :6])
    box = float(sim.fcfg.bounds_hi[0] - sim.fcfg.bounds_lo[0])
    before = window[:, -1]
    after = before.at[:, 0].add(0.3 * box)  # moves many particles across the periodic bound
    moved = rlx.carry_displacement(window, before, after)
    assert float(jnp.max(moved)) <= box and float(jnp.min(moved)) >= 0  # wrapped into the box
    np.testing.assert_allclose(disp(moved[:, -1], after), 0.0, atol=1e-12)
    for k in range(5):
        np.testing.assert_allclose(
            disp(moved[:, k + 1], moved[:, k]), disp(window[:, k + 1], window[:, k]), rtol=0, atol=1e-12
        )


def test_a_diverged_rollouts_step_times_are_the_steps_it_ran(make_dataset, monkeypatch):
    # the simulator stops at the step a rollout diverges; the steps after it were never run, and
    # counted as times of zero they made the median step time of a rollout diverged before half its
    # horizon read 0.00 ms (and Table 4 lose the row)
    import dataclasses

    from bench.evaluate import evaluate_split

    folder, _, _ = make_dataset("ldc2d", n_runs=3, n_frames=20)
    sim, _ = simulator(folder)
    n_steps, stop = 8, 2
    real = sim.rollout

    def stopped_at_the_third_step(traj, ptype, n, relax, **kw):
        res = real(traj, ptype, n, relax, **kw)
        positions, model_s = res.positions.copy(), res.model_s.copy()
        positions[stop:], model_s[stop + 1 :] = np.nan, 0.0  # as the simulator leaves a rollout it stopped
        return dataclasses.replace(res, positions=positions, model_s=model_s, diverged_at=stop, diverged_how="x+")

    monkeypatch.setattr(sim, "rollout", stopped_at_the_third_step)
    ev = evaluate_split(sim, folder, "test", n_steps=n_steps, metric_config=MetricConfig(stride=4, metrics=("mse",)))
    assert ev.model_s and all(len(ms) == stop + 1 and (ms > 0).all() for ms in ev.model_s)
    assert ev.summary()["timing"]["model_s_per_step_median"] > 0
    assert all(t["diverged_step"] == stop + 1 for t in ev.summary()["trajectories"])
