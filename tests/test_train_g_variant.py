"""The _g variant end to end in the trainer: free fall is exactly the added-back force."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench.data.assemble import assemble_dataset
from bench.scenes import FLUID, get_scene
from bench.train.config import TrainConfig
from bench.train.trainer import Trainer


@pytest.fixture(scope="module")
def free_fall(tmp_path_factory):
    """dam2d tiny geometry: walls at rest, the fluid block (lifted 1.0) falling freely under g.

    Per-frame semi-implicit Euler with the per-frame acceleration (dt write_every)^2 g, which is
    exact for per-SPH-step integration of a constant force.
    """
    scene = get_scene("dam2d")
    r0, tags = scene.initial_lattice("tiny")
    keep = scene.dataset_particle_mask("tiny")
    r0, tags = r0[keep], tags[keep]
    r0[tags == FLUID, 1] += 1.0
    a = -((scene.dt("tiny") * scene.preset("tiny").write_every) ** 2) * scene.g_ext_magnitude
    runs = []
    for shift in (0.0, 0.01, 0.02, 0.03):
        x = r0.copy()
        x[tags == FLUID, 0] += shift
        v = np.zeros_like(x)
        frames = [x.copy()]
        for _ in range(19):
            v[tags == FLUID, 1] += a
            x = x + v
            frames.append(x.copy())
        runs.append(np.stack(frames))
    folder = tmp_path_factory.mktemp("ff") / "2D_DAM_free_fall"
    assemble_dataset(scene, "tiny", runs, tags, folder)
    # the true acceleration std is 0; float32 storage leaves ~1e-7 of rounding in the second
    # differences, just above LagrangeBench's 1e-7 floor: pin the std to the floor's value 1
    meta_path = folder / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["acc_std"] = [1.0, 1.0]
    meta_path.write_text(json.dumps(meta))
    return folder


def zero_model(folder, variant):
    """(validation MSE, training loss) of a model whose output is 0: it predicts acc_mean."""
    config = TrainConfig(
        variant=variant,
        latent_size=8,
        num_mp_steps=1,
        noise_std=0.0,
        step_max=0,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
        eval_n_trajs=-1,
        eval_rollout_steps=10,
    )
    trainer = Trainer(config, folder)
    state = trainer.init_state()
    state.params = jax.tree_util.tree_map(jnp.zeros_like, state.params)
    loss = trainer.loss_and_grad(state, trainer.batch(0))[0]
    return trainer.validation_loss(state.params), float(loss), trainer


def test_g_variant_subtracts_and_adds_back_exactly_the_force(free_fall):
    # In free fall the true per-frame acceleration is a = (dt M)^2 g, which is also acc_mean, with
    # acc_std floored to 1. A model with zero output predicts acc_mean:
    # - baseline: exact, so loss 0 and a perfect rollout;
    # - _g: its target is (a - mean)/std - a/std = -a, so loss a^2; at inference the force is added
    #   back on top of acc_mean, so the rollout falls at 2a: after k steps it is a k(k+1)/2 too low.
    scene = get_scene("dam2d")
    a = (scene.dt("tiny") * scene.preset("tiny").write_every) ** 2
    val_base, loss_base, _ = zero_model(free_fall, "baseline")
    val_g, loss_g, trainer = zero_model(free_fall, "g")
    assert loss_base < 1e-12 and val_base < 1e-12
    assert loss_g == pytest.approx(a**2, rel=1e-3)  # float32 positions: second differences to ~2e-7
    ptype = trainer.valid_samples()[0][1]
    fluid_fraction = float(np.mean(np.asarray(ptype) == FLUID))
    k = np.arange(1, 11)
    expected = np.mean(fluid_fraction * 0.5 * (a * k * (k + 1) / 2) ** 2)  # mean over particles and 2 dims
    assert val_g == pytest.approx(expected, rel=1e-3)


def test_g_variant_on_a_scene_without_force_is_refused(tmp_path):
    from conftest import synthetic_runs

    scene, runs, tags = synthetic_runs("ldc2d", 1, 24)
    folder = tmp_path / "ldc"
    assemble_dataset(scene, "tiny", runs, tags, folder)
    with pytest.raises(ValueError, match="ldc2d.*no external force"):
        Trainer(TrainConfig(variant="g", step_max=0), folder)
