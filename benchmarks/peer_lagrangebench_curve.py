"""Peer benchmark: LagrangeBench 0.2.0 learning curve (validation MSE vs training wall time).

Trains LagrangeBench's GNS with 5 message-passing steps and latent size 64
("GNS-5-64" of the LagrangeBench paper; 2 MLP layers per block), or with
``--model SEGNN-3-32`` its SEGNN at the cpu preset's size, with the
installed ``lagrangebench`` package only (nothing copied), on one dataset
folder in LagrangeBench format, and records the validation error at regular
intervals of training wall time (or of steps).

Training is one iteration of ``lagrangebench.Trainer.train`` per step, driven
from here so the clock can stop for validation: the Trainer's own DataLoader
(seeded shuffle, ``num_workers=0``), ``push_forward_sample_steps``, vmapped
``case.preprocess`` (GNS random-walk noise, neighbour update, features,
targets), the pushforward unroll (``push_forward_build``; active only past
step 20k), the overflow check / re-allocation, then the jitted ``_update``
(``_mse`` forward + backward + adamw).  LagrangeBench's recipe defaults
(``lagrangebench.defaults``) with the paper configs' ``lr_start``:

* adamw (weight decay 1e-8), ``optax.exponential_decay`` from 5e-4 to 1e-6,
  decay rate 0.1 per 1e5 steps;
* pushforward steps [-1, 20000, 300000, 400000], unrolls [0, 1, 2, 3],
  probs [18, 2, 1, 1] (so only unroll 0 before step 20k);
* noise_std from ``--noise-std``: 3e-4 is LagrangeBench's default (TGV, RPF);
  its ``configs/{ldc_2d,dam_2d}/gns.yaml`` use 1e-3;
* batch size 1, input_seq_length 6, loss weight acc 1.0, seed 0;
* float32 (jax x64 off; LagrangeBench's default dtype is float64), neighbour
  list jaxmd_vmap with capacity multiplier ``--nl-multiplier`` (1.25, LB's
  default; its ``configs/{ldc_2d,dam_2d}/base.yaml`` use 2.0).

Validation: the ``valid`` split chunked by ``H5Dataset`` into pieces of
6 + n_rollout_steps frames, the first ``--n-trajs`` chunks, rolled out with
``lagrangebench.evaluate.rollout._eval_batched_rollout`` (the function behind
``eval_rollout``; the Trainer's MetricsComputer, its valid loader with batch
size 2, starting from the training neighbour list as ``Trainer.train`` does).
Two numbers per evaluation, from the same rollout:

* ``val_mse20``: our trainer's definition (``bench.train.validation.Validation.loss``):
  per rollout step the mean over particles and dimensions of the squared
  position error (``case.displacement``, minimum image on periodic axes;
  kinematic particles are set to the ground truth, so they count with zero
  error), then the mean over steps and chunks;
* ``lb_val_loss``: LagrangeBench's own ``averaged_metrics(...)["val/loss"]``
  (its MetricsComputer ``mse``: ``(dist(pred, target) ** 2).mean()`` per step,
  mean over steps, then over trajectories).  Same normalisation, so the two
  agree to float32 rounding.

A validation that has not finished after ``--eval-timeout-s`` is recorded as NaN with
``eval_unfinished`` (LagrangeBench's rollout re-allocates an overflowing neighbour list at the
same size without end), and training goes on.

``wall_s`` is training time only (the first step's compile included, as
``compile_s`` also says); validation time is excluded and reported apart.
An evaluation is also made at step 0 and at the end of the budget.

Install: the venv recipe of ``benchmarks/peer_lagrangebench_train.py`` (pin
``torch==2.13.0`` there, the local CPU wheel).

Run::

    /work/.venv-lb/bin/python benchmarks/peer_lagrangebench_curve.py \
        --dataset /tmp/chain/datasets/cpu/2D_LDC_733_0.5kevery50 --noise-std 1e-3 \
        --wall-s 600 --eval-every-s 60 --out lb_curve_ldc.json
"""

