"""SPH ground-truth throughput: our solver against jax-sph 0.1.0 on the same cases, same run.

Cases at the LagrangeBench (`paper`) particle counts: tgv2d (2500), ldc2d (3136 with walls),
dam2d (7244 with walls), tgv3d (8000). float32 on both sides unless --x64, initial lattice (no relaxation),
timed steps after compilation. Reports steps/s, particle-steps/s and the ratio ours / jax-sph.

    python benchmarks/sph_throughput.py [--steps 200] [--cases tgv2d,ldc2d] [--skin 0,0.5] [--preset cpu] [--x64]
    python benchmarks/sph_throughput.py --half-vs-full 5 --x64 --preset cpu --cases ldc3d,rpf3d --skin 0.5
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


def build(case: str, preset: str, skin: float, block: int, backend: str = "auto", half: bool = True):
    """A solver on the scene's initial lattice, compiled; returns (advance_block, info)."""
    from bench.scene_setup import initial_velocity, prescribed_wall_velocity, production_config
    from bench.scenes import get_scene
    from bench.sph.solver import SPHSolver

    scene = get_scene(case)
    r, tags = scene.initial_lattice(preset)
    config = production_config(scene, preset, neighbor_skin=skin, neighbor_backend=backend, half_pairs=half)
    solver = SPHSolver(config, tags, prescribed_wall_velocity(scene, tags))
    state, nbrs = solver.initial_state(r, initial_velocity(scene, r) * (tags == 0)[:, None])
    carry = list(solver.advance(state, nbrs, block))  # compile
    jax.block_until_ready(carry[0].r)

    def advance_block() -> float:
        t0 = time.perf_counter()
        carry[:] = solver.advance(*carry, block)
        jax.block_until_ready(carry[0].r)
        return time.perf_counter() - t0

    info = {
        "case": case,
        "preset": preset,
        "particles": len(tags),
        "skin": skin,
        "backend": solver.neighbor_backend,
        "pairs": "half" if half else "full",
        "dtype": str(state.r.dtype),
        "block": block,
    }
    return advance_block, info, solver


def ours(
    case: str, steps: int, skin: float, block: int, backend: str = "auto", preset: str = "paper", half: bool = True
) -> dict:
    advance_block, info, solver = build(case, preset, skin, block, backend, half)
    seconds, done = 0.0, 0
    while done < steps:
        seconds += advance_block()
        done += block
    return {
        **info,
        "steps": done,
        "seconds": seconds,
        "steps_per_s": done / seconds,
        "reallocations": solver.reallocations,
    }


def half_against_full(case: str, preset: str, steps: int, skin: float, block: int, rounds: int) -> dict:
    """The half and the full pair list interleaved, block by block, in one process: the ratio
    holds on a busy machine where the absolute figures do not."""
    variants = {half: build(case, preset, skin, block, "auto", half) for half in (False, True)}
    times: dict[bool, list[float]] = {False: [], True: []}
    per_round = max(1, steps // block // rounds)
    for _ in range(rounds):
        for half, (advance_block, _, _) in variants.items():
            times[half].append(sum(advance_block() for _ in range(per_round)) / (per_round * block))
    full_s, half_s = float(np.median(times[False])), float(np.median(times[True]))
    info = variants[True][1]
    return {
        **info,
        "pairs": "half vs full",
        "full_ms_per_step": 1e3 * full_s,
        "half_ms_per_step": 1e3 * half_s,
        "speedup": full_s / half_s,
        "rounds": rounds,
    }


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
    ap.add_argument("--preset", default="paper", help="the scenes' scale (paper: LagrangeBench's particle counts)")
    ap.add_argument("--x64", action="store_true", help="float64, as `bench datasets generate` runs the solver")
    ap.add_argument(
        "--half-vs-full",
        type=int,
        default=0,
        metavar="ROUNDS",
        help="instead of the peer comparison: our half pair list against the full one, interleaved in ROUNDS rounds",
    )
    args = ap.parse_args()
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    if args.half_vs_full:
        print("\ncase    preset particles  backend  dtype    full ms/step  half ms/step  speedup")
        for case in args.cases.split(","):
            for skin in (float(s) for s in args.skin.split(",")):
                o = half_against_full(case, args.preset, args.steps, skin, args.block, args.half_vs_full)
                print(json.dumps(o), flush=True)
                print(
                    f"{case:7s} {o['preset']:6s} {o['particles']:9d}  {o['backend']:7s}  {o['dtype']:7s}  "
                    f"{o['full_ms_per_step']:12.2f}  {o['half_ms_per_step']:12.2f}  {o['speedup']:6.2f}",
                    flush=True,
                )
        return
    rows = []
    for case in args.cases.split(","):
        p = peer(case, args.steps if case != "tgv3d" else max(20, args.steps // 10), args.peer_python)
        for backend in args.backends.split(","):
            for skin in (float(s) for s in args.skin.split(",")):
                o = ours(
                    case,
                    args.steps if case != "tgv3d" else max(20, args.steps // 5),
                    skin,
                    args.block,
                    backend,
                    args.preset,
                )
                ratio = o["steps_per_s"] / p["steps_per_s"] if p else float("nan")
                rows.append(
                    (
                        case,
                        o["particles"],
                        o["backend"],
                        skin,
                        o["steps_per_s"],
                        p["steps_per_s"] if p else float("nan"),
                        ratio,
                    )
                )
                print(json.dumps({"ours": o, "jax_sph": p, "ratio": ratio}), flush=True)
    print("\ncase    particles  backend  skin  ours steps/s  jax-sph steps/s  ratio  ours particle-steps/s")
    for case, n, backend, skin, so, sp, ratio in rows:
        print(f"{case:7s} {n:9d}  {backend:7s}  {skin:4.2f}  {so:12.2f}  {sp:15.2f}  {ratio:5.2f}  {so * n:.3g}")


if __name__ == "__main__":
    main()
