"""The GNS training loop (bench.train.trainer) on a tiny synthetic TGV2D dataset (100 particles)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.case.checkpoint import load_checkpoint
from bench.data.assemble import assemble_dataset
from bench.scenes import FLUID, MOVING_WALL, PAD, SOLID_WALL, get_scene
from bench.train.config import TrainConfig
from bench.train.loop import train
from bench.train.objective import masked_mse
from bench.train.pushforward import PushforwardSampler
from bench.train.trainer import Trainer

TINY = dict(latent_size=16, num_mp_steps=2, blocks_per_step=2, eval_rollout_steps=3, eval_n_trajs=1, log_every=0)


def smooth_runs(n_runs: int, n_frames: int):
    """Deterministic smooth motion on the tgv2d tiny lattice: each particle oscillates along a
    direction set by its initial position, with a phase set by the run (periodic wrap)."""
    scene = get_scene("tgv2d")
    positions, tags = scene.initial_lattice("tiny")
    mask = scene.dataset_particle_mask("tiny")
    x0, tags = positions[mask], tags[mask]
    box = np.asarray(scene.box("tiny"))
    dx = scene.dx("tiny")
    direction = np.stack([np.sin(2 * np.pi * x0[:, 1]), -np.sin(2 * np.pi * x0[:, 0])], axis=-1)
    t = np.arange(n_frames)[:, None, None]
    runs = []
    for r in range(n_runs):
        phase = 2 * np.pi * x0[:, 0][None, :, None] + 0.7 * r
        traj = x0[None] + 0.3 * dx * np.sin(0.25 * t + phase) * direction[None]
        runs.append(np.mod(traj, box))
    return scene, runs, tags


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    scene, runs, tags = smooth_runs(n_runs=4, n_frames=12)  # train 2, valid 1, test 1
    return assemble_dataset(scene, "tiny", runs, tags, tmp_path_factory.mktemp("data") / "tgv2d_smooth")


# ---- (a) overfitting one batch ---------------------------------------------------------------
def test_overfits_one_fixed_batch(dataset):
    cfg = TrainConfig(
        **TINY, lr_start=3e-3, noise_std=0.0, pushforward_steps=(-1,), pushforward_unrolls=(0,), pushforward_probs=(1,)
    )
    trainer = Trainer(cfg, dataset)
    batch = trainer.batch(0)
    state = trainer.init_state(batch)
    losses = [trainer.update(state, batch, unroll=0) for _ in range(200)]
    assert state.step == 200
    assert np.all(np.isfinite(losses))
    assert np.mean(losses[-10:]) <= losses[0] / 100, (losses[0], losses[-10:])


# ---- (b) exact resume ------------------------------------------------------------------------
def test_resume_is_bit_identical(dataset, tmp_path):
    k = 6
    # batch 2 over 10 windows: 5 steps per epoch, so 2k steps cross two epochs; u=1 from step 4 on
    base = dict(
        **TINY,
        batch_size=2,
        noise_std=3e-4,
        seed=3,
        eval_every=4,
        checkpoint_every=0,
        pushforward_steps=(-1, 3),
        pushforward_unrolls=(0, 1),
        pushforward_probs=(1, 1),
    )
    full = train(TrainConfig(**base, step_max=2 * k), dataset, tmp_path / "full", progress=False)
    first = train(TrainConfig(**base, step_max=k), dataset, tmp_path / "split", progress=False)
    assert first.step == k and (tmp_path / "split" / "latest" / "checkpoint.msgpack").is_file()
    ckpt = load_checkpoint(tmp_path / "split" / "latest")
    assert ckpt.step == k and ckpt.extra["neighbor_capacity"]["pair"] > 0
    assert json.loads((tmp_path / "split" / "latest" / "config.json").read_text())["step_max"] == k
    second = train(
        TrainConfig(**base, step_max=2 * k),
        dataset,
        tmp_path / "split",
        resume_from=tmp_path / "split" / "latest",
        progress=False,
    )
    assert second.start_step == k and second.step == 2 * k
    assert full.train_losses == first.train_losses + second.train_losses

    leaves_full = jax.tree_util.tree_leaves(full.params)
    leaves_split = jax.tree_util.tree_leaves(second.params)
    assert len(leaves_full) == len(leaves_split) > 0
    for a, b in zip(leaves_full, leaves_split):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    # training moved the parameters (the comparison is not trivially between two inits)
    init = Trainer(TrainConfig(**base, step_max=0), dataset).init_state().params
    assert not all(np.array_equal(a, b) for a, b in zip(jax.tree_util.tree_leaves(init), leaves_full))
    # evaluation ran and a best checkpoint exists
    assert [e["step"] for e in full.eval_history] == [4, 8, 12]
    assert all(0 < a["wall_s"] < b["wall_s"] for a, b in zip(full.eval_history, full.eval_history[1:]))
    assert all(0 < e["eval_s"] < e["wall_s"] for e in full.eval_history)
    assert np.isfinite(full.best_val_loss)
    assert load_checkpoint(tmp_path / "full" / "best").step == full.best_step
    # the resumed training keeps its learning curve whole: the validation at step 4 of the first
    # call, then 8 and 12, the same losses as the uninterrupted run, wall times growing across
    assert [e["step"] for e in second.eval_history] == [4, 8, 12]
    assert [e["val_loss"] for e in second.eval_history] == [e["val_loss"] for e in full.eval_history]
    assert second.eval_history[0]["wall_s"] == first.eval_history[0]["wall_s"]
    assert all(
        a["wall_s"] < b["wall_s"] and a["eval_s"] < b["eval_s"]
        for a, b in zip(second.eval_history, second.eval_history[1:])
    )
    assert second.wall_s > first.wall_s and second.best_step == full.best_step


def test_the_kept_checkpoint_prefers_rollouts_that_hold_the_horizon(dataset, tmp_path, monkeypatch):
    # scripted outcomes: the first validation's rollout holds the horizon, the later ones leave the
    # domain; whatever their MSE, best/ is the step whose rollout held
    from bench.horizon import HorizonOutcome

    scripted = iter([[HorizonOutcome(None, 0.1, 1.0)], [HorizonOutcome(2, 0.1, 1.0)], [HorizonOutcome(1, 0.1, 1.0)]])
    monkeypatch.setattr(Trainer, "horizon_outcomes", lambda self, params: next(scripted))
    cfg = TrainConfig(
        **TINY,
        lr_start=3e-3,
        noise_std=0.0,
        eval_every=2,
        step_max=6,
        checkpoint_every=0,
        select_rollout_steps=4,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
    )
    res = train(cfg, dataset, tmp_path / "run", progress=False)
    assert [e["diverged_step"] for e in res.eval_history] == [[None], [3], [2]]
    assert all(e["horizon"] == 4 and e["still_mse"] == [1.0] for e in res.eval_history)
    assert res.eval_history[-1]["val_loss"] < res.eval_history[0]["val_loss"]  # the later ones fit better...
    assert res.best_step == 2 and load_checkpoint(tmp_path / "run" / "best").step == 2  # ...but do not hold
    # the real rollouts on this dataset: one outcome per validation chunk, None or a step < 4
    trainer = Trainer(cfg, dataset)
    monkeypatch.undo()
    (out,) = trainer.horizon_outcomes(trainer.init_state().params)
    assert out.diverged_at is None or 0 <= out.diverged_at < 4
    # standing still, computed by hand from the validation chunk: mean over steps and (N, dim)
    from bench.evaluate import split_chunks

    (traj, _), *_ = split_chunks(dataset, "valid", cfg.input_seq_length, 4, 1)
    frames = np.swapaxes(np.asarray(traj, np.float64), 0, 1)  # (T, N, dim), a periodic box: no wrap within 4 steps
    isl = cfg.input_seq_length
    np.testing.assert_allclose(out.still_mse, np.mean((frames[isl : isl + 4] - frames[isl - 1]) ** 2), rtol=1e-6)
    with pytest.raises(ValueError, match="select_rollout_steps"):
        Trainer(TrainConfig(**{**TINY, "select_rollout_steps": -2}), dataset)


def test_selection_rollouts_start_at_their_share_of_the_training(dataset, tmp_path, monkeypatch):
    # validations at steps 2, 4, 6 of 6 with the rollouts from half the training on: step 2 is not
    # rolled out and counts as holding nothing, so step 4 (held) is kept over step 2, whose
    # validation MSE the scripted steps make the lowest, and over step 6 (diverged)
    from bench.horizon import HorizonOutcome

    calls = []
    scripted = iter([[HorizonOutcome(None, 0.1, 1.0)], [HorizonOutcome(1, 0.1, 1.0)]])
    monkeypatch.setattr(Trainer, "horizon_outcomes", lambda self, params: calls.append(1) or next(scripted))
    losses = iter([0.1, 0.5, 0.2])
    monkeypatch.setattr(Trainer, "validation_loss", lambda self, params: next(losses))
    cfg = TrainConfig(
        **TINY,
        eval_every=2,
        step_max=6,
        checkpoint_every=0,
        select_rollout_steps=4,
        select_rollouts_from=0.5,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
    )
    res = train(cfg, dataset, tmp_path / "run", progress=False)
    assert len(calls) == 2 and [e["step"] for e in res.eval_history] == [2, 4, 6]
    assert "diverged_step" not in res.eval_history[0]
    assert [e["diverged_step"] for e in res.eval_history[1:]] == [[None], [2]]
    assert res.best_step == 4 and load_checkpoint(tmp_path / "run" / "best").step == 4
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="select_rollouts_from"):
            TrainConfig(**{**TINY, "select_rollouts_from": bad})


def test_a_validation_rollout_that_clusters_scores_diverged_not_grown_toward_n_squared(dataset, caplog):
    # a stand-in for the jitted rollout of a model whose validation rollout needs `demand` times the
    # pairs of its first frame (particles piling up): the list grows 2x per overflow until it holds
    from bench.case import graph as nb
    from bench.sph.cell_list import PAIR_SHORT

    trainer = Trainer(TrainConfig(**TINY), dataset)
    params = trainer.init_state().params
    ((traj, _),) = trainer.valid_samples()
    first = nb.capacity(nb.allocate(trainer.graph, traj[:, trainer.config.input_seq_length - 1]))
    calls = []

    def rollout_needing(demand):
        def rollout(params, stats, nbrs, traj, ptype):
            calls.append(nb.capacity(nbrs)["pair"])
            short = nb.capacity(nbrs)["pair"] < demand * first["pair"]
            return jnp.full((3,), 0.5), jnp.int32(PAIR_SHORT if short else 0)

        return rollout

    trainer.fns["validation_rollout"] = rollout_needing(3)  # a model that packs 3x: grown, and scored
    assert trainer.validation_loss(params) == 0.5
    grown = nb.capacity(trainer.validation.nbrs)["pair"]
    assert 3 * first["pair"] <= grown <= nb.COLLAPSE_FACTOR * first["pair"]
    calls.clear()
    trainer.fns["validation_rollout"] = rollout_needing(1000)  # clustering: diverged once past the factor
    with caplog.at_level("WARNING"):
        assert trainer.validation_loss(params) == np.inf
    assert "clustered its particles" in caplog.text
    assert max(calls) <= nb.COLLAPSE_FACTOR * first["pair"]  # never rolled out on a larger list
    assert nb.capacity(trainer.validation.nbrs)["pair"] == grown  # nor keeps one for later validations


def test_a_chunk_holds_only_alive_and_closer_than_standing_still():
    from bench.horizon import HorizonOutcome
    from bench.train.loop import better_checkpoint

    assert HorizonOutcome(None, 0.5, 1.0).held
    assert not HorizonOutcome(None, 1.0, 1.0).held  # a model that does no better than not moving
    assert not HorizonOutcome(None, float("nan"), 1.0).held and not HorizonOutcome(None, None, 1.0).held
    assert not HorizonOutcome(40, 0.1, 1.0).held  # closer, but it left the domain at step 40
    inf = float("inf")
    assert better_checkpoint(0, 1e-3, 0, inf)  # anything finite beats nothing kept
    assert not better_checkpoint(2, float("nan"), 0, inf)
    assert better_checkpoint(2, 5e-4, 1, 1e-4)  # more chunks held beats a lower MSE, however much lower
    assert better_checkpoint(2, 1e-4, 2, 1.2e-4) and not better_checkpoint(1, 1e-4, 2, 1.2e-4)


# ---- (c) pushforward sampler -----------------------------------------------------------------
def test_pushforward_sampler_support_and_probabilities():
    sampler = PushforwardSampler(seed=0)  # steps [-1, 20000, 300000, 400000], probs 18:2:1:1
    assert {sampler.sample(s) for s in (0, 1, 5000, 19999, 20000) for _ in range(200)} == {0}
    for step, support, probs in [
        (20001, [0, 1], [0.9, 0.1]),
        (300001, [0, 1, 2], [18 / 21, 2 / 21, 1 / 21]),
        (400001, [0, 1, 2, 3], [18 / 22, 2 / 22, 1 / 22, 1 / 22]),
    ]:
        draws = np.array([sampler.sample(step) for _ in range(20000)])
        assert set(draws) == set(support)
        freq = np.bincount(draws, minlength=len(support)) / len(draws)
        np.testing.assert_allclose(freq, probs, atol=0.015)
    # same seed, same draws (resume relies on it); the state round-trips
    a, b = PushforwardSampler(seed=7), PushforwardSampler(seed=7)
    b.state = a.state
    assert [a.sample(400001) for _ in range(50)] == [b.sample(400001) for _ in range(50)]
    tiny = PushforwardSampler(steps=[-1, 50], unrolls=[0, 1], probs=[4, 1], seed=0)
    assert {tiny.sample(50) for _ in range(100)} == {0}
    assert {tiny.sample(51) for _ in range(100)} == {0, 1}


# ---- (d) kinematic particles do not count ------------------------------------------------------
def test_loss_ignores_kinematic_particles():
    rng = np.random.default_rng(0)
    ptype = jnp.asarray([FLUID, SOLID_WALL, FLUID, MOVING_WALL, PAD, FLUID])
    target = jnp.asarray(rng.normal(size=(6, 2)), jnp.float32)
    pred = jnp.asarray(rng.normal(size=(6, 2)), jnp.float32)
    loss = masked_mse(pred, target, ptype)
    fluid = np.asarray(ptype) == FLUID
    expected = np.sum((np.asarray(pred) - np.asarray(target))[fluid] ** 2) / fluid.sum()
    np.testing.assert_allclose(float(loss), expected, rtol=1e-6)
    walls = jnp.asarray(~fluid)[:, None]
    changed = jnp.where(walls, pred + 1e3, pred)
    assert float(masked_mse(changed, target, ptype)) == float(loss)
    nan_walls = jnp.where(walls, jnp.nan, pred)
    assert float(masked_mse(nan_walls, target, ptype)) == float(loss)
    # changing a fluid prediction does change it
    assert float(masked_mse(pred.at[0].add(1.0), target, ptype)) != float(loss)


def test_the_wall_loss_weight_counts_fluid_that_sees_a_wall_more():
    from bench.case import graph as nb
    from bench.train.objective import near_wall_weight

    rng = np.random.default_rng(1)
    # a row of particles 1 apart, cutoff 1.5: the fluid next to the wall (index 1) sees it, the rest not
    ptype = jnp.asarray([SOLID_WALL, FLUID, FLUID, FLUID, FLUID])
    r = np.stack([np.arange(5) + 0.5, np.full(5, 2.0)], axis=-1)
    spec = nb.GraphSpec(box=(8.0, 4.0), periodic=(False, False), cutoff=1.5, capacity_multiplier=1.25)
    w = near_wall_weight(nb.allocate(spec, r), ptype, 10.0)
    np.testing.assert_array_equal(np.asarray(w), [1.0, 10.0, 1.0, 1.0, 1.0])
    target = jnp.asarray(rng.normal(size=(5, 2)), jnp.float32)
    pred = jnp.asarray(rng.normal(size=(5, 2)), jnp.float32)
    err = np.sum((np.asarray(pred) - np.asarray(target)) ** 2, axis=-1)
    expected = (10 * err[1] + err[2:].sum()) / 13
    np.testing.assert_allclose(float(masked_mse(pred, target, ptype, w)), expected, rtol=1e-6)
    # weight 1 everywhere is the plain mean; a NaN wall prediction stays out of it
    ones = jnp.ones(5)
    np.testing.assert_allclose(
        float(masked_mse(pred, target, ptype, ones)), float(masked_mse(pred, target, ptype)), rtol=1e-6
    )
    nan_wall = pred.at[0].set(jnp.nan)
    assert np.isfinite(float(masked_mse(nan_wall, target, ptype, w)))


# ---- (e) gradients are averaged over the batch ---------------------------------------------------
def test_gradient_is_averaged_over_batch(dataset):
    cfg = TrainConfig(**TINY, noise_std=3e-4, pushforward_steps=(-1,), pushforward_unrolls=(0,), pushforward_probs=(1,))
    trainer = Trainer(cfg, dataset)
    one = trainer.batch(0)
    state = trainer.init_state(one)
    two = type(one)(np.concatenate([one.positions] * 2), np.concatenate([one.particle_type] * 2))
    key = jax.random.PRNGKey(5)[None]
    loss1, g1 = trainer.loss_and_grad(state, one, keys=key)
    loss2, g2 = trainer.loss_and_grad(state, two, keys=jnp.concatenate([key, key]))
    np.testing.assert_allclose(loss2, loss1, rtol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-5, atol=1e-7)
    assert max(float(jnp.max(jnp.abs(a))) for a in jax.tree_util.tree_leaves(g1)) > 0


def test_an_interrupt_keeps_a_recent_checkpoint(dataset, tmp_path, monkeypatch):
    """latest/ is saved on wall time too: an interrupt before the first checkpoint_every step
    keeps the steps done (the run folder was removed, with all its steps, before)."""
    import bench.train.loop as loop
    from bench.case.checkpoint import load_checkpoint
    from bench.train.trainer import Trainer

    monkeypatch.setattr(loop, "CHECKPOINT_WALL_S", 0.0)  # every step boundary is past the wall time
    real = Trainer.update

    def update(self, state, batch, unroll):
        if state.step == 3:
            raise KeyboardInterrupt
        return real(self, state, batch, unroll)

    monkeypatch.setattr(Trainer, "update", update)
    cfg = TrainConfig(**TINY, step_max=10, eval_every=0, checkpoint_every=0)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, dataset, tmp_path / "run", progress=False)
    assert load_checkpoint(tmp_path / "run" / "latest").step == 3


def test_the_logged_training_loss_is_the_mean_since_the_line_before(dataset, tmp_path):
    """Every log_every steps the log holds the mean of the steps' losses since its previous line,
    not the last step's alone (which swings with its batch); a resumed training starts a new window."""
    base = dict(**{**TINY, "log_every": 3}, eval_every=0, checkpoint_every=0, noise_std=3e-4)
    run = tmp_path / "run"
    first = train(TrainConfig(**base, step_max=3), dataset, run, progress=False)
    rest = train(TrainConfig(**base, step_max=6), dataset, run, resume_from=run / "latest", progress=False)
    losses = first.train_losses + rest.train_losses
    assert len(losses) == 6 and len(set(losses)) > 1
    lines = [json.loads(line) for line in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    logged = {e["step"]: e["loss"] for e in lines if "loss" in e}
    assert logged == pytest.approx({3: float(np.mean(losses[:3])), 6: float(np.mean(losses[3:]))}, rel=1e-6)


def test_training_writes_a_log_a_person_can_read(dataset, tmp_path):
    """train_log.jsonl beside the checkpoints: a line per logged step and per validation (the
    history was only a JSON string inside the checkpoint before)."""
    cfg = TrainConfig(**{**TINY, "log_every": 1}, step_max=4, eval_every=2, checkpoint_every=0)
    train(cfg, dataset, tmp_path / "run", progress=False)
    lines = [json.loads(line) for line in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in lines if "loss" in e] == [1, 2, 3, 4]
    validations = [e for e in lines if "val_loss" in e]
    assert [e["step"] for e in validations] == [2, 4] and all(e["val_loss"] > 0 for e in validations)
