"""`bench`: the command line of the Neural SPH benchmark suite."""

from __future__ import annotations

import argparse
import errno
import logging
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

from bench.scenes import BUILTIN_SCENES, DEFAULT_PRESET, PRESETS, SCENES, is_scene_file

DEFAULT_DATA_DIR = Path("datasets")
SPEC_HELP = "the experiment grid (default: experiments/benchmark.yaml)"


class CommandError(Exception):
    """A user-facing error: printed as one line, exit status 1."""


# the most relaxation loops per step `bench rollout` takes: the paper uses at most 5; a count far
# beyond that is a typo, and each loop costs one SPH step of the whole particle set
MAX_LOOPS = 1000


def _at_least(value, lowest, flag: str, what: str = "") -> None:
    """Refuse a numeric flag below `lowest` where the command starts, before any work."""
    if value is not None and not value >= lowest:  # `not >=`: NaN is refused too
        raise CommandError(f"{flag} {value}: give {flag} >= {lowest:g}{what}")


def _check_writable(path: str | Path, flag: str = "--out") -> None:
    """Refuse an output location that cannot be written, before any work (creates nothing)."""
    from bench.atomic import first_missing

    top = first_missing(path)
    existing = top.parent if top is not None else Path(path).absolute()
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        why = "is not a folder" if not existing.is_dir() else "is not writable"
        raise CommandError(f"{path}: cannot write here ({existing} {why}); pass {flag} a writable folder")


def _os_error(e: OSError) -> str:
    """One line for an operating-system error (no permission, disk full, ...) with the fix."""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        fix = "free disk space or pass --out a folder on a disk with room"
    elif e.errno in (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOTDIR, errno.EISDIR):
        fix = "pass --out a writable folder (and check the permissions of the inputs)"
    else:
        fix = "check the path and retry"
    what = f"{e.filename}: {e.strerror}" if e.filename and e.strerror else " ".join(str(e).split())
    return f"{what}; {fix}"


# ---- bench scenes ---------------------------------------------------------------------------
def cmd_scenes(args: argparse.Namespace) -> int:
    from bench.scenes import get_scene

    for path in args.files:
        if not is_scene_file(path):
            raise CommandError(f"{path}: not a scene file; give a path to a .yaml scene file")
        get_scene(path)  # checked and known from here on
    presets = [args.preset] if args.preset else list(PRESETS)
    w = max(7, *(len(s.name) for s in SCENES.values()))  # the name column: a scene file's may be longer
    c = max(4, *(len(s.case) for s in SCENES.values()))
    print(f"{'scene':{w}s} {'case':{c}s} dim  periodic     walls lid  force     free-surface")
    for s in SCENES.values():
        periodic = "".join("xyz"[i] if p else "-" for i, p in enumerate(s.periodic))
        print(
            f"{s.name:{w}s} {s.case:{c}s} {s.dim}D   {periodic:12s} {_yn(s.has_walls):5s} {_yn(s.has_moving_lid):4s} "
            f"{s.force or '-':9s} {_yn(s.free_surface)}"
        )
    print()
    print(
        f"{'scene':{w}s} preset  particles (fluid+walls)  dx        box                      R       dt        every  "
        "trajs  frames  skip  rollout"
    )
    for s in SCENES.values():
        for p in presets:
            if p not in s.presets:
                continue  # a scene file may give only some of the presets
            pr = s.preset(p)
            n = s.num_particles(p)
            parts = f"{n['dataset']} ({n['fluid']}+{n['walls_dataset']})"
            box = "x".join(f"{b:.4g}" for b in s.box(p))
            print(
                f"{s.name:{w}s} {p:7s} {parts:24s} {s.dx(p):<9.4g} {box:24s} {s.connectivity_radius(p):<7.3g} "
                f"{s.dt(p):<9.3g} {pr.write_every:<6d} {pr.n_trajectories:<6d} {pr.n_frames:<7d} "
                f"{pr.skip_first_n_frames:<5d} {pr.n_rollout_steps}"
            )
    regularised = [(s, p) for s in SCENES.values() for p in presets if p in s.presets and s.regularisation(p)]
    if regularised:
        print()
        print("made with a regularisation of the authors' SPH scheme (docs/scenes.md):")
        for s, p in regularised:
            print(f"  {s.name} {p}: " + ", ".join(f"{k} {v}" for k, v in s.regularisation(p).items()))
    return 0


def _yn(flag: bool) -> str:
    return "yes" if flag else "no"


# ---- bench datasets -------------------------------------------------------------------------
def cmd_datasets_list(args: argparse.Namespace) -> int:
    from bench.data.errors import DatasetError
    from bench.data.metadata import load_metadata

    root = Path(args.data_dir)
    if not root.is_dir():
        print(f"{root}: no datasets folder yet; generate with `bench datasets generate all` or pass --data-dir")
        return 0
    folders = sorted({p.parent for p in root.rglob("metadata.json") if not p.parent.name.startswith(".")})
    if not folders:
        print(f"{root}: no datasets (no folder with metadata.json)")
        return 0
    for folder in folders:
        try:
            m = load_metadata(folder)
            status = f"{m.get('case', '?')} {m['dim']}D N={m['num_particles_max']}"
        except DatasetError as e:
            status = f"INVALID ({e.problem})"
        print(f"{folder}  {status}")
    return 0


def cmd_datasets_verify(args: argparse.Namespace) -> int:
    from bench.data.verify import verify_dataset

    failed = 0
    for path in args.paths:
        report = verify_dataset(path, check_statistics=args.stats)
        print(report.text())
        failed += not report.ok
    return 1 if failed else 0


def cmd_datasets_generate(args: argparse.Namespace) -> int:
    _at_least(args.skin, 0.0, "--skin", " (in dx; 0 rebuilds the neighbour list every step)")
    import logging

    from bench.generate import GenerateOptions, generate_scene
    from bench.scenes import get_scene

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    names = list(BUILTIN_SCENES) if args.scene == "all" else [args.scene]
    scenes = [get_scene(n) for n in names]  # fail on a bad name before any work
    _check_writable(args.out)
    options = GenerateOptions(
        preset=args.preset,
        out=Path(args.out),
        seed=args.seed,
        float64=not args.float32,
        neighbor_skin=args.skin,
        progress=not args.no_progress,
    )
    for scene in scenes:
        t0 = time.time()
        folder = generate_scene(scene, options)
        print(f"{scene.name}: {folder} ({time.time() - t0:.1f} s)")
    return 0


