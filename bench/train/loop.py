"""The training loop: optimiser steps, validation and checkpoint selection, checkpoints, and a
run folder that an interrupted call leaves resumable (or removes, when nothing was saved yet).

Evaluation (every eval_every steps) is bench.train.validation's; the best checkpoint is kept in
out_dir/best/, the latest in out_dir/latest/ (bench.case.checkpoint).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bench.atomic import first_missing, remove_empty_parents
from bench.case.checkpoint import CHECKPOINT_FILE
from bench.progress import Progress
from bench.train.config import TrainConfig
from bench.train.trainer import Trainer, TrainState

logger = logging.getLogger(__name__)
# latest/ is also saved at the first step boundary after this much wall time since the last save,
# whatever checkpoint_every says: an interrupt never loses more (a checkpoint changes no result)
CHECKPOINT_WALL_S = 300.0
# one JSON object per line beside the checkpoints: the training loss every log_every steps (the mean
# over the steps since the line before: one step's loss swings by 10x or more with its batch and
# pushforward unroll) and each validation, as they happen
TRAIN_LOG = "train_log.jsonl"


def _log(out_dir: Path, entry: dict[str, Any]) -> None:
    with open(out_dir / TRAIN_LOG, "a") as f:
        f.write(json.dumps(entry, default=float) + "\n")


def better_checkpoint(held: int, val: float, best_held: int, best_val: float) -> bool:
    """Does a validation (chunks holding the selection horizon, validation MSE) beat the kept
    checkpoint's? More chunks held first, then the lower MSE. A non-finite MSE never wins."""
    if not math.isfinite(val):
        return False
    return (-held, val) < (-best_held, best_val)


@dataclass
class TrainResult:
    params: Any
    step: int
    start_step: int
    train_losses: list[float]  # one per step run by this call (steps start_step .. step-1)
    # one entry per validation: {"step", "val_loss", "wall_s" (since this call began, validation
    # included), "eval_s" (of which validation so far)}, the selection rollouts' "horizon" and
    # "diverged_step" (1-based rollout steps) where select_rollout_steps asks for them, and what `on_eval` returned
    eval_history: list[dict[str, Any]] = field(default_factory=list)
    best_step: int = -1
    best_val_loss: float = math.inf
    n_reallocations: int = 0
    out_dir: Path | None = None
    wall_s: float = 0.0


def train(
    config: TrainConfig,
    dataset_dir: str | Path,
    out_dir: str | Path,
    *,
    resume_from: str | Path | None = None,
    progress: bool = True,
    on_eval: Callable[[Trainer, int, Any], dict[str, Any]] | None = None,
) -> TrainResult:
    """Train a GNS or SEGNN up to config.step_max steps; checkpoints in out_dir/latest/ (every
    checkpoint_every steps, at least every CHECKPOINT_WALL_S of wall time, and at the end) and
    out_dir/best/ (the kept validation).

    on_eval(trainer, step, params), called after each validation, adds its dict to that step's entry of
    the eval history (a learning-curve benchmark rolls the model out there); its time is not
    counted in the entries' wall_s."""
    out_dir = Path(out_dir)
    # the dataset and the checkpoint to resume are read and checked before anything is written
    trainer = Trainer(config, dataset_dir)
    state = trainer.restore(resume_from) if resume_from is not None else trainer.init_state()
    created = first_missing(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        (out_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        return _train_loop(trainer, state, config, out_dir, progress, on_eval)
    except BaseException:
        # a run folder this call created that holds no checkpoint yet is nothing to resume: remove it
        if created is not None and not any((out_dir / d / CHECKPOINT_FILE).is_file() for d in ("latest", "best")):
            shutil.rmtree(out_dir, ignore_errors=True)
            remove_empty_parents(out_dir.parent, created)
        raise


def _train_loop(
    trainer: Trainer,
    state: TrainState,
    config: TrainConfig,
    out_dir: Path,
    progress: bool,
    on_eval: Callable[[Trainer, int, Any], dict[str, Any]] | None = None,
) -> TrainResult:
    result = TrainResult(state.params, state.step, state.step, [], out_dir=out_dir)
    result.eval_history = state.eval_history  # the same list: validations of earlier calls first
    before_s = state.wall_s  # training time of the calls before this one
    t0 = time.perf_counter()

    def elapsed() -> float:
        return before_s + time.perf_counter() - t0 - outside_s

    outside_s = 0.0  # time spent in on_eval, not training
    eval_s = state.eval_history[-1]["eval_s"] if state.eval_history else 0.0  # time in validation (part of wall_s)
    t_log, s_log = t0, state.step
    bar = Progress(config.step_max, "train", "steps", initial=state.step, enabled=progress)
    saved_at, saved_t = -1, time.perf_counter()
    try:
        while state.step < config.step_max:
            s = state.step
            unroll = state.sampler.sample(s)
            loss = trainer.update(state, trainer.batch(s), unroll)
            result.train_losses.append(loss)
            bar.update(1)
            if config.log_every and state.step % config.log_every == 0:
                now = time.perf_counter()
                rate = (state.step - s_log) / max(now - t_log, 1e-9)
                window = result.train_losses[-(state.step - s_log) :]  # this call's steps since the last line
                mean_loss = float(sum(window) / len(window))
                t_log, s_log = now, state.step
                bar.set_postfix(loss=f"{mean_loss:.4g}")
                logger.info("step %d loss %.6g (%.1f steps/s)", state.step, mean_loss, rate)
                _log(out_dir, {"step": state.step, "loss": mean_loss, "steps_per_s": rate})
            if config.eval_every and state.step % config.eval_every == 0:
                t_eval = time.perf_counter()
                val = trainer.validation_loss(state.params)
                held = 0
                entry = {"step": state.step, "val_loss": val}
                if trainer.selection_horizon() and state.step >= config.select_rollouts_from * config.step_max:
                    outcomes = trainer.horizon_outcomes(state.params)
                    held = sum(o.held for o in outcomes)
                    entry.update(
                        horizon=trainer.selection_horizon(),
                        diverged_step=[None if o.diverged_at is None else o.diverged_at + 1 for o in outcomes],
                        horizon_mse=[o.mse for o in outcomes],
                        still_mse=[o.still_mse for o in outcomes],
                    )
                eval_s += time.perf_counter() - t_eval
                entry["wall_s"] = elapsed()
                entry["eval_s"] = eval_s
                if on_eval is not None:
                    t_cb = time.perf_counter()
                    entry.update(on_eval(trainer, state.step, state.params))
                    outside_s += time.perf_counter() - t_cb
                result.eval_history.append(entry)
                _log(out_dir, entry)
                state.wall_s = elapsed()
                logger.info("step %d val/loss %.6g", state.step, val)
                if better_checkpoint(held, val, state.best_held, state.best_val_loss):
                    state.best_val_loss, state.best_step, state.best_held = val, state.step, held
                    trainer.save(state, out_dir / "best", {"val_loss": val})
            due = config.checkpoint_every and state.step % config.checkpoint_every == 0
            if due or time.perf_counter() - saved_t >= CHECKPOINT_WALL_S:
                state.wall_s = elapsed()
                trainer.save(state, out_dir / "latest")
                saved_at, saved_t = state.step, time.perf_counter()
        if saved_at != state.step:
            state.wall_s = elapsed()
            trainer.save(state, out_dir / "latest")
    finally:
        bar.close()
    result.params, result.step = state.params, state.step
    result.best_step, result.best_val_loss = state.best_step, state.best_val_loss
    result.n_reallocations = trainer.n_reallocations
    result.wall_s = elapsed()
    return result