import argparse
import json
import math
import signal
import sys
import time
from functools import partial

import jax

jax.config.update("jax_enable_x64", False)

import haiku as hk  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jmp  # noqa: E402
import lagrangebench  # noqa: E402
import numpy as np  # noqa: E402
from lagrangebench.case_setup import case_builder  # noqa: E402
from lagrangebench.data import H5Dataset  # noqa: E402
from lagrangebench.defaults import defaults  # noqa: E402
from lagrangebench.evaluate import averaged_metrics  # noqa: E402
from lagrangebench.evaluate.rollout import _eval_batched_rollout, _forward_eval  # noqa: E402
from lagrangebench.runner import setup_model  # noqa: E402
from lagrangebench.train.strats import push_forward_build, push_forward_sample_steps  # noqa: E402
from lagrangebench.train.trainer import Trainer, _mse, _update  # noqa: E402
from lagrangebench.utils import broadcast_from_batch, broadcast_to_batch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

MODELS = {
    "GNS-5-64": {"name": "gns", "num_mp_steps": 5, "latent_dim": 64, "num_mlp_layers": 2},
    # the cpu preset's SEGNN-3-32 (32 scalar units: hidden 16x0e+16x1o), with LagrangeBench's SEGNN
    # config keys (configs/*/segnn.yaml: isotropic normalisation)
    "SEGNN-3-32": {"name": "segnn", "num_mp_steps": 3, "latent_dim": 32, "num_mlp_layers": 2, "isotropic_norm": True},
}


class EvalTimeout(Exception):
    pass


