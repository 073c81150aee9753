import numpy as np
from conftest import synthetic_runs

from bench.data.assemble import assemble_dataset
from bench.train.config import TrainConfig
from bench.train.loop import train


def test_segnn_trains_with_isotropic_stats_and_force(tmp_path):
    scene, runs, tags = synthetic_runs("rpf2d", 1, 40)
    folder = tmp_path / "rpf"
    assemble_dataset(scene, "tiny", runs, tags, folder)
    config = TrainConfig(
        model="segnn",
        variant="g",
        latent_size=8,
        num_mp_steps=1,
        step_max=3,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
        eval_every=3,
        eval_n_trajs=1,
        eval_rollout_steps=4,
        log_every=0,
        checkpoint_every=0,
    )
    result = train(config, folder, tmp_path / "out", progress=False)
    assert result.step == 3 and np.all(np.isfinite(result.train_losses))
    assert np.isfinite(result.best_val_loss)
    from bench.train.trainer import Trainer

    trainer = Trainer(config, folder)
    assert np.allclose(trainer.stats.vel_std, trainer.stats.vel_std[0])  # isotropic for SEGNN
    assert trainer.fcfg.force_fn is not None  # RPF: the (smoothed) force is an input feature
