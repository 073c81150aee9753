"""Training-step time with bench's host-allocator settings (bench.host_allocator) against glibc's defaults.

Each round runs the cpu preset's training step of MODEL on one dataset in three fresh processes,
one after the other (rounds interleave them, so a busy machine slows all alike): "system"
(BENCH_HOST_ALLOCATOR=system, glibc's defaults), "reuse" (the mallopt settings: how the `bench`
command itself runs) and "huge pages" (started with the glibc tunable: how the pipeline's workers
run). Per process: seconds per step after compilation, and the user time,
kernel time and minor page faults per step. Reports the medians and the ratios against system.

    python benchmarks/host_allocator.py --path datasets/cpu/2D_RPF_800_0.5kevery50 --scene rpf2d \
        [--model gns] [--steps 60] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

from bench.host_allocator import ENV, TUNABLE

CHILD = r"""
import json, resource, sys, time
import bench  # applies (or, with BENCH_HOST_ALLOCATOR=system, does not apply) the settings
import jax
jax.config.update("jax_enable_x64", True)
from bench.host_allocator import configure_host_allocator
from bench.train.recipes import train_config
from bench.train.trainer import Trainer
path, scene, model, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
trainer = Trainer(train_config("cpu", model, scene), path)
state = trainer.init_state()
trainer.update(state, trainer.batch(0), 0)
jax.block_until_ready(state.params)
r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
for s in range(1, steps + 1):
    trainer.update(state, trainer.batch(s), 0)
jax.block_until_ready(state.params)
dt, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"applied": configure_host_allocator(), "s_per_step": dt / steps,
                  "user_s_per_step": (r1.ru_utime - r0.ru_utime) / steps,
                  "sys_s_per_step": (r1.ru_stime - r0.ru_stime) / steps,
                  "minor_faults_per_step": (r1.ru_minflt - r0.ru_minflt) / steps}))
"""


SETTINGS = {"system": ("system", ""), "reuse": ("reuse", ""), "huge pages": ("reuse", f"{TUNABLE}=1")}


def measure(setting: str, args) -> dict:
    choice, tunables = SETTINGS[setting]
    env = {**os.environ, ENV: choice, "GLIBC_TUNABLES": tunables}
    out = subprocess.run(
        [sys.executable, "-c", CHILD, args.path, args.scene, args.model, str(args.steps)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--path", required=True, help="a dataset folder (bench or LagrangeBench format)")
    ap.add_argument("--scene", required=True, help="its scene, for the cpu preset's training config")
    ap.add_argument("--model", default="gns", choices=("gns", "segnn"))
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    runs = {s: [] for s in SETTINGS}
    for r in range(args.rounds):
        for setting in runs:
            runs[setting].append(measure(setting, args))
            print(f"round {r + 1} {setting}: {json.dumps(runs[setting][-1])}", flush=True)
    med = {s: {k: statistics.median(m[k] for m in ms) for k in ms[0] if k != "applied"} for s, ms in runs.items()}
    print(f"{args.model} {args.scene}, median of {args.rounds} rounds")
    print(f"{'setting':10s} {'ms/step':>8s} {'user ms':>8s} {'kernel ms':>9s} {'faults':>8s} {'speed-up':>8s}")
    for s, m in med.items():
        print(
            f"{s:10s} {m['s_per_step'] * 1e3:8.1f} {m['user_s_per_step'] * 1e3:8.1f} "
            f"{m['sys_s_per_step'] * 1e3:9.1f} {m['minor_faults_per_step']:8.0f} "
            f"{med['system']['s_per_step'] / m['s_per_step']:7.2f}x"
        )


if __name__ == "__main__":
    main()
