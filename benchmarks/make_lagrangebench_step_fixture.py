"""Step-parity fixtures made by LagrangeBench 0.2.0: its initial parameters, a fixed sequence of
training batches with the noise it drew, and its loss, gradients and parameters step by step.

With the installed ``lagrangebench`` package only (nothing copied), for GNS and SEGNN:

1. ``runner.setup_model`` builds the model and ``case_builder`` the case, as
   ``lagrangebench.runner.train_or_infer`` does (float64 preprocessing, float32 model);
   ``model.init`` gives the initial parameters (key ``PRNGKey(0)`` split as ``Trainer.train`` splits
   it).
2. ``STEPS`` optimiser steps, each on a batch of ``BATCH`` training samples of ``H5Dataset("train")``
   (a fixed permutation of the samples, seed 0). Each step does what ``Trainer.train`` does with
   unroll 0: ``jax.vmap(case.preprocess)`` (random-walk noise ``noise_std``, the neighbour update,
   features, target), then ``trainer._update`` (``_mse``, gradients summed over the batch, adamw on
   the exponential-decay schedule, weight decay 1e-8). The gradients are taken with the same
   ``jax.vmap(jax.value_and_grad(_mse))`` that ``_update`` runs.
3. The noisy windows: the input frames are the features' ``abs_pos`` (what ``case.preprocess``
   fed the model), the target frame comes from ``strats.add_gns_noise`` with the key preprocess
   received (its input frames agree with ``abs_pos`` to 1 ulp), so a trainer fed these windows
   with no noise of its own sees what LagrangeBench trained on.

Written to ``OUT/<model>/``: ``init/``, ``step_01/``, ``step_10/`` (``save_pytree`` params and
state, ``metadata_ckp.json``, ``config.yaml``: folders bench's ``read_checkpoint`` reads),
``grads/`` (``grads_s00`` and ``grads_s09`` pytrees, the summed batch gradients of the first and
the last step), ``steps.npz`` (``clean`` (S, B, N, W, dim) float32 as read, ``noisy`` float64,
``particle_type`` (S, B, N), ``target`` (S, B, N, dim) normalised acceleration, ``loss`` (S,) the
batch-mean loss before each update, ``stats_*``) and ``dataset_metadata.json``.

The dataset is the tests' synthetic tgv2d (``tests/conftest.py:synthetic_runs("tgv2d", 4, 30)``
assembled with bench), written first with bench's python::

    python -c "import sys; sys.path.insert(0, 'tests'); from conftest import synthetic_runs; \\
      from bench.data.assemble import assemble_dataset; s, r, t = synthetic_runs('tgv2d', 4, 30); \\
      assemble_dataset(s, 'tiny', r, t, '/tmp/lbstep/tgv2d_ds')"
    /work/.venv-lb/bin/python benchmarks/make_lagrangebench_step_fixture.py \\
        --dataset /tmp/lbstep/tgv2d_ds --out tests/data/lagrangebench_steps
"""

import argparse
import json
import os
import shutil
import sys
from collections import namedtuple
from functools import partial

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from make_lagrangebench_fixture import FIXTURES  # noqa: E402

STEPS = 10
BATCH = 2
LR_START = 1e-3  # LagrangeBench's default is 1e-4: 1e-3 moves the weights visibly in 10 steps
# the models of the import fixtures (make_lagrangebench_fixture.py), here trained step by step
MODELS = {"gns": FIXTURES["gns_tgv2d"], "segnn": FIXTURES["segnn_tgv2d"]}


def _config(name: str, spec: dict, dataset: str):
    from lagrangebench.defaults import defaults
    from omegaconf import OmegaConf

    return OmegaConf.merge(
        defaults,
        {
            "mode": "train",
            "dataset": {"src": dataset},
            "model": spec["model"],
            "train": {**spec["train"], "step_max": STEPS, "num_workers": 0, "optimizer": {"lr_start": LR_START}},
            "logging": {"run_name": name},
            "neighbors": spec["neighbors"],
        },
    )


def _save(folder: str, params, state, cfg, step: int, loss: float) -> None:
    from lagrangebench.utils import save_pytree
    from omegaconf import OmegaConf

    os.makedirs(folder, exist_ok=True)
    save_pytree(folder, params, "params")
    save_pytree(folder, state, "state")
    with open(os.path.join(folder, "metadata_ckp.json"), "w") as f:
        json.dump({"step": step, "loss": loss}, f)
    OmegaConf.save(cfg, os.path.join(folder, "config.yaml"))