def cmd_datasets_validate(args: argparse.Namespace) -> int:
    from bench.data.assemble import dataset_path
    from bench.scenes import get_scene
    from bench.validation import validate

    names = list(BUILTIN_SCENES) if args.scene == "all" else [args.scene]
    failed = 0
    for name in names:
        scene = get_scene(name)
        folder = Path(args.path) if args.path else dataset_path(args.data_dir, scene, args.preset)
        if not folder.is_dir():
            raise CommandError(
                f"{folder}: no dataset; generate it with `bench datasets generate {name} --preset {args.preset}`"
            )
        result = validate(folder, args.preset, report_dir=Path(args.reports) / "validation" / args.preset)
        print(result.text())
        failed += not result.passed
    return 1 if failed else 0


# ---- bench train ----------------------------------------------------------------------------
# settings with a flag of their own
OWN_FLAG = {"model": "--model", "variant": "--variant", "seed": "--seed"}


def _train_settings(items: list[str]) -> dict[str, Any]:
    """--set KEY=VALUE ... -> {key: value}; a value is read as JSON where it is JSON (numbers,
    true/false, lists), else kept as a string. Keys are TrainConfig's fields."""
    import dataclasses
    import json

    from bench.train.config import TrainConfig

    known = {f.name for f in dataclasses.fields(TrainConfig)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise CommandError(f"--set {item!r}: give KEY=VALUE, e.g. --set lr_start=1e-3")
        if key in OWN_FLAG:
            raise CommandError(f"--set {item}: {key} has its own flag; give {OWN_FLAG[key]} instead")
        if key not in known:
            raise CommandError(f"--set {item}: no training setting {key!r}; known settings: {', '.join(sorted(known))}")
        if key in out:
            raise CommandError(f"--set {key} given twice; give each setting once")
        try:
            out[key] = json.loads(raw)
        except ValueError:
            out[key] = raw
    return out


def train_run_name(scene: str, model: str, variant: str, seed: int | None, settings: dict[str, Any]) -> str:
    """SCENE_MODEL_VARIANT, then _s{seed} for a seed other than 0 and _set-{hash} for --set
    settings, so runs of other settings never resume from each other's checkpoints."""
    import hashlib
    import json

    from bench.models.registry import model_slug

    name = f"{scene}_{model_slug(model)}_{variant}" + (f"_s{seed}" if seed else "")
    if settings:
        name += "_set-" + hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:8]
    return name


def cmd_train(args: argparse.Namespace) -> int:
    _at_least(args.steps, 1, "--steps", " (training steps)")
    import logging

    from bench.data.assemble import dataset_path
    from bench.models.registry import ModelNameError, resolve_model
    from bench.scenes import get_scene
    from bench.train.loop import train
    from bench.train.recipes import train_config

    scene = get_scene(args.scene)
    try:
        resolve_model(args.model)  # a researcher's model is imported now: a wrong name stops here
    except ModelNameError as e:
        raise CommandError(f"--model {args.model}: {e}") from None
    if args.variant == "g" and not scene.has_external_force:
        forced = ", ".join(s.name for s in SCENES.values() if s.has_external_force)
        raise CommandError(
            f"{scene.name} has no external force, so it has no _g variant; the _g variant exists for {forced}"
        )
    folder = Path(args.path) if args.path else dataset_path(args.data_dir, scene, args.preset)
    if not folder.is_dir():
        raise CommandError(
            f"{folder}: no dataset; generate it with `bench datasets generate {args.scene} --preset {args.preset}`"
        )
    from bench.data.metadata import load_metadata
    from bench.scenes import scene_from_metadata

    found = scene_from_metadata(load_metadata(folder))
    if found is not None and found.name != scene.name:
        raise CommandError(
            f"{folder}: a {found.name} dataset, not {scene.name}; train `bench train {found.name}` on it, or pass "
            f"--path a {scene.name} dataset"
        )
    settings = _train_settings(args.set)
    overrides = {"variant": args.variant, "steps": args.steps, **settings}
    if args.seed is not None:
        _at_least(args.seed, 0, "--seed")
        overrides["seed"] = args.seed
    try:
        config = train_config(args.preset, args.model, scene.name, **overrides)
    except (ValueError, TypeError) as e:
        if not settings:
            raise
        given = " ".join(f"--set {k}={v}" for k, v in (item.partition("=")[::2] for item in args.set))
        raise CommandError(f"{given}: {' '.join(str(e).split())}") from None
    out = Path(args.out) / args.preset / train_run_name(scene.name, args.model, args.variant, args.seed, settings)
    _check_writable(out)
    latest = out / "latest"
    if args.restart and out.is_dir():
        import shutil

        from bench.train.loop import TRAIN_LOG

        stray = [p.name for p in out.iterdir() if p.name not in ("latest", "best", "config.json", TRAIN_LOG)]
        if stray:
            raise CommandError(
                f"{out}: holds {', '.join(sorted(stray))} besides a run's checkpoints; remove it by hand"
            )
        shutil.rmtree(out)
        print(f"restarting: removed {out}")
    resume = latest if (latest / "checkpoint.msgpack").is_file() else None
    logging.basicConfig(level=logging.WARNING)
    if resume is not None:
        print(f"resuming from {resume}")
    result = train(config, folder, out, resume_from=resume, progress=not args.no_progress)
    if result.best_step >= 0:
        val = (
            f"best val/loss (MSE over {config.eval_rollout_steps} rollout steps) {result.best_val_loss:.4g} at "
            f"step {result.best_step}"
        )
    else:
        val = f"not evaluated yet (validation every {config.eval_every} steps)"
    print(
        f"{scene.name} {args.model} {args.variant} [{args.preset}]: step {result.step}, {val}, "
        f"{result.wall_s:.0f} s; checkpoints in {out}"
    )
    return 0


# ---- bench rollout / render -------------------------------------------------------------------
def rollout_folder_name(checkpoint: Path, dataset: Path, args: argparse.Namespace, relax, n_steps: int) -> str:
    """`best_test_l3_a0.03_100steps-1a2b3c4d`: readable, and unique for everything that changes the
    rollout (the checkpoint's and the dataset's paths, trajectories, stride, wall order, positions
    kept), so two rollouts never write one folder."""
    import hashlib
    import json

    identity = {
        "checkpoint": str(Path(checkpoint).resolve()),
        "dataset": str(Path(dataset).resolve()),
        "n_trajs": args.n_trajs,
        "stride": args.stride,
        "walls_first": not args.reference_order,
        "positions": not args.no_positions,
    }
    tag = hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:8]
    return f"{Path(checkpoint).name}_{args.split}_{relax.label()}_{n_steps}steps-{tag}"


