"""Peer side of benchmarks/metric_cost.py: LagrangeBench 0.2.0's Sinkhorn (ott-jax 0.4.6, three
dense N x N cost matrices) on clouds from an .npz file. Runs in the LagrangeBench venv.

    /work/.venv-lb/bin/python benchmarks/peer_lagrangebench_sinkhorn.py CLOUDS.npz
prints one JSON line: value, seconds per frame (after compilation), peak RSS growth in MB.
"""

import json
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from lagrangebench.evaluate.metrics import MetricsComputer


def main() -> None:
    data = np.load(sys.argv[1])
    x, y, box = data["x"].astype(np.float32), data["y"].astype(np.float32), data["box"]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    side = jnp.asarray(box, jnp.float32)

    def disp(a, b):  # jax_md.space.periodic's displacement (jax-md is not in the LagrangeBench venv)
        d = a - b
        return jnp.mod(d + side * 0.5, side) - side * 0.5

    mc = MetricsComputer(["sinkhorn"], disp, {"dim": x.shape[1]}, input_seq_length=6)
    f = jax.jit(mc._sinkhorn_ott)
    value = float(f(jnp.asarray(x), jnp.asarray(y)))  # compile
    t0 = time.perf_counter()
    reps = 3
    for _ in range(reps):
        v = f(jnp.asarray(x), jnp.asarray(y))
        v.block_until_ready()
    seconds = (time.perf_counter() - t0) / reps
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        json.dumps(
            {"value": value, "seconds": seconds, "peak_rss_growth_mb": (rss - rss0) / 1024, "n": int(x.shape[0])}
        )
    )


if __name__ == "__main__":
    main()