def make(name: str, spec: dict, dataset: str, out: str) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from jax_sph.jax_md import space
    from lagrangebench.data import H5Dataset
    from lagrangebench.train.strats import add_gns_noise
    from lagrangebench.train.trainer import _mse, _update
    from lagrangebench.utils import broadcast_to_batch, save_pytree
    from make_lagrangebench_fixture import _case_and_model

    cfg = _config(name, spec, dataset)
    case, model, meta = _case_and_model(cfg)
    isl = cfg.model.input_seq_length
    noise_std = cfg.train.noise_std
    data = H5Dataset("train", dataset, input_seq_length=isl, extra_seq_length=0)
    order = np.random.default_rng(0).permutation(len(data))[: STEPS * BATCH]
    bounds = np.array(meta["bounds"])
    box = bounds[:, 1] - bounds[:, 0]
    _, shift_fn = space.periodic(side=jnp.array(box)) if any(meta["periodic_boundary_conditions"]) else space.free()

    # as Trainer.train: the base key, allocate on the first sample, then init with a split-off key
    key = jax.random.PRNGKey(0)
    first = data[int(order[0])]
    key, features, _, neighbors = case.allocate(key, (jnp.array(first[0]), jnp.array(first[1])))
    key, subkey = jax.random.split(key, 2)
    params, state = model.init(subkey, (features, jnp.array(first[1])))
    lr = optax.exponential_decay(
        init_value=cfg.train.optimizer.lr_start,
        transition_steps=cfg.train.optimizer.lr_decay_steps,
        decay_rate=cfg.train.optimizer.lr_decay_rate,
        end_value=cfg.train.optimizer.lr_final,
    )
    opt_init, opt_update = optax.adamw(learning_rate=lr, weight_decay=1e-8)
    opt_state = opt_init(params)
    weights = namedtuple("loss_weight", cfg.train.loss_weight)(**cfg.train.loss_weight)
    loss_fn = partial(_mse, model_fn=jax.jit(model.apply), loss_weight=weights)
    update_fn = partial(_update, loss_fn=loss_fn, opt_update=opt_update)
    grad_vmap = jax.vmap(jax.value_and_grad(loss_fn, has_aux=True), in_axes=(None, None, 0, 0, 0))
    preprocess_vmap = jax.vmap(case.preprocess, in_axes=(0, 0, None, 0, None))
    noise_vmap = jax.vmap(add_gns_noise, in_axes=(0, 0, 0, None, None, None))
    keys = jax.random.split(key, BATCH)
    neighbors_batch = broadcast_to_batch(neighbors, BATCH)

    dst = os.path.join(out, name)
    shutil.rmtree(dst, ignore_errors=True)
    _save(os.path.join(dst, "init"), params, state, cfg, 0, float("nan"))
    os.makedirs(os.path.join(dst, "grads"))
    record = {k: [] for k in ("clean", "noisy", "particle_type", "target", "loss")}
    for s in range(STEPS):
        samples = [data[int(i)] for i in order[s * BATCH : (s + 1) * BATCH]]
        pos = jnp.array(np.stack([p for p, _ in samples]))
        ptype = jnp.array(np.stack([t for _, t in samples]))
        _keys, features_batch, target_batch, neighbors_batch = preprocess_vmap(
            keys, (pos, ptype), noise_std, neighbors_batch, 0
        )
        if int(neighbors_batch.did_buffer_overflow.sum()) > 0:
            sys.exit(f"{name}: the neighbour list overflowed at step {s}; raise neighbors.multiplier")
        _, noisy = noise_vmap(keys, jnp.asarray(pos, jnp.float64), ptype, isl, noise_std, shift_fn)
        # the jitted preprocess and this eager call round differently (1 ulp): keep the inputs
        # preprocess fed the features, and the target frame from the same noise
        gap = float(jnp.abs(noisy[:, :, :isl] - features_batch["abs_pos"]).max())
        if gap > 1e-14:
            sys.exit(f"{name}: add_gns_noise with preprocess's key differs from its abs_pos by {gap}")
        noisy = jnp.concatenate([features_batch["abs_pos"], noisy[:, :, isl:]], axis=2)
        (losses, _), grads = grad_vmap(params, state, features_batch, ptype, target_batch)
        grads = jax.tree_util.tree_map(lambda g: g.sum(axis=0), grads)
        if s in (0, STEPS - 1):
            save_pytree(os.path.join(dst, "grads"), grads, f"grads_s{s:02d}")
        keys = _keys
        loss, params, state, opt_state = update_fn(
            params=params,
            state=state,
            features_batch=features_batch,
            target_batch=target_batch,
            particle_type_batch=ptype,
            opt_state=opt_state,
        )
        if abs(float(loss) - float(losses.mean())) > 1e-7 * abs(float(loss)):
            sys.exit(f"{name}: _update's loss {float(loss)} is not the mean of the recorded {losses}")
        record["clean"].append(np.asarray(pos))
        record["noisy"].append(np.asarray(noisy))
        record["particle_type"].append(np.asarray(ptype))
        record["target"].append(np.asarray(target_batch["acc"]))
        record["loss"].append(float(loss))
        if s + 1 in (1, STEPS):
            _save(os.path.join(dst, f"step_{s + 1:02d}"), params, state, cfg, s + 1, float(loss))
    stats = case.normalization_stats
    np.savez_compressed(
        os.path.join(dst, "steps.npz"),
        **{k: np.asarray(v) for k, v in record.items()},
        **{
            f"stats_{short}_{s}": np.asarray(stats[long][s])
            for short, long in (("acc", "acceleration"), ("vel", "velocity"))
            for s in ("mean", "std")
        },
    )
    with open(os.path.join(dst, "dataset_metadata.json"), "w") as f:
        json.dump(meta, f, indent=2)
    print(json.dumps({"fixture": name, "x64": bool(jax.config.jax_enable_x64), "loss": record["loss"]}))


def main() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)  # LagrangeBench's default dtype float64 (train_or_infer sets it)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="the tests' synthetic tgv2d dataset folder")
    ap.add_argument(
        "--out",
        required=True,
        help="e.g. tests/data/lagrangebench_steps (not under tests/data/lagrangebench: the --pretrained "
        "test imports every checkpoint there)",
    )
    ap.add_argument("--models", default="gns,segnn")
    args = ap.parse_args()
    for name in args.models.split(","):
        make(name, MODELS[name], os.path.abspath(args.dataset), args.out)


if __name__ == "__main__":
    main()
