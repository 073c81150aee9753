"""Training steps per second of the `cpu` preset's models on every cpu dataset: the measurement
behind the cpu step counts in experiments/train.yaml (all trainings of `bench run all` should fit
in about 40 minutes together on a 2-core CPU).

    python benchmarks/cpu_training_sizes.py [--steps 30] [--data-dir datasets]
"""

from __future__ import annotations

import argparse
import json
import time

import jax

# as every bench task runs (bench/harness/tasks.py): the rates of `bench run all`, not of a float32 process
jax.config.update("jax_enable_x64", True)

from bench.data.assemble import dataset_path  # noqa: E402
from bench.scenes import SCENES  # noqa: E402
from bench.train.recipes import train_config  # noqa: E402
from bench.train.trainer import Trainer  # noqa: E402


def measure(scene, model: str, steps: int, data_dir: str) -> dict:
    config = train_config("cpu", model, scene.name, step_max=0)
    t0 = time.perf_counter()
    trainer = Trainer(config, dataset_path(data_dir, scene, "cpu"))
    state = trainer.init_state()
    trainer.update(state, trainer.batch(0), 0)
    jax.block_until_ready(state.params)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in range(1, steps + 1):
        trainer.update(state, trainer.batch(s), 0)
    jax.block_until_ready(state.params)
    rate = steps / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    trainer.validation_loss(state.params)
    eval_first_s = time.perf_counter() - t0  # compiles the validation rollout
    t0 = time.perf_counter()
    trainer.validation_loss(state.params)
    eval_s = time.perf_counter() - t0
    return {
        "scene": scene.name,
        "model": model,
        "particles": int(trainer.batch(0).positions.shape[1]),
        "steps_per_s": rate,
        "compile_s": compile_s,
        "eval_first_s": eval_first_s,
        "eval_s": eval_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--data-dir", default="datasets")
    ap.add_argument("--models", default="gns,segnn")
    ap.add_argument("--scenes", default=",".join(SCENES))
    args = ap.parse_args()
    for name in args.scenes.split(","):
        for model in args.models.split(","):
            print(json.dumps(measure(SCENES[name], model, args.steps, args.data_dir)), flush=True)


if __name__ == "__main__":
    main()
