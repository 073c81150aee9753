"""Training and inference step speed: our trainer against LagrangeBench 0.2.0, same data, same run.

GNS-10-128 and SEGNN-10-64, float32, batch 1, noise 3e-4, no pushforward unroll (the work of the
first 20k LagrangeBench steps), on one LagrangeBench-format dataset (default: the paper-resolution
tgv2d sample that --make-dataset writes).

    python benchmarks/train_throughput.py --make-dataset /tmp/lbtrain      # once: writes the dataset below
    python benchmarks/train_throughput.py --dataset /tmp/lbtrain/paper/2D_TGV_2500_0.06kevery100 [--steps 20]
    # the peer side runs in /work/.venv-lb (see benchmarks/peer_lagrangebench_train.py)

--make-dataset writes tgv2d at the paper's resolution (2500 particles, dx 0.02, a frame every 100
solver steps) with 4 trajectories of 31 frames instead of the paper's 200 of 126: the step speed
depends on the particle and edge counts, not on how many trajectories there are.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

PEER = Path(__file__).with_name("peer_lagrangebench_train.py")
PAPER = {"gns": dict(latent_size=128, num_mp_steps=10), "segnn": dict(latent_size=64, num_mp_steps=10)}


def make_dataset(root: str) -> Path:
    """tgv2d at paper resolution, 4 trajectories of 31 frames (2/1/1 split), float64 SPH."""
    from bench.generate import GenerateOptions, generate_scene
    from bench.scenes import get_scene

    scene = get_scene("tgv2d")
    small = dataclasses.replace(scene.preset("paper"), n_trajectories=4, n_frames=31)
    scene = dataclasses.replace(scene, presets={**scene.presets, "paper": small})
    return generate_scene(scene, GenerateOptions(preset="paper", out=Path(root)))


def ours(dataset: str, model: str, steps: int, infer_steps: int) -> dict:
    from bench.train.config import TrainConfig
    from bench.train.trainer import Trainer

    config = TrainConfig(
        model=model,
        **PAPER[model],
        noise_std=3e-4,
        step_max=0,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
    )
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
    from bench.case import graph as nb

    nbrs = nb.allocate(trainer.graph, sample[:, isl - 1])
    mse, _ = trainer.fns["validation_rollout"](state.params, trainer.stats, nbrs, sample, ptype)  # compile
    jax.block_until_ready(mse)
    t0 = time.perf_counter()
    mse, _ = trainer.fns["validation_rollout"](state.params, trainer.stats, nbrs, sample, ptype)
    jax.block_until_ready(mse)
    infer_ms = (time.perf_counter() - t0) / n * 1e3
    edges = int((np.asarray(state.nbrs.idx[1]) < len(ptype)).sum())
    return {
        "model": model,
        "particles": int(len(ptype)),
        "edges_per_particle": edges / len(ptype),
        "train_steps_per_s": 1 / train_s,
        "train_s_per_step": train_s,
        "compile_s": compile_s,
        "infer_ms_per_step": infer_ms,
    }


def peer_env(allocator: str) -> dict[str, str]:
    """The peer's environment: glibc's own malloc settings ("system", what a LagrangeBench user
    runs) or with the huge-page tunable that `import bench` gives our child processes
    ("huge-pages"); never whatever this process happens to hold."""
    from bench.host_allocator import tunables_with_huge_pages

    env = dict(os.environ)
    tunables = tunables_with_huge_pages(env.pop("GLIBC_TUNABLES", ""), allocator == "huge-pages")
    return {**env, "GLIBC_TUNABLES": tunables} if tunables else env


def peer(dataset: str, model: str, steps: int, infer_steps: int, python: str, allocator: str) -> dict | None:
    if not Path(python).exists():
        return None
    cmd = [
        python,
        str(PEER),
        "--dataset",
        dataset,
        "--model",
        model,
        "--steps",
        str(steps),
        "--infer-steps",
        str(infer_steps),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, env=peer_env(allocator))
    if out.returncode != 0:
        print(f"peer {model} failed: {out.stderr[-800:]}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="/tmp/lbtrain/paper/2D_TGV_2500_0.06kevery100")
    ap.add_argument("--make-dataset", metavar="ROOT", help="write the benchmark's dataset under ROOT/paper/ and exit")
    ap.add_argument("--models", default="gns,segnn")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--infer-steps", type=int, default=20)
    ap.add_argument("--peer-python", default="/work/.venv-lb/bin/python")
    ap.add_argument(
        "--peer-allocator",
        choices=("system", "huge-pages"),
        default="system",
        help="glibc settings of the LagrangeBench process (ours: bench.host_allocator, in-process reuse)",
    )
    args = ap.parse_args()
    if args.make_dataset:
        print(make_dataset(args.make_dataset))
        return
    if not Path(args.dataset).is_dir():
        sys.exit(f"{args.dataset}: no such dataset; write it with --make-dataset ROOT (then --dataset ROOT/paper/...)")
    rows = []
    for model in args.models.split(","):
        p = peer(args.dataset, model, args.steps, args.infer_steps, args.peer_python, args.peer_allocator)
        o = ours(args.dataset, model, args.steps, args.infer_steps)
        print(json.dumps({"ours": o, "lagrangebench": p}), flush=True)
        rows.append((model, o, p))
    from bench.host_allocator import configure_host_allocator

    print(f"\nallocator: ours {configure_host_allocator()} (in-process), LagrangeBench {args.peer_allocator}")
    print(
        "model  particles  edges/p  ours train/s  LB train/s  ratio  ours infer ms  LB infer ms  ratio  ours "
        "compile s  LB compile s"
    )
    for model, o, p in rows:
        lt = p["train_steps_per_s"] if p else float("nan")
        li = p["infer_ms_per_step"] if p else float("nan")
        lc = p["compile_s"] if p else float("nan")
        print(
            f"{model:6s} {o['particles']:9d}  {o['edges_per_particle']:7.2f}  {o['train_steps_per_s']:12.3f}  "
            f"{lt:10.3f}  "
            f"{o['train_steps_per_s'] / lt:5.2f}  {o['infer_ms_per_step']:13.1f}  {li:11.1f}  "
            f"{li / o['infer_ms_per_step']:5.2f}  "
            f"{o['compile_s']:14.1f}  {lc:12.1f}"
        )


if __name__ == "__main__":
    main()
