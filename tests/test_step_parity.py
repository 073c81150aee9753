"""Training step parity with LagrangeBench 0.2.0's trainer.

The fixtures under tests/data/lagrangebench_steps/ were made by LagrangeBench itself
(benchmarks/make_lagrangebench_step_fixture.py): from its initial parameters, 10 optimiser steps on
a fixed sequence of training batches (2 samples each) of the tests' synthetic tgv2d dataset, with
the noise it drew, and its loss at every step, its summed batch gradients at the first and the last
step, and its parameters after 1 and 10 steps. bench's trainer, started from those parameters and
fed the same noisy windows (with no noise of its own, the normalisation inflated by the same
noise_std), must give the same numbers. The expected values are LagrangeBench's, never computed by
the code under test.

Where bench differs on purpose it is set to LagrangeBench's choice here: the gradient is the SUM
over the batch (bench averages it, so the step size does not depend on batch_size).

Tolerances: both models run in float32 on float64 features; they differ in the order of
floating-point sums (~1 ulp per layer, see test_lagrangebench_import.py). Loss 1e-5 relative;
gradients and parameters per array, max |bench - LagrangeBench| <= 1e-4 x max |LagrangeBench|.
"""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

from bench.models.lagrangebench_checkpoint import (
    _read_pytree,
    case_config_fields,
    model_settings,
    read_checkpoint,
    to_flax_params,
)

STEPS = Path(__file__).parent / "data" / "lagrangebench_steps"
LOSS_RTOL = 1e-5
ARRAY_RTOL = 1e-4


def _flat(tree, prefix=()):
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_flat(v, (*prefix, k)))
        return out
    return {"/".join(prefix): np.asarray(tree)}


def worst_array_gap(ours, theirs) -> tuple[float, str]:
    """max over arrays of max|ours - theirs| / max|theirs|, and the array's name."""
    a, b = _flat(jax.device_get(ours)), _flat(theirs)
    assert a.keys() == b.keys()
    gaps = {k: float(np.abs(a[k] - b[k]).max()) / max(float(np.abs(b[k]).max()), 1e-30) for k in a}
    name = max(gaps, key=gaps.get)
    return gaps[name], name


@pytest.fixture(scope="module")
def x64():
    jax.config.update("jax_enable_x64", True)  # as every bench command runs


def parity_trainer(model: str, dataset: Path):
    """bench's Trainer for the fixture's model on `dataset`, with LagrangeBench's training settings,
    its step compiled without noise of its own and with LagrangeBench's summed batch gradient,
    started from LagrangeBench's initial parameters."""
    from bench.train.config import TrainConfig
    from bench.train.objective import optimizer_settings
    from bench.train.step import TrainStatic, compiled_training
    from bench.train.trainer import Batch, Trainer

    folder = STEPS / model
    ck = read_checkpoint(folder / "init")
    settings = model_settings(ck.config, ck.params)
    opt = ck.config["train"]["optimizer"]
    config = TrainConfig(
        **case_config_fields(settings),
        lr_start=float(opt["lr_start"]),
        lr_decay_steps=int(opt["lr_decay_steps"]),
        lr_decay_rate=float(opt["lr_decay_rate"]),
        lr_end=float(opt["lr_final"]),
        weight_decay=1e-8,
        batch_size=2,
        step_max=10,
        eval_every=0,
        checkpoint_every=0,
        log_every=0,
    )
    trainer = Trainer(config, dataset)
    static = TrainStatic(
        trainer.model,
        trainer.fcfg,
        trainer.graph,
        0.0,  # the noise is in the windows
        1.0,
        config.input_seq_length,
        optimizer_settings(config),
        trainer.force,
        sum_batch_gradients=True,
    )
    trainer.fns = compiled_training(static)
    trainer.optimizer = trainer.fns["optimizer"]
    steps = dict(np.load(folder / "steps.npz"))
    state = trainer.init_state(Batch(steps["noisy"][0], steps["particle_type"][0]))
    state.params = to_flax_params(model, ck.params, state.params)
    state.opt_state = trainer.optimizer.init(state.params)
    return trainer, state, steps


