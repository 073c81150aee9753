"""Peer benchmark: LagrangeBench 0.2.0 training and inference step speed (CPU).

Measures, with the installed ``lagrangebench`` package only (nothing copied):

* training step: what ``lagrangebench.Trainer.train`` does per step in its
  first 20k steps (pushforward unroll 0, batch size 1) -- host batch to jax,
  ``push_forward_sample_steps``, vmapped ``case.preprocess`` (GNS random-walk
  noise 3e-4, neighbour-list update, features, targets), the overflow check,
  then the trainer's jitted ``_update`` (``_mse`` forward + backward + adamw
  with exponential-decay schedule).  No logging, evaluation or checkpoints.
* inference step: one step of ``evaluate/rollout.py`` -- vmapped
  ``case.preprocess_eval`` (neighbour update + features), overflow check and
  ``_forward_eval`` (model forward + ``case.integrate``).

Models are built by ``lagrangebench.runner.setup_model`` with the paper
configs: GNS-10-128 or SEGNN-10-64 (lmax 1/1, isotropic norm, avg velocity
aggregation).  float32 (jax x64 off), neighbours jaxmd_vmap x1.25.  The
compile time is the wall time of the first warm-up training step.
``edges_per_particle`` counts the neighbour-list pairs LagrangeBench feeds
the model (self pairs included, as ``mask_self=False``) per particle.
Batches come from the Trainer's own DataLoader, with ``num_workers=0`` (the
default 4 workers would only compete with XLA on 2 cores).

Install (Python 3.11.7; see shared/reference/jaxsph.md section 12)::

    python3 -m venv /work/.venv-lb
    /work/.venv-lb/bin/pip install "jax[cpu]==0.4.29" jaxlib==0.4.29 dm-haiku==0.0.12 \
        flax==0.8.4 orbax-checkpoint==0.5.20 tensorstore==0.1.63 chex==0.1.86 optax==0.1.7 \
        e3nn-jax==0.20.3 ott-jax==0.4.6 jraph==0.0.6.dev0 jmp numpy==2.0.0 ml-dtypes==0.4.0 \
        scipy==1.13.1 equinox==0.11.4 jaxopt==0.8.3 lineax==0.0.5 h5py matscipy omegaconf \
        pyvista PyYAML cloudpickle wandb wget torch
    /work/.venv-lb/bin/pip install --no-deps --ignore-requires-python lagrangebench==0.2.0 jax-sph==0.1.0

Run::

    /work/.venv-lb/bin/python benchmarks/peer_lagrangebench_train.py \
        --dataset datasets/2D_TGV_2500_10kevery100 --model gns --steps 100
"""

import argparse
import json
import sys
import time
from functools import partial

import jax

jax.config.update("jax_enable_x64", False)

import haiku as hk  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jmp  # noqa: E402
import numpy as np  # noqa: E402
from lagrangebench.case_setup import case_builder  # noqa: E402
from lagrangebench.data import H5Dataset  # noqa: E402
from lagrangebench.defaults import defaults  # noqa: E402
from lagrangebench.evaluate.rollout import _forward_eval  # noqa: E402
from lagrangebench.runner import setup_model  # noqa: E402
from lagrangebench.train.strats import push_forward_sample_steps  # noqa: E402
from lagrangebench.train.trainer import Trainer, _mse, _update  # noqa: E402
from lagrangebench.utils import broadcast_from_batch, broadcast_to_batch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

