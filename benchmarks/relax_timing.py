"""The paper's Table 4 on this CPU: per-step time of a GNS rollout with 0, 1, 3, 5 relaxation
loops on paper-size RPF 2D (N = 3200) and RPF 3D (N = 8000) sample frames, and our relaxation
against the authors' algorithm (benchmarks/reference_relaxation.py) on the same input.

Sample frames: the paper-resolution lattice with N(0, 0.05 dx) random-walk motion (a synthetic
dataset written to a temporary folder); models with random initial parameters (timing does not
depend on the weights). float32 for the rollout, float64 for the relaxation comparison (as the
authors' measurements in the issue).

    python benchmarks/relax_timing.py [--scenes rpf2d,rpf3d] [--steps 12] [--skins 0,0.5]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).parent))
from reference_relaxation import reference_relaxation  # noqa: E402  (a sibling benchmark module)

MODELS = {"GNS-5-64": dict(latent_size=64, num_mp_steps=5), "GNS-10-128": dict(latent_size=128, num_mp_steps=10)}


def synthetic_dataset(scene_name: str, folder: Path, n_frames: int) -> Path:
    from bench.data.assemble import assemble_dataset
    from bench.scenes import get_scene

    scene = get_scene(scene_name)
    r, tags = scene.initial_lattice("paper")
    mask = scene.dataset_particle_mask("paper")
    r, tags = r[mask], tags[mask]
    box = np.asarray(scene.box("paper"))
    dx = scene.dx("paper")
    rng = np.random.default_rng(0)
    runs = []
    for _ in range(3):
        steps = rng.normal(0, 0.05 * dx, (n_frames, *r.shape))
        traj = np.mod(r[None] + np.cumsum(steps, axis=0), box)
        runs.append(traj)
    out = folder / f"{scene_name}_paper_sample"
    assemble_dataset(scene, "paper", runs, tags, out)
    return out


def rollout_times(folder: Path, model_kw: dict, loops_list, steps: int) -> dict:
    from bench.case.simulator import Simulator
    from bench.data.h5format import read_split
    from bench.relax import RelaxParams
    from bench.train.config import TrainConfig
    from bench.train.trainer import Trainer

    trainer = Trainer(TrainConfig(**model_kw, noise_std=0.0, step_max=0), folder)
    sim = Simulator.from_case(trainer.case, trainer.init_state().params)
    t = read_split(folder, "test")[0]
    pos = np.swapaxes(t.position, 0, 1).astype(np.float32)
    out = {}
    for loops in loops_list:
        relax = RelaxParams(loops, 0.001) if loops else RelaxParams()
        sim.rollout(pos, t.particle_type, 2, relax)  # compile
        res = sim.rollout(pos, t.particle_type, steps, relax)
        out[loops] = {
            "step_ms": float(np.median(res.step_s)) * 1e3,
            "model_ms": float(np.median(res.model_s)) * 1e3,
            "relax_ms": float(np.median(res.relax_s)) * 1e3,
        }
    return out


def relaxation_vs_reference(folder: Path, skins, reps: int = 5) -> dict:
    """Per-loop time, ours (each skin) and the reference's, on one sample frame; max |difference|."""
    from bench.data.h5format import read_split
    from bench.data.metadata import load_metadata
    from bench.geometry.box import DxGeometry
    from bench.relax import Relaxation

    meta = load_metadata(folder)
    t = read_split(folder, "test")[0]
    r_prev, r = (jnp.asarray(t.position[k], jnp.float64) for k in (4, 5))
    g = DxGeometry.from_metadata(meta)
    n = r.shape[0]
    loops, alpha = 5, 0.001
    ref, ref_capacity = reference_relaxation(g.box, g.dim, n, False, loops, alpha)
    tag = jnp.zeros(n, jnp.int32)
    out_ref = ref(g.to_dx(r), g.to_dx(r_prev), tag).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(reps):
        ref(g.to_dx(r), g.to_dx(r_prev), tag).block_until_ready()
    ref_ms = (time.perf_counter() - t0) / reps / loops * 1e3
    res = {"n": n, "reference_ms_per_loop": ref_ms, "reference_pairs": ref_capacity}
    for skin in skins:
        rlx = Relaxation(g, np.zeros(n, int), has_walls=False, skin=skin)
        fn = jax.jit(lambda r, rp, nb: rlx.relax(r, rp, nb, alpha, 0.0, loops))
        nbrs = rlx.allocate(r)
        out, nb2 = fn(r, r_prev, nbrs)
        out.block_until_ready()
        assert not bool(nb2.did_buffer_overflow)
        t0 = time.perf_counter()
        for _ in range(reps):
            fn(r, r_prev, nbrs)[0].block_until_ready()
        ms = (time.perf_counter() - t0) / reps / loops * 1e3
        diff = float(jnp.max(jnp.abs(g.to_dx(out) - out_ref)))  # in dx
        res[f"ours_skin{skin:g}"] = {
            "ms_per_loop": ms,
            "pairs": int(nbrs.idx.shape[1]),
            "max_abs_diff_dx": diff,
            "ratio_to_reference": ms / ref_ms,
        }
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="rpf2d,rpf3d")
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--skins", default="0,0.5")
    ap.add_argument("--models", default=",".join(MODELS))
    args = ap.parse_args()
    skins = [float(s) for s in args.skins.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        for scene in args.scenes.split(","):
            folder = synthetic_dataset(scene, Path(tmp), 6 + args.steps + 2)
            cmp = relaxation_vs_reference(folder, skins)
            print(json.dumps({"scene": scene, "relaxation": cmp}), flush=True)
            for name in args.models.split(","):
                times = rollout_times(folder, MODELS[name], (0, 1, 3, 5), args.steps)
                t0 = times[0]["step_ms"]
                print(json.dumps({"scene": scene, "model": name, "times": times}), flush=True)
                line = ", ".join(
                    f"l={k}: {v['step_ms']:.1f} ms ({v['step_ms'] / t0:.2f}x, relax {v['relax_ms']:.1f})"
                    for k, v in times.items()
                )
                per_loop = times[5]["relax_ms"] / 5
                print(
                    f"{scene} {name}: {line}; relaxation per loop {per_loop:.1f} ms = {100 * per_loop / t0:.1f}% "
                    "of the model step"
                )


if __name__ == "__main__":
    main()