def cmd_rollout(args: argparse.Namespace) -> int:
    import logging

    from bench.case.simulator import load_simulator
    from bench.evaluate import evaluate_split, write_evaluation
    from bench.metrics.aggregate import first_diverged_step
    from bench.metrics.rollout_metrics import MetricConfig
    from bench.relax import RelaxParams

    logging.basicConfig(level=logging.WARNING)
    _at_least(args.steps, 1, "--steps", " (rollout steps)")
    _at_least(args.n_trajs, 1, "--n-trajs", " (evaluation chunks; leave it out for all)")
    _at_least(args.stride, 1, "--stride")
    if args.loops > MAX_LOOPS:
        raise CommandError(f"--loops {args.loops}: give at most {MAX_LOOPS} loops per step (the paper uses 1-5)")
    if args.no_momentum and args.loops == 0:
        raise CommandError("--no-momentum needs a relaxation: give --loops >= 1 and --alpha")
    if args.momentum is not None:
        if args.no_momentum:
            raise CommandError("give --no-momentum or --momentum F, not both (--no-momentum is --momentum 0)")
        if not 0 <= args.momentum <= 1:
            raise CommandError(f"--momentum {args.momentum:g}: give a fraction in [0, 1] (1: the authors')")
        if args.loops == 0:
            raise CommandError("--momentum needs a relaxation: give --loops >= 1 and --alpha")
    if args.complete_walls and args.loops == 0:
        raise CommandError("--complete-walls needs a relaxation: give --loops >= 1 and --alpha")
    relax = RelaxParams(
        loops=args.loops,
        alpha=args.alpha,
        beta=args.beta,
        momentum=args.momentum if args.momentum is not None else not args.no_momentum,
        complete_walls=args.complete_walls,
    )
    _check_writable(args.out)
    sim, case = load_simulator(args.checkpoint, args.dataset)
    n_steps = args.steps
    if n_steps is None:  # the dataset's preset horizon (a foreign dataset: 20, LagrangeBench's validation)
        preset = case.metadata.get("bench", {}).get("preset")
        n_steps = case.scene.preset(preset).n_rollout_steps if case.scene and preset else 20
    checkpoint = Path(args.checkpoint).resolve()
    run_name = checkpoint.parent.name
    out = Path(args.out) / run_name / rollout_folder_name(checkpoint, case.dataset_dir, args, relax, n_steps)
    show = (lambda msg: print(f"  {msg}", flush=True)) if not args.no_progress else None
    ev = evaluate_split(
        sim,
        case.dataset_dir,
        args.split,
        relax,
        n_steps,
        -1 if args.n_trajs is None else args.n_trajs,
        MetricConfig(stride=args.stride),
        walls_first=not args.reference_order,
        keep_positions=not args.no_positions,
        progress=show,
    )
    ev.info.update(
        {
            "checkpoint": str(checkpoint),
            "dataset": str(case.dataset_dir),
            "model": case.config.model,
            "variant": case.config.variant,
            "walls_first": not args.reference_order,
        }
    )
    write_evaluation(ev, out)
    summary = ev.summary()
    m = summary["metrics"]
    div = m["diverged"]
    cells = [
        f"{k} {m[k]['mean']:.4g}" for k in ("mse", "sinkhorn", "ekin", "rho_mae", "dirichlet", "chamfer") if k in m
    ]
    flag = (
        f"; DIVERGED {div['count']}/{div['n_trajectories']} (first at step {first_diverged_step(div)})"
        if div["count"]
        else ""
    )
    t = summary["timing"]
    print(
        f"{run_name} {args.split} {relax.label()} {n_steps} steps x {len(ev.trajectories)} trajectories: "
        + ", ".join(cells)
        + flag
    )
    relax_time = f"relaxation {1e3 * t['relax_s_per_step_median']:.2f} ms" if relax.loops else "no relaxation"
    print(
        f"  per step (median after compilation): model {1e3 * t['model_s_per_step_median']:.2f} ms, {relax_time}; "
        f"wrote {out}"
    )
    return 0


def _int_list(text: str, flag: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",")]
    except ValueError:
        raise CommandError(
            f"{flag} {text}: not a comma-separated list of whole numbers, e.g. {flag} 1,50,100"
        ) from None