PAPER_MODELS = {  # configs/tgv_2d/{gns,segnn}.yaml on top of lagrangebench.defaults
    "gns": {"name": "gns", "num_mp_steps": 10, "latent_dim": 128},
    "segnn": {"name": "segnn", "num_mp_steps": 10, "latent_dim": 64, "isotropic_norm": True},
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--model", choices=sorted(PAPER_MODELS), required=True)
    ap.add_argument("--steps", type=int, required=True)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--infer-steps", type=int, default=20)
    args = ap.parse_args()

    cfg = OmegaConf.merge(
        defaults,
        {
            "dtype": "float32",
            "model": PAPER_MODELS[args.model],
            "train": {"optimizer": {"lr_start": 5e-4}, "num_workers": 0},
        },
    )
    isl, noise_std = cfg.model.input_seq_length, cfg.train.noise_std
    data = H5Dataset("train", args.dataset, input_seq_length=isl, extra_seq_length=3)
    meta = data.metadata
    bounds = np.array(meta["bounds"])
    case = case_builder(
        box=bounds[:, 1] - bounds[:, 0],
        metadata=meta,
        input_seq_length=isl,
        cfg_neighbors=cfg.neighbors,
        cfg_model=cfg.model,
        noise_std=noise_std,
        external_force_fn=data.external_force_fn,
        dtype=cfg.dtype,
    )
    _, ptype = data[0]
    model_fn, MODEL = setup_model(
        cfg,
        metadata=meta,
        homogeneous_particles=ptype.max() == ptype.min(),
        has_external_force=data.external_force_fn is not None,
        normalization_stats=case.normalization_stats,
    )
    model = hk.without_apply_rng(hk.transform_with_state(model_fn))
    hk.mixed_precision.set_policy(MODEL, jmp.get_policy("params=float32,compute=float32,output=float32"))

    # The Trainer's constructor builds the optimiser (adamw + exponential decay) and
    # the seeded, shuffled DataLoader; it needs a valid split only for its checks.
    trainer = Trainer(
        model,
        case,
        data,
        data_valid=H5Dataset("valid", args.dataset, input_seq_length=isl, extra_seq_length=1),
        cfg_train=cfg.train,
        cfg_eval={"n_rollout_steps": 1, "train": {"n_trajs": 1}},
        input_seq_length=isl,
        seed=cfg.seed,
    )
    loader = trainer.loader_train

    # --- set-up as at the top of Trainer.train ---
    model_apply = jax.jit(model.apply)
    loss_fn = partial(_mse, model_fn=model_apply, loss_weight=trainer.loss_weight)
    update_fn = partial(_update, loss_fn=loss_fn, opt_update=trainer.opt_update)
    raw = jax.tree_util.tree_map(jnp.array, next(iter(loader)))
    key, features, _, neighbors = case.allocate(trainer.base_key, (raw[0][0], raw[1][0]))
    key, subkey = jax.random.split(key)
    params, state = model.init(subkey, (features, raw[1][0]))
    opt_state = trainer.opt_init(params)
    preprocess_vmap = jax.vmap(case.preprocess, in_axes=(0, 0, None, 0, None))
    keys = jax.random.split(key, 1)
    nbrs_batch = broadcast_to_batch(neighbors, 1)
    n_part = int((raw[1][0] != -1).sum())
    edges = int((neighbors.idx[0] < n_part).sum()) / n_part

    def batches():
        while True:
            yield from loader

    batch_iter, step = batches(), 0

    def train_step():  # one iteration of the Trainer.train loop, unroll 0
        nonlocal key, keys, nbrs_batch, params, state, opt_state, step
        while True:
            batch = jax.tree_util.tree_map(jnp.array, next(batch_iter))
            key, unroll = push_forward_sample_steps(key, step, cfg.train.pushforward)
            _keys, feats, target, nbrs_batch = preprocess_vmap(keys, batch, noise_std, nbrs_batch, unroll)
            if nbrs_batch.did_buffer_overflow.sum() == 0:
                break
            print(f"reallocate neighbours at step {step}", file=sys.stderr)
            ind = int(jnp.argmax(nbrs_batch.did_buffer_overflow))
            _, _, _, nb = case.allocate(keys[ind], broadcast_from_batch(batch, ind), noise_std)
            nbrs_batch = broadcast_to_batch(nb, 1)
        keys = _keys
        loss, params, state, opt_state = update_fn(
            params=params,
            state=state,
            features_batch=feats,
            target_batch=target,
            particle_type_batch=batch[1],
            opt_state=opt_state,
        )
        step += 1
        return loss

    t0 = time.perf_counter()
    train_step().block_until_ready()
    compile_s = time.perf_counter() - t0
    for _ in range(args.warmup - 1):
        train_step().block_until_ready()
    t0 = time.perf_counter()
    for _ in range(args.steps):
        loss = train_step()
    loss.block_until_ready()
    train_s = (time.perf_counter() - t0) / args.steps

    # --- inference: one step of evaluate.rollout._eval_batched_rollout, repeated ---
    forward_vmap = jax.vmap(
        partial(_forward_eval, model_apply=model_apply, case_integrate=case.integrate), in_axes=(None, None, 0, 0, 0)
    )
    preprocess_eval_vmap = jax.vmap(case.preprocess_eval, in_axes=(0, 0))
    pos, ptypes = raw[0][:, :, :isl], raw[1]
    target_pos = raw[0][:, :, isl]  # fixed positions for kinematic particles (none in TGV)
    nbrs_batch = broadcast_to_batch(broadcast_from_batch(nbrs_batch, 0), 1)

    def infer_step():
        nonlocal pos, nbrs_batch
        while True:
            feats, nbrs_batch = preprocess_eval_vmap((pos, ptypes), nbrs_batch)
            if nbrs_batch.did_buffer_overflow.sum() == 0:
                break
            print("(eval) reallocate neighbours", file=sys.stderr)
            _, nb = case.allocate_eval(broadcast_from_batch((pos, ptypes), 0))
            nbrs_batch = broadcast_to_batch(nb, 1)
        pos, _ = forward_vmap(params, state, (feats, ptypes), pos, target_pos)
        return pos

    for _ in range(2):  # compile
        infer_step().block_until_ready()
    t0 = time.perf_counter()
    for _ in range(args.infer_steps):
        infer_step()
    pos.block_until_ready()
    infer_ms = 1e3 * (time.perf_counter() - t0) / args.infer_steps

    print(
        json.dumps(
            {
                "model": {"gns": "GNS-10-128", "segnn": "SEGNN-10-64"}[args.model],
                "particles": n_part,
                "edges_per_particle": round(edges, 3),
                "train_steps_per_s": round(1.0 / train_s, 4),
                "train_s_per_step": round(train_s, 4),
                "compile_s": round(compile_s, 2),
                "infer_ms_per_step": round(infer_ms, 2),
                "lagrangebench": "0.2.0",
            }
        )
    )


if __name__ == "__main__":
    main()
