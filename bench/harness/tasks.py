"""Every stage is a task of the same kind: a plain dict (picklable for a process pool or Dask),
executed by `execute_task`, which writes one record into the run store and returns its summary.

    {"kind": "generate" | "train" | "import" | "evaluate" | "solver_timing", "key": ...,
     "config": {...hashed...}, ...paths}

A task whose record is already `done` is skipped (nothing recomputed); a failure is recorded
with its error (status "failed") and does not stop the other tasks.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from bench.compile_cache import enable_compilation_cache
from bench.harness.store import RunStore, dataset_fingerprint, run_key

log = logging.getLogger(__name__)

# per process: the tuning waves come back to every model three times; keeping its compiled model
# step, relaxation and metrics saves their compilation each time (a Simulator holds its training data)
_SIMULATORS: dict[tuple[str, str], Any] = {}
MAX_CACHED_SIMULATORS = 24


# Every compiled XLA executable holds memory mappings; a long in-process run (tuning waves of many
# scenes, each overflow recompiling a rollout; one pool worker's many trainings in a row) reached
# vm.max_map_count (65530), after which LLVM failed with "Cannot allocate memory" and the process
# segfaulted. Past this share of the limit the cached simulators and jax's compilation caches are
# dropped (recompiling is cheaper than a crash), before every task and at every validation.
MAP_PRESSURE_LIMIT = 0.5


def map_pressure() -> float:
    """This process's memory mappings as a share of vm.max_map_count (0 where /proc is missing)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            used = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            return used / max(int(f.read().strip()), 1)
    except (OSError, ValueError):
        return 0.0


def release_compiled_if_crowded(limit: float = MAP_PRESSURE_LIMIT) -> bool:
    """Drop cached simulators and compiled executables when mappings near the kernel's limit."""
    if map_pressure() <= limit:
        return False
    import gc

    import jax

    before = map_pressure()
    from bench.case.simulator import clear_compiled_relaxations

    _SIMULATORS.clear()
    clear_compiled_relaxations()
    jax.clear_caches()
    gc.collect()
    log.warning(
        "memory mappings at %.0f%% of vm.max_map_count: dropped cached simulators and compiled "
        "executables (now %.0f%%)",
        100 * before,
        100 * map_pressure(),
    )
    return True


def code_version() -> str:
    import bench

    return bench.__version__


def make_task(kind: str, config: dict[str, Any], **paths: Any) -> dict[str, Any]:
    config = {"kind": kind, "version": code_version(), **config}
    return {"kind": kind, "key": run_key(config), "config": config, **{k: str(v) for k, v in paths.items()}}


# ---- the kinds ---------------------------------------------------------------------------
def _generate(task: dict[str, Any]) -> dict[str, Any]:
    from bench.generate import GenerateOptions, generate_scene
    from bench.scenes import get_scene, scene_from_definition

    release_compiled_if_crowded()
    c = task["config"]
    definition = c.get("scene_definition")
    scene = get_scene(c["scene"]) if definition is None else scene_from_definition(definition)
    folder = generate_scene(scene, GenerateOptions(preset=c["preset"], out=Path(task["data_dir"]), progress=False))
    return {"dataset": str(folder), "fingerprint": dataset_fingerprint(folder)}


def _train(task: dict[str, Any]) -> dict[str, Any]:
    from bench.train.config import TrainConfig
    from bench.train.loop import train

    c = task["config"]
    config = TrainConfig.from_dict(c["train_config"])
    out = Path(task["checkpoints"])
    latest = out / "latest"
    resume = latest if (latest / "checkpoint.msgpack").is_file() else None
    # a pool worker runs one training after another, each compiling its own steps and rollouts
    # (a validation rollout whose list grows, once per capacity), none of which a later task reuses
    release_compiled_if_crowded()

    def relieve_mappings(trainer, step, params) -> dict[str, Any]:
        release_compiled_if_crowded()
        return {}

    result = train(config, task["dataset"], out, resume_from=resume, progress=False, on_eval=relieve_mappings)
    best = out / "best"
    checkpoint = best if (best / "checkpoint.msgpack").is_file() else latest
    return {
        "checkpoint": str(checkpoint),
        "steps": result.step,
        "best_step": result.best_step,
        "best_val_loss": result.best_val_loss if result.best_step >= 0 else None,
        "eval_history": result.eval_history,
        "train_wall_s": result.wall_s,
        "final_train_loss": result.train_losses[-1] if result.train_losses else None,
    }


def _import(task: dict[str, Any]) -> dict[str, Any]:
    """A LagrangeBench checkpoint as the training of its (scene, model): bench.train.import_lagrangebench."""
    from bench.case.checkpoint import load_checkpoint
    from bench.train.import_lagrangebench import import_checkpoint

    c = task["config"]
    best = import_checkpoint(task["source"], task["dataset"], task["checkpoints"], c["variant"])
    raw = load_checkpoint(best)
    return {
        "checkpoint": str(best),
        "steps": raw.step,
        "best_step": raw.step,
        "best_val_loss": raw.extra.get("lagrangebench_val_loss"),
        "eval_history": [],
        "train_wall_s": None,
        "imported_from": task["source"],
        "train_config": raw.config,
    }


