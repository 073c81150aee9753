"""Learning curve of one training: validation MSE_20 and the survival of validation rollouts over
the preset's test horizon, against training steps and wall time.

At every validation of the training (its eval_every), the model is also rolled out without
relaxation on the first --n-trajs validation chunks over the scene's rollout horizon, and the
first diverged step of each (bench.metrics.divergence: non-finite, fluid beyond the walls,
kinetic energy 100x the truth's), its position MSE over the steps it held and the MSE of
standing still (every particle left at its last input position) are recorded; with
--test-probe every test chunk too, to read how well survival on validation predicts the test's
(nothing selects on it). This probe's time is not counted in wall_s; the trainer's own selection
rollouts (select_rollout_steps) are, so pass `--set select_rollout_steps=0` to avoid rolling the
validation chunks out twice when only the curve is wanted.
Recipes are compared by passing TrainConfig fields with --set (the rest is the preset's config
for the scene, scaled to --steps as `bench train --steps` scales it).

    python benchmarks/learning_curve.py --scene ldc2d --model gns --steps 4000 \\
        [--set lr_start=1e-3 --set lr_warmup_steps=100] [--data-dir datasets] [--out curve.json]

Output: one JSON object (config, entries [{step, val_loss, wall_s, eval_s, diverged_step (1-based,
None: held), diverged_how (bench.horizon.HorizonOutcome), horizon_mse, still_mse: [...], and test_*
alike}],
wall_s), also printed as a table; wall_s - eval_s is the training time without validation, the
clock of benchmarks/peer_lagrangebench_curve.py.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # as every bench task runs

from bench.case.simulator import Simulator  # noqa: E402
from bench.data.assemble import dataset_path  # noqa: E402
from bench.evaluate import split_chunks  # noqa: E402
from bench.horizon import HorizonProbe  # noqa: E402
from bench.scenes import SCENES  # noqa: E402
from bench.train.loop import train  # noqa: E402
from bench.train.recipes import train_config  # noqa: E402


def parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if text.startswith("[") and text.endswith("]"):
        return [parse_value(t.strip()) for t in text[1:-1].split(",") if t.strip()]
    return {"true": True, "false": False}.get(text.lower(), text)


def survival_probe(dataset: Path, n_steps: int, n_trajs: int, splits: tuple[str, ...] = ("valid",)):
    """on_eval for `train`: per split, each chunk rolled out over n_steps (bench.horizon):
    first diverged step (None = survived), position MSE over the steps it held, and the MSE of
    standing still; the validation split's first n_trajs chunks, every chunk of the other splits.
    Test-split entries are for reading how well validation survival predicts the test's; nothing
    selects on them."""
    probes = {}

    def on_eval(trainer, step, params):
        sim = Simulator.from_case(trainer.case, params)
        entry = {}
        for split in splits:
            if split not in probes:
                isl = trainer.config.input_seq_length
                chunks = split_chunks(dataset, split, isl, n_steps, n_trajs if split == "valid" else -1)
                probes[split] = HorizonProbe(trainer.metadata, chunks, isl, n_steps)
            outcomes = probes[split].outcomes(sim)
            steps = [None if o.diverged_at is None else o.diverged_at + 1 for o in outcomes]  # 1-based
            prefix = "" if split == "valid" else f"{split}_"
            entry.update(
                {
                    f"{prefix}diverged_step": steps,
                    f"{prefix}diverged_how": [o.diverged_how for o in outcomes],
                    f"{prefix}horizon_mse": [o.mse for o in outcomes],
                    f"{prefix}still_mse": [o.still_mse for o in outcomes],
                }
            )
            print(
                f"  step {step} {split}: held {sum(o.held for o in outcomes)}/{len(outcomes)}, diverged at "
                f"{steps} {[o.diverged_how for o in outcomes]}, MSE / still "
                f"{[None if o.mse is None else round(o.mse / o.still_mse, 3) for o in outcomes]}",
                flush=True,
            )
        return entry

    return on_eval


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", required=True, choices=sorted(SCENES))
    p.add_argument("--model", default="gns", choices=["gns", "segnn"])
    p.add_argument("--variant", default="baseline", choices=["baseline", "g"])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--steps", type=int, help="training steps (default: the preset's for the scene)")
    p.add_argument("--eval-every", type=int, help="validation interval (default: the scaled schedule's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a TrainConfig field")
    p.add_argument("--n-trajs", type=int, default=2, help="validation chunks rolled out over the horizon")
    p.add_argument("--horizon", type=int, help="rollout steps (default: the scene's test horizon)")
    p.add_argument("--data-dir", default="datasets")
    p.add_argument(
        "--dataset", help="a dataset folder instead of DATA_DIR/PRESET/NAME (e.g. one made with other settings)"
    )
    p.add_argument(
        "--test-probe",
        action="store_true",
        help="also roll every test chunk out at each validation (read-only: survival on test vs validation)",
    )
    p.add_argument("--out", help="JSON output path")
    p.add_argument(
        "--keep", help="keep the training's checkpoints (best/, latest/) in this folder instead of discarding them"
    )
    args = p.parse_args(argv)
    scene = SCENES[args.scene]
    overrides = dict(kv.split("=", 1) for kv in args.set)
    overrides = {k: parse_value(v) for k, v in overrides.items()}
    config = train_config(args.preset, args.model, args.scene, steps=args.steps, variant=args.variant, **overrides)
    if args.eval_every:
        config = type(config)(**{**config.to_dict(), "eval_every": args.eval_every})
    dataset = Path(args.dataset) if args.dataset else dataset_path(args.data_dir, scene, args.preset)
    horizon = args.horizon or scene.preset(args.preset).n_rollout_steps
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as scratch:
        splits = ("valid", "test") if args.test_probe else ("valid",)
        result = train(
            config,
            dataset,
            args.keep or scratch,
            progress=False,
            on_eval=survival_probe(dataset, horizon, args.n_trajs, splits),
        )
    report = {
        "scene": args.scene,
        "model": args.model,
        "variant": args.variant,
        "set": overrides,
        "config": config.to_dict(),
        "horizon": horizon,
        "train_wall_s": result.wall_s,
        "total_wall_s": time.perf_counter() - t0,
        "entries": result.eval_history,
    }
    print(
        f"{args.scene} {args.model} {args.variant} {overrides or 'preset recipe'}: {config.step_max} steps, "
        f"train {result.wall_s:.0f} s, horizon {horizon}"
    )
    print(
        "step  wall_s  train_s  val_MSE20  survived  diverged_step  horizon MSE / still"
        + ("  | test" if args.test_probe else "")
    )
    for e in result.eval_history:
        line = f"{e['step']:>5} {e['wall_s']:7.0f} {e['wall_s'] - e['eval_s']:8.0f}  {e['val_loss']:.3e}  "
        for prefix in ("", "test_") if args.test_probe else ("",):
            d = e[f"{prefix}diverged_step"]
            ratio = [
                "-" if m is None else f"{m / s:.2f}" for m, s in zip(e[f"{prefix}horizon_mse"], e[f"{prefix}still_mse"])
            ]
            line += f"{'| ' if prefix else ''}{sum(x is None for x in d)}/{len(d)} {d} {ratio}  "
        print(line)
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1, default=float) + "\n")
    return report


if __name__ == "__main__":
    main()