def _eval_timed_out(signum, frame):
    raise EvalTimeout()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder in LagrangeBench format")
    ap.add_argument("--wall-s", type=float, required=True, help="training wall-time budget (validation excluded)")
    every = ap.add_mutually_exclusive_group(required=True)
    every.add_argument("--eval-every-s", type=float, help="evaluate every this many training seconds")
    every.add_argument("--eval-every", type=int, help="evaluate every this many training steps")
    ap.add_argument("--n-rollout-steps", type=int, default=20)
    ap.add_argument("--n-trajs", type=int, default=2, help="validation chunks")
    ap.add_argument("--noise-std", type=float, default=3e-4, help="LB default 3e-4; LB's LDC/DAM 2D configs: 1e-3")
    ap.add_argument("--nl-multiplier", type=float, default=1.25, help="LB default 1.25; LB's LDC/DAM 2D configs: 2.0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=None, help="optional cap on training steps")
    ap.add_argument(
        "--eval-timeout-s",
        type=float,
        default=300.0,
        help="give up a validation after this long and record it as unfinished: LagrangeBench 0.2.0's "
        "rollout re-allocates its neighbour list at the same size forever once a rollout's "
        "neighbour buffer overflows for good (seen on rpf2d GNS-5-64 after ~250 steps)",
    )
    ap.add_argument("--model", choices=sorted(MODELS), default="GNS-5-64")
    ap.add_argument(
        "--final-rollout-steps",
        type=int,
        default=0,
        help="after training, roll the best (lowest val_mse20) and the last parameters out over this "
        "many steps on the --n-trajs validation chunks and write their positions to --rollout-out",
    )
    ap.add_argument("--rollout-out", help="npz of the final rollouts (with --final-rollout-steps)")
    ap.add_argument("--out", required=True, help="JSON output file")
    args = ap.parse_args()
    if args.final_rollout_steps and not args.rollout_out:
        ap.error("--final-rollout-steps needs --rollout-out FILE.npz")

    cfg = OmegaConf.merge(
        defaults,
        {
            "dtype": "float32",
            "seed": args.seed,
            "model": MODELS[args.model],
            "neighbors": {"backend": "jaxmd_vmap", "multiplier": args.nl_multiplier},
            "train": {"noise_std": args.noise_std, "optimizer": {"lr_start": 5e-4}, "num_workers": 0},
            "eval": {"n_rollout_steps": args.n_rollout_steps, "train": {"n_trajs": args.n_trajs}},
        },
    )
    isl, noise_std, pf = cfg.model.input_seq_length, cfg.train.noise_std, cfg.train.pushforward
    # as lagrangebench.runner.setup_data
    data = H5Dataset(
        "train", args.dataset, input_seq_length=isl, extra_seq_length=pf.unrolls[-1], nl_backend=cfg.neighbors.backend
    )
    data_valid = H5Dataset(
        "valid",
        args.dataset,
        input_seq_length=isl,
        extra_seq_length=args.n_rollout_steps,
        nl_backend=cfg.neighbors.backend,
    )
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
    _, ptype0 = data[0]
    model_fn, MODEL = setup_model(
        cfg,
        metadata=meta,
        homogeneous_particles=ptype0.max() == ptype0.min(),
        has_external_force=data.external_force_fn is not None,
        normalization_stats=case.normalization_stats,
    )
    model = hk.without_apply_rng(hk.transform_with_state(model_fn))
    hk.mixed_precision.set_policy(MODEL, jmp.get_policy("params=float32,compute=float32,output=float32"))

    trainer = Trainer(
        model,
        case,
        data,
        data_valid,
        cfg_train=cfg.train,
        cfg_eval=cfg.eval,
        cfg_logging=cfg.logging,
        input_seq_length=isl,
        seed=cfg.seed,
    )
    loader, loader_valid = trainer.loader_train, trainer.loader_valid
    n_trajs = trainer.cfg_eval.train.n_trajs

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
    push_forward_vmap = jax.vmap(push_forward_build(model_apply, case), in_axes=(0, 0, 0, 0, None, None))
    bs = loader.batch_size
    keys = jax.random.split(key, bs)
    nbrs_batch = broadcast_to_batch(neighbors, bs)
    n_params = int(sum(x.size for x in jax.tree_util.tree_leaves(params)))

    # --- evaluation: the body of lagrangebench.evaluate.rollout.eval_rollout ---
    forward_eval_vmap = jax.vmap(
        partial(_forward_eval, model_apply=model_apply, case_integrate=case.integrate), in_axes=(None, None, 0, 0, 0)
    )
    preprocess_eval_vmap = jax.vmap(case.preprocess_eval, in_axes=(0, 0))
    metrics_vmap = jax.vmap(trainer.metrics_computer, in_axes=(0, 0))
    disp_vmap = jax.vmap(case.displacement, in_axes=(0, 0))  # over particles

    @jax.jit
    def our_mse(pred, target):  # pred (T, N, d), target (N, T, d) -> (T,)
        return jax.vmap(lambda p, t: jnp.mean(disp_vmap(p, t) ** 2))(pred, jnp.swapaxes(target, 0, 1))

    def evaluate(params, state, nbrs):
        lb_metrics, ours = {}, []
        for i, traj_batch in enumerate(loader_valid):
            left = n_trajs - i * loader_valid.batch_size
            if left <= 0:
                break
            traj_batch = jax.tree_util.tree_map(lambda x: jnp.array(x[:left]), traj_batch)
            preds, metrics_batch, nbrs = _eval_batched_rollout(
                forward_eval_vmap=forward_eval_vmap,
                preprocess_eval_vmap=preprocess_eval_vmap,
                case=case,
                params=params,
                state=state,
                traj_batch_i=traj_batch,
                neighbors=nbrs,
                metrics_computer_vmap=metrics_vmap,
                n_rollout_steps=args.n_rollout_steps,
                t_window=isl,
            )
            for j in range(traj_batch[0].shape[0]):
                lb_metrics[f"rollout_{len(lb_metrics)}"] = broadcast_from_batch(metrics_batch, j)
                target = traj_batch[0][j][:, isl : isl + args.n_rollout_steps]
                ours.append(float(jnp.mean(our_mse(preds[j][: args.n_rollout_steps], target))))
        return float(np.mean(ours)), averaged_metrics(lb_metrics)["val/loss"], nbrs

    def batches():
        while True:
            yield from loader

    batch_iter, step, n_realloc = batches(), 0, 0

    def train_step():  # one iteration of the Trainer.train loop
        nonlocal key, keys, nbrs_batch, params, state, opt_state, step, n_realloc
        while True:
            batch = jax.tree_util.tree_map(jnp.array, next(batch_iter))
            key, unroll = push_forward_sample_steps(key, step, pf)
            _keys, feats, target, nbrs_batch = preprocess_vmap(keys, batch, noise_std, nbrs_batch, unroll)
            cur = batch[0][:, :, :isl]
            for _ in range(unroll):
                if nbrs_batch.did_buffer_overflow.sum() > 0:
                    break
                cur, nbrs_batch, feats = push_forward_vmap(feats, cur, batch[1], nbrs_batch, params, state)
            if nbrs_batch.did_buffer_overflow.sum() == 0:
                break
            n_realloc += 1
            print(f"reallocate neighbours at step {step}", file=sys.stderr)
            ind = int(jnp.argmax(nbrs_batch.did_buffer_overflow))
            _, _, _, nb = case.allocate(keys[ind], broadcast_from_batch(batch, ind), noise_std)
            nbrs_batch = broadcast_to_batch(nb, bs)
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

    history, train_wall, eval_wall, compile_s, loss = [], 0.0, 0.0, None, None
    best = {"val_mse20": math.inf, "step": None, "params": None, "state": None}
    eval_nbrs = broadcast_from_batch(nbrs_batch, 0)

    def record():
        nonlocal eval_wall, eval_nbrs
        t0 = time.perf_counter()
        if step > 0:  # as Trainer.train: start from the training neighbour list
            eval_nbrs = broadcast_from_batch(nbrs_batch, 0)
        unfinished = False
        signal.signal(signal.SIGALRM, _eval_timed_out)
        signal.setitimer(signal.ITIMER_REAL, args.eval_timeout_s)
        try:
            ours, lb, eval_nbrs = evaluate(params, state, eval_nbrs)
        except EvalTimeout:
            ours, lb, unfinished = float("nan"), float("nan"), True
            print(
                f"validation at step {step} did not finish in {args.eval_timeout_s:g} s: recorded as NaN",
                file=sys.stderr,
                flush=True,
            )
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        dt = time.perf_counter() - t0
        eval_wall += dt
        row = {
            "step": step,
            "wall_s": round(train_wall, 3),
            "val_mse20": ours,
            "lb_val_loss": lb,
            "train_loss": None if loss is None else float(loss),
            "eval_s": round(dt, 3),
            "eval_unfinished": unfinished,
        }
        history.append(row)
        if math.isfinite(ours) and ours < best["val_mse20"]:
            best.update(val_mse20=ours, step=step, params=params, state=state)
        print(json.dumps(row), file=sys.stderr, flush=True)

    record()  # untrained model
    next_eval = args.eval_every_s if args.eval_every_s is not None else args.eval_every
    while train_wall < args.wall_s and (args.max_steps is None or step < args.max_steps):
        t0 = time.perf_counter()
        loss = train_step()
        if compile_s is None or step % 50 == 0 or train_wall + (time.perf_counter() - t0) >= args.wall_s:
            loss.block_until_ready()  # keep the clock honest against async dispatch
        train_wall += time.perf_counter() - t0
        if compile_s is None:
            compile_s = train_wall
        due = train_wall >= next_eval if args.eval_every_s is not None else step >= next_eval
        if due and train_wall < args.wall_s:
            t0 = time.perf_counter()
            loss.block_until_ready()
            train_wall += time.perf_counter() - t0
            record()
            while (train_wall if args.eval_every_s is not None else step) >= next_eval:
                next_eval += args.eval_every_s if args.eval_every_s is not None else args.eval_every
    if history[-1]["step"] != step:
        record()

    rollouts = {}
    if args.final_rollout_steps:
        # the best and the last parameters over the horizon, on the same validation chunks; positions
        # only: the wall test is bench's (benchmarks/peer_rollout_divergence.py reads the file)
        long_valid = H5Dataset(
            "valid",
            args.dataset,
            input_seq_length=isl,
            extra_seq_length=args.final_rollout_steps,
            nl_backend=cfg.neighbors.backend,
        )
        truth = np.stack([np.asarray(long_valid[i][0]) for i in range(n_trajs)])  # (B, N, T, d)
        ptype = np.asarray(long_valid[0][1])
        for tag, (p, st) in {"best": (best["params"], best["state"]), "last": (params, state)}.items():
            signal.signal(signal.SIGALRM, _eval_timed_out)
            signal.setitimer(signal.ITIMER_REAL, args.eval_timeout_s)
            try:
                preds, _, _ = _eval_batched_rollout(
                    forward_eval_vmap=forward_eval_vmap,
                    preprocess_eval_vmap=preprocess_eval_vmap,
                    case=case,
                    params=p,
                    state=st,
                    traj_batch_i=(jnp.asarray(truth), jnp.asarray(np.stack([ptype] * n_trajs))),
                    neighbors=broadcast_from_batch(nbrs_batch, 0),
                    metrics_computer_vmap=metrics_vmap,
                    n_rollout_steps=args.final_rollout_steps,
                    t_window=isl,
                )
                rollouts[tag] = np.asarray(preds)[:, : args.final_rollout_steps]  # (B, T, N, d)
            except EvalTimeout:
                print(f"final rollout ({tag}) did not finish in {args.eval_timeout_s:g} s", file=sys.stderr, flush=True)
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
        np.savez_compressed(
            args.rollout_out,
            truth=np.swapaxes(truth[:, :, isl : isl + args.final_rollout_steps], 1, 2),
            last_input=truth[:, :, isl - 1],
            particle_type=ptype,
            bounds=bounds,
            dx=float(meta.get("dx", np.nan)),
            periodic=np.asarray(meta["periodic_boundary_conditions"]),
            best_step=-1 if best["step"] is None else best["step"],
            last_step=step,
            **{f"pred_{k}": v for k, v in rollouts.items()},
        )

    out = {
        "peer": "lagrangebench",
        "lagrangebench": lagrangebench.__version__ if hasattr(lagrangebench, "__version__") else "0.2.0",
        "jax": jax.__version__,
        "model": args.model,
        "num_params": n_params,
        "dataset": args.dataset,
        "particles": int((raw[1][0] != -1).sum()),
        "config": {
            "lr_start": cfg.train.optimizer.lr_start,
            "lr_final": cfg.train.optimizer.lr_final,
            "lr_decay_rate": cfg.train.optimizer.lr_decay_rate,
            "lr_decay_steps": cfg.train.optimizer.lr_decay_steps,
            "weight_decay": 1e-8,
            "pushforward": OmegaConf.to_container(pf),
            "noise_std": noise_std,
            "batch_size": bs,
            "input_seq_length": isl,
            "dtype": cfg.dtype,
            "neighbors": OmegaConf.to_container(cfg.neighbors),
            "seed": cfg.seed,
            "n_rollout_steps": args.n_rollout_steps,
            "n_trajs": n_trajs,
        },
        "wall_s_budget": args.wall_s,
        "train_wall_s": round(train_wall, 3),
        "eval_wall_s": round(eval_wall, 3),
        "compile_s": None if compile_s is None else round(compile_s, 3),
        "steps": step,
        "steps_per_s": None if step < 2 or compile_s is None else round((step - 1) / (train_wall - compile_s), 3),
        "neighbour_reallocations": n_realloc,
        "final_val_mse20": history[-1]["val_mse20"],
        "best_step": best["step"],
        "final_rollouts": {"steps": args.final_rollout_steps, "file": args.rollout_out, "done": sorted(rollouts)},
        "best_val_mse20": min((h["val_mse20"] for h in history if math.isfinite(h["val_mse20"])), default=None),
        "evals": history,
    }
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps({k: out[k] for k in ("model", "steps", "train_wall_s", "steps_per_s", "final_val_mse20")}))


if __name__ == "__main__":
    main()