def _evaluate(task: dict[str, Any], tmp_folder_holder: dict) -> dict[str, Any]:
    from bench.case.simulator import load_simulator
    from bench.evaluate import evaluate_split
    from bench.metrics.rollout_metrics import MetricConfig
    from bench.relax import RelaxParams

    c = task["config"]
    release_compiled_if_crowded()
    cache_key = (task["checkpoint"], task["dataset"])
    if cache_key not in _SIMULATORS:
        if len(_SIMULATORS) >= MAX_CACHED_SIMULATORS:
            _SIMULATORS.pop(next(iter(_SIMULATORS)))
        _SIMULATORS[cache_key] = load_simulator(task["checkpoint"], task["dataset"])
    sim, _ = _SIMULATORS[cache_key]
    relax = RelaxParams(**c["relax"])
    ev = evaluate_split(
        sim,
        task["dataset"],
        c["split"],
        relax,
        c["n_steps"],
        c["n_trajs"],
        MetricConfig(stride=c["stride"]),
        walls_first=c.get("walls_first", True),
        keep_positions=c.get("keep_positions", False),
    )
    ev.info["checkpoint"] = str(task["checkpoint"])
    tmp_folder_holder["evaluation"] = ev
    return ev.summary()


def _solver_timing(task: dict[str, Any]) -> dict[str, Any]:
    from bench.harness.solver_timing import solver_timing

    c = task["config"]
    return solver_timing(c["scene"], c["preset"], int(c["frames"]), int(c["repeats"]))


def describe_task(task: dict[str, Any]) -> str:
    """What a task does, in the words of the chain's progress lines ("train rpf2d gns g seed 1")."""
    c = task.get("config", {})
    kind = task.get("kind", "?")
    if kind == "generate":
        return f"generate {c.get('scene')}"
    if kind == "train":
        seed = (c.get("train_config") or {}).get("seed") or 0
        return f"train {c.get('scene')} {c.get('model')} {c.get('variant')}" + (f" seed {seed}" if seed else "")
    if kind == "solver_timing":
        return f"timing SPH solver {c.get('scene')}"
    if kind == "evaluate":
        from bench.relax import RelaxParams

        r = RelaxParams(**c["relax"]) if "relax" in c else RelaxParams()
        return (
            f"{task.get('purpose', 'evaluate')} {c.get('scene')} {c.get('model')} {c.get('variant')} "
            f"{c.get('split')} {r.label()}"
        )
    return kind


# the task a thread is running, named in the warnings bench logs meanwhile: a chain's pool and Dask
# workers log into one stream, where "rollout diverged at step 174" alone does not say whose
_running = threading.local()
_plain_record_factory = None


def _name_the_task_in_warnings() -> None:
    """Install (once per process) a log record factory that prefixes bench's warnings with the task."""
    global _plain_record_factory
    if _plain_record_factory is not None:
        return
    _plain_record_factory = logging.getLogRecordFactory()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        record = _plain_record_factory(*args, **kwargs)
        what = getattr(_running, "what", None)
        if what and record.levelno >= logging.WARNING and record.name.startswith("bench"):
            prefix = f"[{what}] "
            record.msg = (prefix.replace("%", "%%") if record.args else prefix) + str(record.msg)
        return record

    logging.setLogRecordFactory(factory)


def execute_task(task: dict[str, Any], runs_dir: str) -> dict[str, Any]:
    """Run one task unless its record is done; write its record; return {key, kind, status, result, error}."""
    import jax

    # the same numerics in every process: float64 enabled as generation needs it (models and stored
    # positions stay float32); a fresh Dask or pool worker would otherwise run float32 statistics
    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache(runs_dir)
    store = RunStore(runs_dir)
    key, kind = task["key"], task["kind"]
    existing = store.get(key)
    if existing is not None and existing.status == "done":
        return {"key": key, "kind": kind, "status": "done", "result": existing.result, "error": None, "cached": True}
    store.mark_running(key, kind, task["config"])
    from bench.case.simulator import forget_neighbour_buffer_sizes

    # a run's numbers must not depend on which runs this process did before it (pool or Dask
    # workers take tasks in any order): neighbour buffers sized from this task's frames only
    forget_neighbour_buffer_sizes()
    started = time.time()
    holder: dict[str, Any] = {}
    _name_the_task_in_warnings()
    _running.what = describe_task(task)
    try:
        if kind == "generate":
            result = _generate(task)
        elif kind == "train":
            result = _train(task)
        elif kind == "import":
            result = _import(task)
        elif kind == "evaluate":
            result = _evaluate(task, holder)
        elif kind == "solver_timing":
            result = _solver_timing(task)
        else:
            raise ValueError(f"unknown task kind {kind!r}")
        status, error = "done", None
    except KeyboardInterrupt:
        store.clear_running(key)
        raise
    except Exception as e:  # noqa: BLE001 (a failed run is recorded, the others go on)
        log.warning("run %s (%s) failed: %s", key, kind, e)
        result, status, error = {}, "failed", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
    finally:
        _running.what = None

    def writer(tmp: Path) -> None:
        if "evaluation" in holder:
            from bench.evaluate import write_evaluation_files

            write_evaluation_files(holder["evaluation"], tmp)

    record = store.write(key, kind, task["config"], status, result, error, started, writer=writer)
    return {
        "key": key,
        "kind": kind,
        "status": record.status,
        "result": result,
        "error": error,
        "cached": False,
        "wall_s": record.wall_s,
    }
