"""`bench models import lagrangebench`: a LagrangeBench 0.2.0 checkpoint as a bench checkpoint.

The LagrangeBench run config gives the model settings (bench.models.lagrangebench_checkpoint.
model_settings); the model sees the inputs it was trained on (`feature_periodicity:
lagrangebench`: every axis wrapped as soon as the dataset's metadata says one is periodic, `bound`
only when none is). The trainer of that config on the given dataset builds bench's model and its
parameter template; the LagrangeBench parameters fill it (every leaf exactly once, same shapes: a
model trained on other features than these fails here with the parameter that does not fit).
The result is a bench checkpoint folder (`best/`) that `bench rollout`, the harness and the
stability report load like a trained one; it records where it came from.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.models.lagrangebench_checkpoint import case_config_fields, model_settings, read_checkpoint, to_flax_params


def imported_train_config(settings: dict[str, Any], step: int, variant: str = "baseline"):
    """The TrainConfig of an imported model (training fields at their defaults: it is not trained)."""
    from bench.train.config import TrainConfig

    isotropic = settings.get("isotropic_norm")
    if isotropic is not None and bool(isotropic) != (settings["model"] == "segnn"):
        raise ValueError(
            f"model.isotropic_norm {isotropic} with model {settings['model']}: bench normalises SEGNN "
            "isotropically and GNS per axis, as LagrangeBench's configs do; this checkpoint does otherwise"
        )
    return TrainConfig(
        **case_config_fields(settings), variant=variant, step_max=int(step), eval_every=0, checkpoint_every=0
    )


def import_checkpoint(folder: str | Path, dataset_dir: str | Path, out: str | Path, variant: str = "baseline") -> Path:
    """Write LagrangeBench checkpoint `folder` (a run folder or its best/) as the bench checkpoint
    `out`/best for `dataset_dir`; returns that folder. LagrangeBench publishes no `_g` models: a
    `variant` other than baseline says the model was trained without the external force."""
    from bench.train.trainer import Trainer

    ckpt = read_checkpoint(folder)
    settings = model_settings(ckpt.config, ckpt.params)
    config = imported_train_config(settings, ckpt.step, variant)
    trainer = Trainer(config, dataset_dir)
    state = trainer.init_state()
    try:
        state.params = to_flax_params(settings["model"], ckpt.params, state.params)
    except ValueError as e:
        raise ValueError(
            f"{folder}: {e} (bench built the model for {dataset_dir} with LagrangeBench's features)"
        ) from None
    state.step = ckpt.step
    loss = ckpt.loss if ckpt.loss is not None and math.isfinite(ckpt.loss) else None
    out = Path(out)
    best = out / "best"
    trainer.save(
        state,
        best,
        {
            "imported_from": str(Path(folder).resolve()),
            "imported_format": "lagrangebench-0.2.0",
            "lagrangebench_step": ckpt.step,
            "lagrangebench_val_loss": loss,
        },
    )
    return best


def check_imported(best: str | Path, dataset_dir: str | Path) -> dict[str, Any]:
    """One validation window rolled out 1 step by the imported model: its output is finite."""
    from bench.case.simulator import load_simulator
    from bench.evaluate import split_chunks
    from bench.relax import RelaxParams

    sim, _ = load_simulator(best, dataset_dir)
    (traj, ptype), *_ = split_chunks(dataset_dir, "valid", sim.isl, 1, 1)
    res = sim.rollout(traj, ptype, 1, RelaxParams())
    step = np.asarray(res.positions[0])
    truth = np.swapaxes(traj[:, sim.isl : sim.isl + 1], 0, 1)[0]
    return {"finite": bool(np.isfinite(step).all()), "one_step_mse": float(np.mean((step - truth) ** 2))}
