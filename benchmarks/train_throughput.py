"""Training and inference step speed: our trainer against LagrangeBench 0.2.0, same data, same run.

GNS-10-128 and SEGNN-10-64, float32, batch 1, noise 3e-4, no pushforward unroll (the work of the
first 20k LagrangeBench steps), on one LagrangeBench-format dataset (default: the paper-size
tgv2d sample that benchmarks/peer_lagrangebench_train.py documents).

    python benchmarks/train_throughput.py --dataset /tmp/lbtrain/2D_TGV_2500_0.06kevery100 [--steps 20]
    # the peer side runs in /work/.venv-lb (see benchmarks/peer_lagrangebench_train.py)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

PEER = Path(__file__).with_name("peer_lagrangebench_train.py")
PAPER = {"gns": dict(latent_size=128, num_mp_steps=10), "segnn": dict(latent_size=64, num_mp_steps=10)}


def ours(dataset: str, model: str, steps: int, infer_steps: int) -> dict:
    from bench.train.trainer import Trainer, TrainConfig

    config = TrainConfig(model=model, **PAPER[model], noise_std=3e-4, step_max=0, pushforward_steps=(-1,),
                         pushforward_unrolls=(0,), pushforward_probs=(1,))  # fmt: skip
    trainer = Trainer(config, dataset)
    t0 = time.perf_counter()
    state = trainer.init_state()
    trainer.update(state, trainer.batch(0), 0)  # compile
    jax.block_until_ready(state.params)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in range(1, steps + 1):
        trainer.update(state, trainer.batch(s), 0)
    jax.block_until_ready(state.params)
    train_s = (time.perf_counter() - t0) / steps
    # inference: one rollout step = features + model + integrate, as in a validation rollout
    traj, ptype = trainer.valid_samples()[0]
    isl = config.input_seq_length
    n = min(infer_steps, traj.shape[1] - isl)
    sample = traj[:, : isl + n]
    from bench.train import neighbors as nb

    nbrs = nb.allocate(trainer.graph, sample[:, isl - 1])
    mse, _ = trainer.fns["rollout"](state.params, trainer.stats, nbrs, sample, ptype)  # compile
    jax.block_until_ready(mse)
    t0 = time.perf_counter()
    mse, _ = trainer.fns["rollout"](state.params, trainer.stats, nbrs, sample, ptype)
    jax.block_until_ready(mse)
    infer_ms = (time.perf_counter() - t0) / n * 1e3
    edges = int((np.asarray(state.nbrs.idx[1]) < len(ptype)).sum())
    return {"model": model, "particles": int(len(ptype)), "edges_per_particle": edges / len(ptype),
            "train_steps_per_s": 1 / train_s, "train_s_per_step": train_s, "compile_s": compile_s,
            "infer_ms_per_step": infer_ms}  # fmt: skip


def peer(dataset: str, model: str, steps: int, infer_steps: int, python: str) -> dict | None:
    if not Path(python).exists():
        return None
    cmd = [python, str(PEER), "--dataset", dataset, "--model", model, "--steps", str(steps), "--infer-steps", str(infer_steps)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        print(f"peer {model} failed: {out.stderr[-800:]}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="/tmp/lbtrain/2D_TGV_2500_0.06kevery100")
    ap.add_argument("--models", default="gns,segnn")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--infer-steps", type=int, default=20)
    ap.add_argument("--peer-python", default="/work/.venv-lb/bin/python")
    args = ap.parse_args()
    rows = []
    for model in args.models.split(","):
        p = peer(args.dataset, model, args.steps, args.infer_steps, args.peer_python)
        o = ours(args.dataset, model, args.steps, args.infer_steps)
        print(json.dumps({"ours": o, "lagrangebench": p}), flush=True)
        rows.append((model, o, p))
    print("\nmodel  particles  edges/p  ours train/s  LB train/s  ratio  ours infer ms  LB infer ms  ratio  ours compile s  LB compile s")
    for model, o, p in rows:
        lt = p["train_steps_per_s"] if p else float("nan")
        li = p["infer_ms_per_step"] if p else float("nan")
        lc = p["compile_s"] if p else float("nan")
        print(f"{model:6s} {o['particles']:9d}  {o['edges_per_particle']:7.2f}  {o['train_steps_per_s']:12.3f}  {lt:10.3f}  "
              f"{o['train_steps_per_s'] / lt:5.2f}  {o['infer_ms_per_step']:13.1f}  {li:11.1f}  {li / o['infer_ms_per_step']:5.2f}  "
              f"{o['compile_s']:14.1f}  {lc:12.1f}")


if __name__ == "__main__":
    main()
