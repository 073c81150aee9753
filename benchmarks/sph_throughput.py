"""SPH ground-truth throughput: our solver against jax-sph 0.1.0 on the same cases, same run.

Cases at the LagrangeBench (`paper`) particle counts: tgv2d (2500), ldc2d (3136 with walls),
dam2d (7244 with walls), tgv3d (8000). float32 on both sides, initial lattice (no relaxation),
timed steps after compilation. Reports steps/s, particle-steps/s and the ratio ours / jax-sph.

    python benchmarks/sph_throughput.py [--steps 200] [--cases tgv2d,ldc2d] [--skin 0,0.5]
    # the peer side needs the venv of benchmarks/peer_jaxsph.py (--peer-python to point at it)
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

CASES = {"tgv2d": "tgv2d", "ldc2d": "ldc2d", "dam2d": "dam2d", "tgv3d": "tgv3d"}
PEER = Path(__file__).with_name("peer_jaxsph.py")


def ours(case: str, steps: int, skin: float, block: int, backend: str = "auto") -> dict:
    from bench.scenes import get_scene
    from bench.sph.setups import initial_velocity, prescribed_wall_velocity, production_config
    from bench.sph.solver import SPHSolver

    scene = get_scene(case)
    r, tags = scene.initial_lattice("paper")
    solver = SPHSolver(production_config(scene, "paper", neighbor_skin=skin, neighbor_backend=backend), tags, prescribed_wall_velocity(scene, tags))
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r) * (tags == 0)[:, None])
    state, nbrs = solver.advance(state, nbrs, block)  # compile
    jax.block_until_ready(state.r)
    t0 = time.perf_counter()
    done = 0
    while done < steps:
        state, nbrs = solver.advance(state, nbrs, block)
        done += block
    jax.block_until_ready(state.r)
    seconds = time.perf_counter() - t0
    return {"case": case, "particles": len(tags), "steps": done, "seconds": seconds, "steps_per_s": done / seconds,
            "skin": skin, "backend": solver.neighbor_backend, "reallocations": solver.reallocations}  # fmt: skip


def peer(case: str, steps: int, python: str) -> dict | None:
    if not Path(python).exists():
        return None
    out = subprocess.run([python, str(PEER), "--case", case, "--steps", str(steps)], capture_output=True, text=True)
    if out.returncode != 0:
        print(f"peer {case} failed: {out.stderr[-500:]}", file=sys.stderr)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--block", type=int, default=20, help="steps per jitted call (ours)")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--skin", default="0,0.5", help="comma-separated neighbour skins (in dx) to measure")
    ap.add_argument("--backends", default="auto", help="comma-separated neighbour backends (auto, jaxmd, cells)")
    ap.add_argument("--peer-python", default="/work/.venv-jaxsph/bin/python")
    args = ap.parse_args()
    rows = []
    for case in args.cases.split(","):
        p = peer(case, args.steps if case != "tgv3d" else max(20, args.steps // 10), args.peer_python)
        for backend in args.backends.split(","):
            for skin in (float(s) for s in args.skin.split(",")):
                o = ours(case, args.steps if case != "tgv3d" else max(20, args.steps // 5), skin, args.block, backend)
                ratio = o["steps_per_s"] / p["steps_per_s"] if p else float("nan")
                rows.append((case, o["particles"], o["backend"], skin, o["steps_per_s"], p["steps_per_s"] if p else float("nan"), ratio))
                print(json.dumps({"ours": o, "jax_sph": p, "ratio": ratio}), flush=True)
    print("\ncase    particles  backend  skin  ours steps/s  jax-sph steps/s  ratio  ours particle-steps/s")
    for case, n, backend, skin, so, sp, ratio in rows:
        print(f"{case:7s} {n:9d}  {backend:7s}  {skin:4.2f}  {so:12.2f}  {sp:15.2f}  {ratio:5.2f}  {so * n:.3g}")


if __name__ == "__main__":
    main()