@pytest.mark.parametrize("model", ["gns", "segnn"])
def test_ten_steps_from_lagrangebench_parameters_give_its_loss_gradients_and_parameters(model, x64, make_dataset):
    from bench.train.trainer import Batch

    dataset, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=30)
    fixture_meta = json.loads((STEPS / model / "dataset_metadata.json").read_text())
    ours_meta = json.loads((dataset / "metadata.json").read_text())
    for key in ("vel_mean", "vel_std", "acc_mean", "acc_std", "bounds", "default_connectivity_radius"):
        assert ours_meta[key] == fixture_meta[key], f"the synthetic dataset changed: {key}"
    trainer, state, steps = parity_trainer(model, dataset)
    # the normalisation: LagrangeBench's stats, std inflated by the noise
    np.testing.assert_allclose(np.asarray(trainer.stats.acc_std), steps["stats_acc_std"], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(trainer.stats.vel_std), steps["stats_vel_std"], rtol=1e-12)
    grads_of = {0: "grads_s00", 9: "grads_s09"}
    for s in range(len(steps["loss"])):
        batch = Batch(steps["noisy"][s], steps["particle_type"][s])
        loss, grads = trainer.loss_and_grad(state, batch, 0)
        assert loss == pytest.approx(float(steps["loss"][s]), rel=LOSS_RTOL), f"step {s + 1}"
        if s in grads_of:
            name = grads_of[s]
            theirs = to_flax_params(
                model, _read_pytree(STEPS / model / "grads", f"{name}_tree.pkl", f"{name}_array.npy"), state.params
            )
            gap, where = worst_array_gap(grads, theirs)
            assert gap <= ARRAY_RTOL, f"step {s + 1} gradient {where}: {gap:.2g}"
        trainer.update(state, batch, 0)
        if s + 1 in (1, 10):
            lb = read_checkpoint(STEPS / model / f"step_{s + 1:02d}")
            gap, where = worst_array_gap(state.params, to_flax_params(model, lb.params, state.params))
            assert gap <= ARRAY_RTOL, f"parameters after step {s + 1}, {where}: {gap:.2g}"


@pytest.mark.parametrize("model", ["gns", "segnn"])
def test_a_fresh_initialisation_has_lagrangebench_spread_layer_by_layer(model, x64, make_dataset):
    """bench's init against LagrangeBench's (the fixture's init/), per kind of layer: the spread of
    the weights pooled over the layers of one kind agrees within 10% (one draw each: the pooled
    arrays hold >= 500 weights, whose sample std is good to ~5%). LagrangeBench's SEGNN draws its
    gated tensor products from N(0, s^2) (e3nn's default; its O3TensorProductGate passes no init)
    and its plain ones from U(-s, s), whose std is s / sqrt(3)."""
    from bench.train.trainer import Batch

    dataset, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=30)
    trainer, state, steps = parity_trainer(model, dataset)
    ours = _flat(jax.device_get(trainer.init_state(Batch(steps["noisy"][0], steps["particle_type"][0])).params))
    theirs = _flat(to_flax_params(model, read_checkpoint(STEPS / model / "init").params, state.params))

    def kind(name: str) -> str:
        if model == "gns":  # dense kernels and the type embedding (haiku's and flax's defaults)
            return "dense and embedding"
        return "gated" if "/tp/" in name else "plain"

    pooled = {}
    for name, w in theirs.items():
        if float(np.abs(w).max()) == 0.0:  # biases, layer-norm offsets: zeros on both sides
            np.testing.assert_array_equal(ours[name], 0.0)
            continue
        if float(w.std()) == 0.0:  # layer-norm scales: ones
            np.testing.assert_array_equal(ours[name], w)
            continue
        # each weight over its array's LagrangeBench spread: the kinds pool arrays of different fan-in
        a, b = pooled.setdefault(kind(name), ([], []))
        a.append((ours[name] / w.std()).ravel())
        b.append((w / w.std()).ravel())
    assert pooled
    for k, (a, b) in pooled.items():
        a, b = np.concatenate(a), np.concatenate(b)
        assert a.size >= 500, (k, a.size)
        assert 0.9 < a.std() / b.std() < 1.1, f"{model} {k} layers: bench's init spread is {a.std() / b.std():.2f}x"
