"""Cost of the six metrics per frame at N = 2500, 3200, 8000, and Sinkhorn against LagrangeBench.

Clouds: a paper-resolution lattice of tgv2d (2500), rpf2d (3200) and rpf3d (8000), perturbed by
N(0, 0.1 dx) for the prediction. Each measurement runs in its own subprocess so that peak RSS
growth is the metric's own. LagrangeBench's Sinkhorn runs in its venv (peer script) on the same
clouds; the values are compared (ours: online PointCloud, eps = 0.05 mean(C_xy), threshold 1e-4).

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

    from bench.metrics.evaluate import MetricComputer
    from bench.scenes import get_scene

    x, y, box, dx = clouds(scene_name)
    scene = get_scene(scene_name)
    meta = {"dim": scene.dim, "dx": dx, "dt": 1.0, "write_every": 1, "bounds": [[0.0, b] for b in box],
            "periodic_boundary_conditions": list(scene.periodic) + [False] * (3 - scene.dim)}  # fmt: skip
    mc = MetricComputer(meta)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if metric == "sinkhorn":
        f = lambda: mc.sinkhorn(x[None].astype(np.float32), y[None].astype(np.float32))[0]  # noqa: E731
    elif metric == "density":
        # steady state of a rollout: the 3 dx list is allocated once per trajectory, then updated
        frames = np.stack([np.mod(x + k * 0.01 * dx, box) for k in range(4)])
        mc.density_metrics(frames[:1])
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
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f())
    seconds = (time.perf_counter() - t0) / reps / (4 if metric == "density" else 1)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    v = value if np.isscalar(value) else float(np.asarray(value[0])[0])
    return {"scene": scene_name, "n": len(x), "metric": metric, "seconds": seconds, "value": float(v),
            "peak_rss_growth_mb": (rss - rss0) / 1024}  # fmt: skip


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
        for metric in ("mse_ekin", "sinkhorn", "density", "chamfer"):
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
    print("\nscene  N     metric     ours s/frame  ours MB   LB s/frame  LB MB   value ours / LB (rel diff)")
    for scene, per, peer in rows:
        for metric, r in per.items():
            extra = ""
            if metric == "sinkhorn" and peer:
                rel = abs(r["value"] - peer["value"]) / abs(peer["value"])
                extra = (f"  {peer['seconds']:9.3f}  {peer['peak_rss_growth_mb']:6.0f}   {r['value']:.5g} / {peer['value']:.5g} "
                         f"({rel:.1e}); time {peer['seconds'] / r['seconds']:.1f}x less")  # fmt: skip
            print(f"{scene:6s} {r['n']:5d} {metric:10s} {r['seconds']:12.4f} {r['peak_rss_growth_mb']:8.0f}{extra}")
        total = sum(r["seconds"] for r in per.values())
        print(f"{scene:6s} all six metrics of a frame: {total:.3f} s")


if __name__ == "__main__":
    main()