def cmd_render(args: argparse.Namespace) -> int:
    from bench.render import render_density
    from bench.rollout_folder import RolloutFolder

    rollout = RolloutFolder.open(args.rollout)
    folder, summary, meta = rollout.path, rollout.summary, rollout.metadata
    traj = rollout.trajectory(args.trajectory)
    n = len(traj)
    steps = _int_list(args.steps, "--steps") if args.steps else sorted({1, (n + 1) // 2, n})
    bad = [s for s in steps if not 1 <= s <= n]
    if bad:
        raise CommandError(f"--steps {','.join(map(str, bad))}: the rollout has steps 1..{n}; pass steps in 1..{n}")
    out = Path(args.out) if args.out else folder / f"density_traj{args.trajectory}.png"
    name = Path(summary["checkpoint"]).parent.name if summary.get("checkpoint") else folder.name
    render_density(
        [traj[s - 1] for s in steps],
        [rollout.step_label(args.trajectory, s - 1) for s in steps],
        meta,
        out,
        suptitle=f"{name} {summary.get('relax_label', '')}",
    )
    print(f"wrote {out}")
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    from bench.animate import animate
    from bench.rollout_folder import RolloutFolder

    folders = [RolloutFolder.open(p) for p in args.rollouts]
    out = Path(args.out) if args.out else folders[0].path / f"animation_traj{args.trajectory}.mp4"
    if out.is_dir():
        raise CommandError(f"{out}: is a folder; pass --out a file name ending in .mp4 or .gif")
    _check_writable(out.parent if out.exists() else out)  # an existing video is replaced
    result = animate(
        folders, args.trajectory, out, color=args.color, fps=args.fps, every=args.every, progress=not args.no_progress
    )
    if result.note:
        print(result.note)
    print(
        f"wrote {result.path}: {result.n_frames} frames, {result.duration_s:.3g} s at {result.fps:g} fps, "
        f"{result.size_bytes / 1e6:.2f} MB ({result.format.upper()})"
    )
    return 0


def cmd_export_vtk(args: argparse.Namespace) -> int:
    from bench.export_vtk import detect_input, export_dataset, export_rollout
    from bench.rollout_folder import RolloutFolder

    kind = detect_input(args.input)
    if kind == "rollout":
        rollout = RolloutFolder.open(args.input)
        if args.split is not None and args.split != rollout.split:
            raise CommandError(
                f"--split {args.split}: {args.input} is a rollout of the {rollout.split} split; "
                "--split chooses the split of a dataset folder"
            )
        rollout.check_trajectory(args.trajectory)
        out = Path(args.out) if args.out else rollout.path / f"vtk_traj{args.trajectory}"
        _check_writable(out)
        written = export_rollout(rollout, args.trajectory, out, args.every, progress=not args.no_progress)
    else:
        split = args.split or "test"
        out = Path(args.out) if args.out else Path(args.input) / f"vtk_{split}_traj{args.trajectory}"
        _check_writable(out)
        written = export_dataset(args.input, split, args.trajectory, out, args.every, progress=not args.no_progress)
    n_files = sum(1 for p in out.iterdir() if p.suffix == ".vtu")
    print(f"wrote {out}: {n_files} .vtu files; open {', '.join(p.name for p in written)} in ParaView")
    return 0


def cmd_export_mlflow(args: argparse.Namespace) -> int:
    from bench.export_mlflow import default_tracking_uri, export, require_mlflow
    from bench.results import ResultsError

    require_mlflow()  # before reading anything: the one line that says how to install it
    uri = args.tracking_uri or default_tracking_uri(args.reports, args.preset)
    try:
        counts = export(args.preset, uri, args.reports, args.runs_dir)
    except ResultsError as e:
        raise CommandError(f"{e}, or pass --reports the folder that holds {args.preset}/results.json") from None
    print(f"{uri}: {counts.text()}")
    print(f"view them with `mlflow ui --backend-store-uri {uri}`")
    return 0


def cmd_models_import(args: argparse.Namespace) -> int:
    from bench.data.metadata import load_metadata
    from bench.scenes import scene_from_metadata
    from bench.train.import_lagrangebench import check_imported, import_checkpoint

    dataset = Path(args.dataset)
    if not (dataset / "metadata.json").is_file():
        raise CommandError(
            f"--dataset {dataset}: no metadata.json; pass the LagrangeBench-format dataset folder the model is for"
        )
    scene = scene_from_metadata(load_metadata(dataset))
    name = f"{scene.name if scene else dataset.name}_{Path(args.checkpoint).resolve().name}_lagrangebench"
    out = Path(args.out) / name
    _check_writable(out)
    best = import_checkpoint(args.checkpoint, dataset, out, args.variant)
    check = check_imported(best, dataset)
    if not check["finite"]:
        raise CommandError(
            f"{best}: the imported model's first step on {dataset} is not finite; the checkpoint does not fit "
            "this dataset"
        )
    print(
        f"imported {args.checkpoint} -> {best} (one validation step: MSE {check['one_step_mse']:.3g}); "
        f"roll it out with `bench rollout {best}`"
    )
    return 0


# ---- bench run all / plan / runs / table / plot ------------------------------------------------
def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _executor(args: argparse.Namespace):
    from bench.harness.executors import make_executor
    from bench.harness.spec import load_benchmark_spec

    workers = args.workers
    if workers is None:
        try:
            workers = load_benchmark_spec(args.preset, args.spec).workers if args.executor == "local" else 1
        except ValueError as e:
            raise CommandError(str(e)) from None
    return make_executor(args.executor, workers, args.scheduler)


def cmd_run(args: argparse.Namespace) -> int:
    import logging

    from bench.harness.pipeline import StageFailed
    from bench.reports.chain import run_all

    if args.target != "all":
        raise CommandError(f"unknown run target {args.target!r}; the only target is `all`")
    logging.basicConfig(level=logging.WARNING)
    t0 = time.time()
    print(f"bench run all --preset {args.preset}", flush=True)
    tracking = None
    if args.mlflow is not None:
        from bench.export_mlflow import ChainLogger, default_tracking_uri

        uri = args.mlflow or default_tracking_uri(args.reports, args.preset)
        tracking = ChainLogger(uri, args.preset, args.runs_dir, echo=lambda m: print(m, flush=True))
    executor = _executor(args)
    signal.signal(signal.SIGTERM, _interrupt)  # `kill PID` stops the pool's workers as Ctrl-C does
    try:
        results = run_all(
            args.preset,
            args.runs_dir,
            args.data_dir,
            args.reports,
            executor,
            scenes=args.scenes.split(",") if args.scenes else None,
            echo=lambda m: print(m, flush=True),
            spec_path=args.spec,
            pretrained=args.pretrained,
            animations=not args.no_animations,
            on_run=tracking,
        )
    except StageFailed as e:
        executor.close()
        raise CommandError(str(e)) from None
    except BaseException:  # interrupted (Ctrl-C, SIGTERM) or a bug: stop the workers too
        executor.close(abort=True)
        raise
    executor.close()
    if tracking is not None:
        _export_chain(results, tracking.uri, args)
    from bench.reports.stage_times import stage_times_text

    print(f"done in {(time.time() - t0) / 60:.1f} min ({stage_times_text(results)})")
    print(
        f"tables and figures: {Path(args.reports) / args.preset}/ (tables.md, table1..4, paper_vs_ours, figures/); "
        f"runs: {Path(args.runs_dir) / 'store'}/"
    )
    if results["failures"]:
        print(f"{len(results['failures'])} run(s) failed; see `bench runs --status failed --runs-dir {args.runs_dir}`")
        return 1
    return 0


def _export_chain(results: dict[str, Any], uri: str, args: argparse.Namespace) -> None:
    """The chain's runs in MLflow once its report is written: adds the run pages, the tuning steps
    and the rows that share a run to what was logged as the runs finished."""
    from bench.export_mlflow import export

    try:
        counts = export(results, uri, args.reports, args.runs_dir)
    except ValueError as e:
        raise CommandError(f"{e} (the chain itself is done; `bench export mlflow` logs it again)") from None
    print(f"mlflow: {uri}: {counts.text()}; view with `mlflow ui --backend-store-uri {uri}`", flush=True)


def cmd_stability(args: argparse.Namespace) -> int:
    import logging

    from bench.stability.report import run_stability

    logging.basicConfig(level=logging.WARNING)
    scenes = None if args.scene == "all" else args.scene.split(",")
    written = run_stability(
        args.preset,
        scenes,
        runs_dir=args.runs_dir,
        data_dir=args.data_dir,
        reports_dir=args.reports,
        echo=lambda m: print(m, flush=True),
    )
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _relax_settings(text: str) -> list:
    """--settings "3:0.03,1:0.005:0.2,3:0.03:nm,3:0.03:m0.5,3:0.03:cw" -> RelaxParams(loops, alpha[, beta])
    each, trailing flags ":nm" for the relaxation without momentum, ":mF" for the fraction F of the
    displacement carried into velocity and ":cw" for the tank's walls completed (in any order); 0
    loops: none."""
    from bench.relax import RelaxParams

    out = []
    for item in text.split(","):
        parts = item.strip().split(":")
        flags, momentum = set(), True
        while len(parts) > 2 and (parts[-1] in ("nm", "cw") or parts[-1][:1] == "m"):
            flag = parts.pop()
            kind = "cw" if flag == "cw" else "m"
            if kind in flags:
                momentum = -1.0  # a flag given twice, or both :nm and :mF: refused below
            elif flag == "nm":
                momentum = False
            elif kind == "m":
                try:
                    momentum = float(flag[1:])
                except ValueError:
                    momentum = -1.0
            flags.add(kind)
        complete_walls = "cw" in flags
        try:
            if len(parts) not in (2, 3) or not 0 <= float(momentum) <= 1:
                raise ValueError
            loops, alpha, beta = int(parts[0]), float(parts[1]), float(parts[2]) if len(parts) == 3 else 0.0
            if not (0 <= loops <= MAX_LOOPS and alpha >= 0 and beta >= 0) or (loops == 0 and flags):
                raise ValueError
        except ValueError:
            raise CommandError(
                f"--settings {item!r}: give loops:alpha or loops:alpha:beta (loops 0-{MAX_LOOPS}, alpha, beta >= 0), "
                "with :nm at the end for the relaxation without momentum, :mF for the fraction F in [0, 1] of the "
                "displacement carried into velocity (one of the two) and :cw for the tank's walls completed, "
                "comma-separated, e.g. 3:0.03,3:0.03:nm,3:0.03:m0.5,3:0.03:cw"
            ) from None
        out.append(RelaxParams(loops, alpha, beta, momentum, complete_walls) if loops else RelaxParams())
    return out


def cmd_truth_relaxation(args: argparse.Namespace) -> int:
    settings = _relax_settings(args.settings)
    _at_least(args.n_trajs, 1, "--n-trajs")
    if args.steps is not None:
        _at_least(args.steps, 1, "--steps")
    if args.out:
        _check_writable(args.out)
    import jax

    jax.config.update("jax_enable_x64", True)  # the oracle reproduces the truth to round-off in float64
    from bench.stability.truth_relaxation import markdown, truth_under_relaxation

    rows = truth_under_relaxation(args.dataset, settings, args.split, args.n_trajs, args.steps)
    text = markdown(rows, args.dataset)
    print(text)
    if args.out:
        from bench.atomic import atomic_file

        with atomic_file(Path(args.out)) as tmp:
            tmp.write_text(text)
        print(f"wrote {args.out}")
    return 0


def cmd_plan(args: argparse.Namespace) -> int:
    from bench.harness.plan import plan
    from bench.harness.spec import load_benchmark_spec

    spec = load_benchmark_spec(
        args.preset, args.spec, scenes=args.scenes.split(",") if args.scenes else None, pretrained=args.pretrained
    )
    entries = plan(spec, args.runs_dir, args.data_dir)
    print(
        f"plan for preset {spec.preset}: scenes {', '.join(spec.scenes)}; models {', '.join(spec.models)} "
        f"(tuned on {', '.join(spec.tune_models)}); alpha grid {list(spec.alpha_grid)}, loops grid "
        f"{list(spec.loops_grid)}, beta grid {list(spec.beta_grid)}"
    )
    total, todo = 0.0, 0.0
    for e in entries:
        total += e["est_s"]
        if e["status"] != "done":
            todo += e["est_s"]
        print(f"  {e['stage']:18s} {e['status']:12s} {_duration(e['est_s']):>9s}  {e['run']}")
    counts = {}
    for e in entries:
        counts[e["stage"]] = counts.get(e["stage"], 0) + 1
    print(
        f"{len(entries)} entries ({', '.join(f'{k}: {v}' for k, v in counts.items())}); estimated "
        f"{_duration(total)} in all, {_duration(todo)} still to run (rough, from the throughputs of a small CPU "
        "machine)"
    )
    from bench.harness.plan import stage_kind

    scaled = {}
    for e in entries:
        if "scaled_by" in e:
            scaled.setdefault(stage_kind(e["stage"]), e["scaled_by"])
    if scaled:
        print(
            "(runs still to do scaled by this store's finished runs of the same kind, measured / estimated: "
            + ", ".join(f"{k} {f:.2f}x" for k, f in scaled.items())
            + ")"
        )
    if spec.workers > 1:
        # cost.py's constants are fitted to run walls inside the pool, so the pool's stages end after about
        # the sum over their runs divided by the workers
        print(
            f"(each estimate is a run's wall inside the pool of {spec.workers} workers that preset {spec.preset} "
            f"runs: the chain takes about the sum / {spec.workers}, {_duration(todo / spec.workers)} still to run, "
            "plus the report)"
        )
    return 0


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} d"


RUN_STATUSES = ["done", "failed", "running"]


def cmd_runs(args: argparse.Namespace) -> int:
    import json

    from bench.harness.store import RunStore

    store = RunStore(getattr(args, "runs_dir", "runs"))
    status = getattr(args, "status", None)
    if args.runs_command == "show":
        matches = [r for r in store.records() if r.key.startswith(args.key)]
        if not matches:
            raise CommandError(f"no run key starts with {args.key!r} in {store.store}; `bench runs` lists the keys")
        if len(matches) > 1:
            raise CommandError(f"{len(matches)} runs match {args.key!r} in {store.store}; give more of the key")
        r = matches[0]
        print(
            json.dumps(
                {
                    "key": r.key,
                    "kind": r.kind,
                    "status": r.status,
                    "config": r.config,
                    "result": r.result,
                    "error": r.error,
                    "wall_s": r.wall_s,
                    "folder": str(r.folder),
                },
                indent=2,
                default=str,
            )
        )
        return 0
    rows = [r for r in store.records() if status is None or r.status == status]
    if not rows:
        print(f"no runs{' with status ' + status if status else ''} in {store.store}")
        return 0
    print(f"{'key':16s}  {'kind':13s}  {'status':7s}  {'wall':>8s}  what")
    for r in rows:
        c = r.config
        what = " ".join(str(c.get(k)) for k in ("scene", "model", "variant", "split") if c.get(k))
        if "relax" in c:
            what += f" loops={c['relax']['loops']} alpha={c['relax']['alpha']:g} beta={c['relax']['beta']:g}"
        err = f"  [{r.error.splitlines()[0]}]" if r.error else ""
        print(f"{r.key:16s}  {r.kind:13s}  {r.status:7s}  {_duration(r.wall_s) if r.wall_s else '':>8s}  {what}{err}")
    return 0


def _results(args: argparse.Namespace) -> dict:
    from bench.results import load_results

    return load_results(args.preset, args.reports)  # a ResultsError names the file and the fix


def cmd_table(args: argparse.Namespace) -> int:
    from bench.reports.tables import write_all_tables

    results = _results(args)
    written = write_all_tables(results, Path(args.reports) / args.preset, args.which)
    if not written:
        have = ", ".join(results.get("models") or []) or "none"
        raise CommandError(
            f"{Path(args.reports) / args.preset / 'results.json'}: no Table {args.which} in these results (models: "
            f"{have}); Table 2 needs SEGNN in `models:` of experiments/benchmark.yaml and a `bench run all` with it"
        )
    for p in written:
        if p.suffix == ".md" and p.name != "tables.md":
            print(p.read_text())
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from bench.harness.store import RunStore
    from bench.reports.plots import write_all_plots

    written = write_all_plots(_results(args), RunStore(args.runs_dir), Path(args.reports) / args.preset)
    print(f"wrote {len(written)} figures to {Path(args.reports) / args.preset / 'figures'}/")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from bench.harness.store import RunStore
    from bench.reports.html_report import write_report
    from bench.reports.plots import write_all_plots
    from bench.reports.tables import write_all_tables

    results = _results(args)
    folder = Path(args.reports) / args.preset
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CommandError(f"{folder}: not writable; pass --reports a writable folder holding PRESET/results.json")
    runs = Path(args.runs_dir or results.get("runs_dir") or "runs")
    if not (runs / "store").is_dir():
        raise CommandError(
            f"{runs}: no run store; pass --runs-dir the folder `bench run all --preset {args.preset}` wrote"
        )
    store = RunStore(runs)
    if "common_windows" not in results:  # results.json of an earlier bench: computed from the store
        from bench.reports.common_window import common_window_ratios

        results["common_windows"] = common_window_ratios(results, runs)
    tables = write_all_tables(results, folder)
    figures = write_all_plots(results, store, folder)
    show = (lambda m: print(f"  {m}", flush=True)) if not args.no_progress else None
    pages = write_report(results, store, folder, progress=show, animations=not args.no_animations)
    print(f"wrote {pages[0]} ({len(pages) - 1} run pages, {len(figures)} figures, {len(tables)} table files)")
    return 0


# ---- parser ---------------------------------------------------------------------------------
def _add_dataset_location(p: argparse.ArgumentParser) -> None:
    """--preset / --data-dir / --path: where a command finds a scene's dataset."""
    p.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help=f"scale (default: {DEFAULT_PRESET})")
    p.add_argument("--data-dir", default=str(DEFAULT_DATA_DIR), help="root of the datasets (default: datasets/)")
    p.add_argument("--path", help="a dataset folder instead of DATA_DIR/PRESET/NAME, e.g. a real LagrangeBench one")


