"""Cost of the six metrics per frame at N = 2500, 3200, 8000, and Sinkhorn against LagrangeBench.

Clouds: a paper-resolution lattice of tgv2d (2500), rpf2d (3200) and rpf3d (8000), perturbed by
N(0, 0.1 dx) for the prediction. Each measurement runs in its own subprocess so that peak RSS
growth is the metric's own. LagrangeBench's Sinkhorn runs in its venv (peer script) on the same
clouds. Values are compared with a converged reference: our solver with a float64 kernel at
marginal error 1e-9, cross-checked by ott-jax's dense solver at 1e-8 where N <= 3200 (ours: the
fused solver of bench.metrics.sinkhorn, eps = 0.05 mean(C_xy), threshold 1e-5).

    python benchmarks/metric_cost.py [--peer-python /work/.venv-lb/bin/python] [--sizes tgv2d,rpf2d,rpf3d]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PEER = Path(__file__).with_name("peer_lagrangebench_sinkhorn.py")
DENSITY_FRAMES = 40


def clouds(scene_name: str, seed: int = 0):
    from bench.scenes import get_scene

    scene = get_scene(scene_name)
    r, _ = scene.initial_lattice("paper")
    dx = scene.dx("paper")
    box = np.asarray(scene.box("paper"), float)
    rng = np.random.default_rng(seed)
    y = r.astype(np.float64)
    x = np.mod(y + rng.normal(0, 0.1 * dx, y.shape), box)
    return x, y, box, dx


def one(scene_name: str, metric: str) -> dict:
    """Run in a subprocess: time (after compilation) and peak RSS growth of one metric on one frame."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)  # as every bench task
    from bench.metrics.rollout_metrics import MetricComputer
    from bench.scenes import get_scene

    x, y, box, dx = clouds(scene_name)
    scene = get_scene(scene_name)
    meta = {
        "dim": scene.dim,
        "dx": dx,
        "dt": 1.0,
        "write_every": 1,
        "bounds": [[0.0, b] for b in box],
        "periodic_boundary_conditions": list(scene.periodic) + [False] * (3 - scene.dim),
    }
    mc = MetricComputer(meta)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if metric == "sinkhorn":
        f = lambda: mc.sinkhorn(x[None], y[None])[0]  # noqa: E731
    elif metric == "sinkhorn_ref":
        from bench.metrics.sinkhorn import sinkhorn_divergence

        per = tuple(bool(p) for p in mc.periodic)
        g = jax.jit(lambda a, b: sinkhorn_divergence(a, b, tuple(box), per, threshold=1e-9, kernel_dtype=jnp.float64))
        f = lambda: g(jnp.asarray(x), jnp.asarray(y))  # noqa: E731
    elif metric == "sinkhorn_ott":
        from bench.metrics.sinkhorn_ott import sinkhorn_divergence_ott

        g = jax.jit(lambda a, b: sinkhorn_divergence_ott(a, b, box, mc.periodic, threshold=1e-8, batch_size=None))
        f = lambda: g(jnp.asarray(x), jnp.asarray(y))  # noqa: E731
    elif metric == "density":
        # as in a 400-step rollout at stride 10: the 3 dx list is allocated once for 40 frames,
        # then updated; the allocation is part of the per-frame cost
        frames = np.stack([np.mod(x + k * 0.01 * dx, box) for k in range(DENSITY_FRAMES)])
        mc.density_metrics(frames[:2])
        f = lambda: mc.density_metrics(frames)[0][-1]  # noqa: E731  (rho-MAE and Dirichlet together)
    elif metric == "chamfer":
        f = lambda: mc.chamfer(x[None], y[None])[0]  # noqa: E731
    elif metric == "mse_ekin":
        from bench.metrics.kinetic_energy import kinetic_energy_sq_error
        from bench.metrics.position import position_mse

        xx, yy = jnp.asarray(np.stack([y, x])), jnp.asarray(np.stack([y, y]))

        def f():
            a = position_mse(xx, yy, mc.displacement)
            b = kinetic_energy_sq_error(xx, yy, mc.displacement, 1.0, dx)[2]
            return float(a[1]) + float(b[0])
    else:
        raise ValueError(metric)
    value = f()  # compile
    reps = 1 if metric.startswith("sinkhorn_") else 3
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f())
    seconds = (time.perf_counter() - t0) / reps / (DENSITY_FRAMES if metric == "density" else 1)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    v = value if np.ndim(value) == 0 else float(np.asarray(value[0])[0])
    return {
        "scene": scene_name,
        "n": len(x),
        "metric": metric,
        "seconds": seconds,
        "value": float(v),
        "peak_rss_growth_mb": (rss - rss0) / 1024,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="tgv2d,rpf2d,rpf3d")
    ap.add_argument("--peer-python", default="/work/.venv-lb/bin/python")
    ap.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(*args.one)))
        return
    rows = []
    for scene in args.sizes.split(","):
        per = {}
        refs = ("sinkhorn_ref", "sinkhorn_ott") if scene != "rpf3d" else ("sinkhorn_ref",)
        for metric in ("mse_ekin", "sinkhorn", "density", "chamfer") + refs:
            out = subprocess.run([sys.executable, __file__, "--one", scene, metric], capture_output=True, text=True)
            if out.returncode:
                print(out.stderr[-2000:], file=sys.stderr)
                continue
            per[metric] = json.loads(out.stdout.strip().splitlines()[-1])
            print(json.dumps(per[metric]), flush=True)
        peer = None
        if Path(args.peer_python).exists():
            x, y, box, _ = clouds(scene)
            with tempfile.NamedTemporaryFile(suffix=".npz") as tmp:
                np.savez(tmp.name, x=x, y=y, box=box)
                out = subprocess.run([args.peer_python, str(PEER), tmp.name], capture_output=True, text=True)
            if out.returncode == 0:
                peer = json.loads(out.stdout.strip().splitlines()[-1])
                print(json.dumps({"peer": peer}), flush=True)
            else:
                print(out.stderr[-2000:], file=sys.stderr)
        rows.append((scene, per, peer))
    print(
        "\nscene  N     metric     ours s/frame  ours MB   LB s/frame  LB MB   "
        "value: converged ref | ours (rel) | LB (rel) | ott dense 1e-8 (rel)"
    )
    for scene, per, peer in rows:
        for metric, r in per.items():
            if metric.startswith("sinkhorn_"):
                continue
            extra = ""
            if metric == "sinkhorn" and peer and "sinkhorn_ref" in per:
                ref = per["sinkhorn_ref"]["value"]
                rel = lambda v: abs(v - ref) / abs(ref)  # noqa: E731
                ott = per.get("sinkhorn_ott")
                ott_s = f" | {ott['value']:.6g} ({rel(ott['value']):.1e})" if ott else ""
                extra = (
                    f"  {peer['seconds']:9.3f}  {peer['peak_rss_growth_mb']:6.0f}   {ref:.6g} | {r['value']:.6g} "
                    f"({rel(r['value']):.1e}) | {peer['value']:.6g} ({rel(peer['value']):.1e}){ott_s}; "
                    f"time {peer['seconds'] / r['seconds']:.1f}x less"
                )
            print(f"{scene:6s} {r['n']:5d} {metric:10s} {r['seconds']:12.4f} {r['peak_rss_growth_mb']:8.0f}{extra}")
        total = sum(r["seconds"] for r in per.values() if not r["metric"].startswith("sinkhorn_"))
        print(f"{scene:6s} all six metrics of a frame: {total:.3f} s")


if __name__ == "__main__":
    main()