def _add_frame_options(p: argparse.ArgumentParser, every_help: str, out_help: str) -> None:
    """--trajectory / --every / --out / --no-progress of the commands that go through a rollout's frames."""
    p.add_argument("--trajectory", type=int, default=0, help="which trajectory (default 0)")
    p.add_argument("--every", type=int, default=1, help=f"{every_help} (default 1)")
    p.add_argument("--out", help=out_help)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bench",
        description="Neural SPH benchmark suite: SPH ground truth, GNS/SEGNN, SPH relaxation, metrics, tables.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("scenes", help="list the seven scenes (and scene files), what each needs, and their presets")
    p.add_argument("files", nargs="*", metavar="FILE", help="scene files to check and show beside the built-in seven")
    p.add_argument("--preset", choices=PRESETS, help="show only this preset")
    p.set_defaults(func=cmd_scenes, computes=False)

    p = sub.add_parser("datasets", help="list, verify, generate and validate LagrangeBench-format datasets")
    dsub = p.add_subparsers(dest="datasets_command", metavar="ACTION")
    dsub.required = True
    q = dsub.add_parser("list", help="list dataset folders under --data-dir")
    q.add_argument("--data-dir", default=str(DEFAULT_DATA_DIR), help="where datasets live (default: datasets/)")
    q.set_defaults(func=cmd_datasets_list, computes=False)
    q = dsub.add_parser("verify", help="check dataset folders: layout, dtypes, metadata, finite values, bounds")
    q.add_argument("paths", nargs="+", help="dataset folder(s) holding metadata.json and {train,valid,test}.h5")
    q.add_argument("--stats", action="store_true", help="also recompute vel/acc statistics and compare with metadata")
    q.set_defaults(func=cmd_datasets_verify)
    q = dsub.add_parser("generate", help="simulate the SPH ground truth of a scene (resumable) and write its dataset")
    q.add_argument("scene", help=f"a scene ({', '.join(SCENES)}), a scene file (.yaml) or all")
    q.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help=f"scale (default: {DEFAULT_PRESET})")
    q.add_argument(
        "--out",
        default=str(DEFAULT_DATA_DIR),
        help="root folder; the dataset goes to OUT/PRESET/NAME (default: datasets/)",
    )
    q.add_argument("--seed", type=int, default=0, help="first seed (runs use seed, seed+1, ...; RPF/LDC use 123+seed)")
    q.add_argument("--float32", action="store_true", help="simulate in float32 (default float64, as jax-sph)")
    q.add_argument(
        "--skin",
        type=float,
        default=0.5,
        help="neighbour-list skin in dx (default 0.5; 0 rebuilds every step as jax-sph)",
    )
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_datasets_generate)
    q = dsub.add_parser("validate", help="check a generated dataset against its physical reference; writes a figure")
    q.add_argument("scene", help=f"a scene ({', '.join(SCENES)}), a scene file (.yaml) or all")
    _add_dataset_location(q)
    q.add_argument(
        "--reports", default="reports", help="where figures go: REPORTS/validation/PRESET/ (default: reports/)"
    )
    q.set_defaults(func=cmd_datasets_validate)

    p = sub.add_parser(
        "train", help="train GNS or SEGNN on a scene's dataset (baseline | g); resumes from the last checkpoint"
    )
    p.add_argument("scene", help=f"a scene ({', '.join(SCENES)}) or a scene file (.yaml)")
    p.add_argument(
        "--model",
        default="gns",
        help="the learned simulator: gns (default), segnn, or your own as package.module:factory (docs/manual.md)",
    )
    p.add_argument(
        "--variant", choices=["baseline", "g"], default="baseline", help="g: external force removed from the target"
    )
    _add_dataset_location(p)
    p.add_argument(
        "--out", default="runs/train", help="checkpoints go to OUT/PRESET/SCENE_MODEL_VARIANT (default: runs/train)"
    )
    p.add_argument("--steps", type=int, help="override the preset's number of training steps")
    p.add_argument(
        "--seed", type=int, help="training seed (default 0); a seed other than 0 adds _sSEED to the run folder"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one training setting of experiments/train.yaml (repeatable), e.g. --set lr_start=1e-3 "
        "--set latent_size=32; recorded in the checkpoint, and the run folder gets _set-HASH",
    )
    p.add_argument(
        "--restart",
        action="store_true",
        help="start from step 0: remove this run's checkpoints (latest/, best/) instead of resuming from them",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "rollout", help="roll a trained model out on a split, with or without relaxation; metrics, timings, positions"
    )
    p.add_argument("checkpoint", help="a checkpoint folder (runs/train/PRESET/RUN/best or .../latest)")
    p.add_argument("--dataset", help="dataset folder (default: the one the checkpoint was trained on)")
    p.add_argument("--split", choices=["valid", "test"], default="test", help="which split (default test)")
    p.add_argument("--loops", type=int, default=0, help="relaxation loops (default 0: no relaxation)")
    p.add_argument("--alpha", type=float, default=0.0, help="relaxation step size alpha (in dx units)")
    p.add_argument("--beta", type=float, default=0.0, help="viscous weight beta (0: pressure only)")
    p.add_argument(
        "--no-momentum",
        action="store_true",
        help="relax without momentum: the displacement moves the input window and does not become velocity",
    )
    p.add_argument(
        "--momentum",
        type=float,
        metavar="F",
        help="the fraction F in [0, 1] of the relaxation's displacement that becomes velocity (default 1, the "
        "authors'; 0 is --no-momentum): the input window moves by the rest",
    )
    p.add_argument(
        "--complete-walls",
        action="store_true",
        help="relax against the tank's walls rebuilt to the solver's layers (the dataset stores one)",
    )
    p.add_argument("--steps", type=int, help="rollout steps (default: the preset's horizon, e.g. 400 at paper scale)")
    p.add_argument("--n-trajs", type=int, help="number of evaluation chunks, >= 1 (default all)")
    p.add_argument("--stride", type=int, default=10, help="stride of Sinkhorn, E_kin, rho-MAE, Dirichlet (default 10)")
    p.add_argument(
        "--reference-order", action="store_true", help="set walls to the truth after relaxing (the authors' order)"
    )
    p.add_argument(
        "--out", default="runs/rollout", help="results go to OUT/RUN/SPLIT_RELAX_STEPS (default runs/rollout)"
    )
    p.add_argument("--no-positions", action="store_true", help="do not store the predicted positions")
    p.add_argument("--no-progress", action="store_true", help="no per-trajectory progress lines")
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("render", help="density snapshots (rho/rho_ref, 0.98-1.02 band marked) of a stored rollout")
    p.add_argument("rollout", help="a folder written by `bench rollout`")
    p.add_argument("--trajectory", type=int, default=0, help="which trajectory (default 0)")
    p.add_argument("--steps", help="comma-separated rollout steps 1..n to show (default first, middle, last)")
    p.add_argument("--out", help="PNG path (default ROLLOUT/density_trajK.png)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("animate", help="MP4 of the ground truth beside stored rollouts (density or speed colouring)")
    p.add_argument(
        "rollouts",
        nargs="+",
        metavar="ROLLOUT",
        help="folder(s) written by `bench rollout` or `bench run all`, "
        "of one dataset, split and number of steps (e.g. the unrelaxed and the relaxed rollout of a model)",
    )
    p.add_argument("--color", choices=["density", "speed"], default="density", help="rho/rho_ref (default) or |v|")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    _add_frame_options(
        p, "one frame every N rollout steps", "an .mp4 (or .gif) path (default FIRST_ROLLOUT/animation_trajK.mp4)"
    )
    p.set_defaults(func=cmd_animate)

    p = sub.add_parser(
        "export", help="export for other tools (vtk: a trajectory as a ParaView time series; mlflow: a chain's runs)"
    )
    esub = p.add_subparsers(dest="export_command", metavar="FORMAT")
    esub.required = True
    q = esub.add_parser("vtk", help="one .vtu file per frame and a .pvd time series (velocity, density, particle_type)")
    q.add_argument(
        "input", metavar="ROLLOUT_OR_DATASET", help="a rollout folder (model and truth series) or a dataset folder"
    )
    q.add_argument("--split", choices=["train", "valid", "test"], help="a dataset folder's split (default test)")
    _add_frame_options(
        q, "one file every N frames", "output folder (default ROLLOUT/vtk_trajK/ or DATASET/vtk_SPLIT_trajK/)"
    )
    q.set_defaults(func=cmd_export_vtk)
    q = esub.add_parser(
        "mlflow", help="the trainings, tuning runs and test runs of a `bench run all` as MLflow runs (bench[mlflow])"
    )
    q.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help=f"scale (default: {DEFAULT_PRESET})")
    q.add_argument("--reports", default="reports", help="reads REPORTS/PRESET/results.json (default: reports/)")
    q.add_argument("--runs-dir", help="the run store (default: the one results.json names)")
    q.add_argument(
        "--tracking-uri",
        help="an MLflow tracking URI (default: sqlite:///REPORTS/PRESET/mlflow.db, artifacts beside it)",
    )
    q.set_defaults(func=cmd_export_mlflow, computes=False)

    p = sub.add_parser("models", help="bring trained models from elsewhere into bench")
    msub = p.add_subparsers(dest="models_command", metavar="ACTION")
    msub.required = True
    q = msub.add_parser("import", help="import a LagrangeBench 0.2.0 GNS/SEGNN checkpoint as a bench checkpoint")
    q.add_argument("format", choices=["lagrangebench"], help="the checkpoint's format")
    q.add_argument("checkpoint", help="a LagrangeBench checkpoint folder (the run folder or its best/)")
    q.add_argument("--dataset", required=True, help="the LagrangeBench-format dataset folder it is evaluated on")
    q.add_argument(
        "--variant",
        choices=["baseline", "g"],
        default="baseline",
        help="baseline (LagrangeBench's models) or g (a model trained without the external force)",
    )
    q.add_argument(
        "--out", default="runs/imported", help="writes OUT/SCENE_NAME_lagrangebench/best (default runs/imported)"
    )
    q.set_defaults(func=cmd_models_import)

    def harness_options(p, executor: bool = False, data: bool = True, runs: bool = True, scenes: bool = True):
        """The location flags a command reads, and only those (a flag offered is a flag read)."""
        p.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help=f"scale (default: {DEFAULT_PRESET})")
        if data:
            p.add_argument("--data-dir", default=str(DEFAULT_DATA_DIR), help="where datasets live (default: datasets/)")
        if runs:
            p.add_argument("--runs-dir", default="runs", help="the run store and checkpoints (default: runs/)")
        p.add_argument(
            "--reports", default="reports", help="tables and figures go to REPORTS/PRESET/ (default: reports/)"
        )
        if scenes:
            p.add_argument("--scenes", help="comma-separated subset of the scenes (default: all seven)")
        if executor:
            p.add_argument(
                "--executor", choices=["local", "dask"], default="local", help="local (default) or a Dask cluster"
            )
            p.add_argument(
                "--workers",
                type=int,
                default=None,
                help="local process-pool size (default: the preset's `workers`, 1 = in this process)",
            )
            p.add_argument("--scheduler", help="Dask scheduler address (with --executor dask), e.g. tcp://host:8786")

    p = sub.add_parser("run", help="run the whole chain: datasets -> training -> tuning -> evaluation -> reports")
    p.add_argument("target", choices=["all"], help="what to run (all)")
    harness_options(p, executor=True)
    p.add_argument("--spec", help=SPEC_HELP)
    p.add_argument("--no-animations", action="store_true", help="the report's run pages without rollout animations")
    p.add_argument(
        "--mlflow",
        nargs="?",
        const="",
        metavar="URI",
        help="log each training, tuning and test run to MLflow as it finishes, and the chain at its end "
        "(bench[mlflow]; URI default: sqlite:///REPORTS/PRESET/mlflow.db)",
    )
    p.add_argument(
        "--pretrained",
        help="a folder of LagrangeBench checkpoints: used instead of the matching baseline "
        "trainings (LagrangeBench publishes no _g models; those are trained)",
    )
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "stability",
        help="stability report: relaxation alpha limits, long horizons, stiff SPH, extreme inputs, float32 vs float64",
    )
    p.add_argument("scene", nargs="?", default="all", help="a scene, a comma-separated list, or all (default)")
    harness_options(p, scenes=False)
    p.set_defaults(func=cmd_stability)

    p = sub.add_parser(
        "truth-relaxation",
        help="what the relaxation does to the ground truth: the oracle model relaxed, teacher-forced and free-running",
    )
    p.add_argument("dataset", help="a dataset folder (bench's or LagrangeBench's)")
    p.add_argument(
        "--settings",
        default="0:0,3:0.03",
        help="loops:alpha[:beta][:nm|:mF][:cw] (nm: without momentum; mF: the fraction F of the displacement "
        "carried into velocity; cw: the tank's walls completed to the solver's layers), comma-separated "
        "(default: none and 3:0.03)",
    )
    p.add_argument("--split", default="test", choices=("train", "valid", "test"))
    p.add_argument("--n-trajs", type=int, default=1, help="trajectories of the split (default 1)")
    p.add_argument("--steps", type=int, help="rollout steps (default: all the trajectory holds)")
    p.add_argument("--out", help="also write the Markdown table here")
    p.set_defaults(func=cmd_truth_relaxation)

    p = sub.add_parser("plan", help="list every run of `bench run all`, its status and an estimated cost")
    harness_options(p)
    p.add_argument("--spec", help=SPEC_HELP)
    p.add_argument(
        "--pretrained",
        help="a folder of LagrangeBench checkpoints: used instead of the matching baseline "
        "trainings (LagrangeBench publishes no _g models; those are trained)",
    )
    p.set_defaults(func=cmd_plan)

    # `bench runs` alone lists, as `bench runs list`; the options given before or after the action
    # are kept (SUPPRESS: a sub-command's default never overwrites what the parent parsed)
    status_help, runs_help = "only runs with this status", "the run store (default: runs/)"
    p = sub.add_parser("runs", help="list the run store (`bench runs [list]`) or show one run (`bench runs show KEY`)")
    p.add_argument("--status", choices=RUN_STATUSES, default=argparse.SUPPRESS, help=status_help)
    p.add_argument("--runs-dir", default=argparse.SUPPRESS, help=runs_help)
    p.set_defaults(func=cmd_runs, computes=False)
    rsub = p.add_subparsers(dest="runs_command", metavar="ACTION")
    q = rsub.add_parser("list", help="one line per run: key, kind, status, wall time, what it is")
    q.add_argument("--status", choices=RUN_STATUSES, default=argparse.SUPPRESS, help=status_help)
    q.add_argument("--runs-dir", default=argparse.SUPPRESS, help=runs_help)
    q = rsub.add_parser("show", help="one run's record as JSON: config, status, result, error, folder")
    q.add_argument("key", help="a run key (a unique prefix is enough)")
    q.add_argument("--runs-dir", default=argparse.SUPPRESS, help=runs_help)

    p = sub.add_parser("table", help="regenerate Tables 1-4 (Markdown, CSV, LaTeX) from the last `bench run all`")
    p.add_argument("which", choices=["1", "2", "3", "4", "all"], help="which table")
    harness_options(p, data=False, runs=False, scenes=False)
    p.set_defaults(func=cmd_table)

    p = sub.add_parser(
        "report", help="write the HTML report (reports/PRESET/index.html, one page per run) with its tables and figures"
    )
    p.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help=f"scale (default: {DEFAULT_PRESET})")
    p.add_argument(
        "--reports", default="reports", help="reads REPORTS/PRESET/results.json, writes there (default: reports/)"
    )
    p.add_argument("--runs-dir", help="the run store (default: the one results.json names, else runs/)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.add_argument("--no-animations", action="store_true", help="run pages without the rollout animations")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("plot", help="regenerate the figures (per-step curves, tuning traces, error vs time, ...)")
    harness_options(p, data=False, scenes=False)
    p.set_defaults(func=cmd_plot)
    return parser


def _numerics_of_a_task() -> None:
    """Every command that computes runs with the numerics of a `bench run all` task
    (bench/harness/tasks.py): float64 enabled, models float32, so `bench rollout` and `bench train`
    give the harness's numbers for the same checkpoint (in float32 the Sinkhorn potentials and the
    statistics came out otherwise). Set before anything is built: jitted and cached functions keep
    the dtypes of their first call. Commands that compute nothing skip it, and jax's import."""
    import jax

    jax.config.update("jax_enable_x64", True)


class _NoTpuProbeNotice(logging.Filter):
    """jax logs that it found no TPU library when it probes its backends on a machine without one:
    noise in every command's output (inside progress bars too). Other backend notices (a GPU
    without a CUDA jaxlib) stay."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "Unable to initialize backend 'tpu'" not in record.getMessage()


def main(argv: list[str] | None = None) -> int:
    from bench.data.errors import DatasetError

    args = build_parser().parse_args(argv)
    logging.getLogger("jax._src.xla_bridge").addFilter(_NoTpuProbeNotice())
    if getattr(args, "computes", True):
        _numerics_of_a_task()
    try:
        return args.func(args)
    except (CommandError, DatasetError, ValueError) as e:
        print(f"bench: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader went away (`bench runs | head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return 141
    except OSError as e:
        if e.errno is None:  # not an operating-system error: a bug, keep the traceback
            raise
        print(f"bench: error: {_os_error(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
