"""The Trainer of one (config, dataset): the training data and its batches, the model's state,
one optimiser step with the neighbour list re-allocated on overflow, validation, and checkpoints.
After LagrangeBench's Trainer; the loop that drives it is bench.train.loop.

Determinism: data order from a numpy permutation seeded by (seed, epoch), noise from (key, step), u
from a checkpointed numpy Generator, and the neighbour capacities are checkpointed too, so a resumed
run repeats the uninterrupted one bit for bit.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.case import graph as nb
from bench.case.checkpoint import load_checkpoint, save_checkpoint
from bench.case.learned_case import LearnedCase
from bench.case.simulator import Simulator
from bench.data.h5format import read_split
from bench.data.windows import train_windows
from bench.horizon import HorizonOutcome
from bench.overflow import MAX_REALLOCATIONS, StillOverflowing
from bench.train.config import TrainConfig
from bench.train.objective import optimizer_settings
from bench.train.pushforward import PushforwardSampler
from bench.train.step import TrainStatic, compiled_training
from bench.train.validation import Validation

logger = logging.getLogger(__name__)


@dataclass
class TrainState:
    params: Any
    opt_state: Any
    step: int
    key: jax.Array  # run key; step s uses fold_in(key, s)
    sampler: PushforwardSampler
    nbrs: Any = None  # training neighbour list (capacity carried across steps and checkpoints)
    best_val_loss: float = math.inf
    best_step: int = -1
    best_held: int = 0  # validation chunks holding the selection horizon at best_step
    # the validations and the training time of the calls before this one (a resumed training
    # keeps its learning curve and its wall time whole)
    eval_history: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0


@dataclass
class Batch:
    positions: np.ndarray  # (B, N, W, dim)
    particle_type: np.ndarray  # (B, N)


class Trainer:
    """Data, model, optimiser and the jitted step for one (config, dataset)."""

    def __init__(self, config: TrainConfig, dataset_dir: str | Path):
        self.config = config
        self.dataset_dir = Path(dataset_dir)
        self.train_trajs = read_split(self.dataset_dir, "train")
        self.case = case = LearnedCase.resolve(config, self.dataset_dir, [t.particle_type for t in self.train_trajs])
        self.metadata, self.scene, self.force = case.metadata, case.scene, case.force
        self.fcfg, self.stats, self.graph, self.model = case.fcfg, case.stats, case.graph, case.model
        isl = config.input_seq_length
        static = TrainStatic(
            self.model,
            self.fcfg,
            self.graph,
            float(config.noise_std),
            float(config.wall_loss_weight),
            isl,
            optimizer_settings(config),
            self.force,
        )
        self.fns = compiled_training(static)
        self.optimizer = self.fns["optimizer"]

        self.windows = train_windows([t.position.shape[0] for t in self.train_trajs], isl, config.max_unroll)
        if config.batch_size > len(self.windows):
            raise ValueError(f"batch_size {config.batch_size} exceeds the {len(self.windows)} training windows")
        if config.batch_size > 1 and len({t.position.shape[1] for t in self.train_trajs}) > 1:
            raise ValueError("batch_size > 1 needs the same particle count in every training trajectory")
        self.steps_per_epoch = len(self.windows) // config.batch_size  # drop_last
        self.validation = Validation(config, self.dataset_dir, self.metadata, self.scene, self.graph, self.fns)
        self._train_reallocations = 0

    # -- data
    def batch_indices(self, step: int) -> np.ndarray:
        epoch, k = divmod(step, self.steps_per_epoch)
        perm = np.random.default_rng([self.config.seed, 0, epoch]).permutation(len(self.windows))
        b = self.config.batch_size
        return perm[k * b : (k + 1) * b]

    def batch(self, step: int) -> Batch:
        pos, pt = [], []
        for i in self.batch_indices(step):
            w = self.windows[i]
            t = self.train_trajs[w.trajectory]
            pos.append(np.swapaxes(t.position[w.start : w.stop], 0, 1))  # (N, W, dim)
            pt.append(np.asarray(t.particle_type, np.int32))
        return Batch(np.stack(pos), np.stack(pt))

    def step_keys(self, key, step: int, batch_size: int) -> jax.Array:
        return jax.random.split(jax.random.fold_in(key, step), batch_size)

    def _last_input(self, batch: Batch) -> np.ndarray:
        return batch.positions[0, :, self.config.input_seq_length - 1]

    # -- state
    def init_state(self, batch: Batch | None = None) -> TrainState:
        batch = batch if batch is not None else self.batch(0)
        key, init_key = jax.random.split(jax.random.PRNGKey(self.config.seed))
        nbrs = nb.allocate(self.graph, self._last_input(batch))
        feats = self.fns["init_features"](self.stats, nbrs, batch.positions[0], batch.particle_type[0])
        params = self.model.init(init_key, feats, batch.particle_type[0])
        opt_state = self.optimizer.init(params)
        sampler = PushforwardSampler(
            self.config.pushforward_steps,
            self.config.pushforward_unrolls,
            self.config.pushforward_probs,
            self.config.seed,
        )
        return TrainState(params, opt_state, 0, key, sampler, nbrs)

    def parameter_shapes(self) -> tuple[Any, Any]:
        """(params, opt_state) as shape/dtype pytrees: a checkpoint's target structure, traced and
        never run (an eager init compiles dozens of small executables per particle count)."""
        batch = self.batch(0)
        nbrs = nb.allocate(self.graph, self._last_input(batch))
        feats = self.fns["init_features"](self.stats, nbrs, batch.positions[0], batch.particle_type[0])

        def init(key, feats, particle_type):
            params = self.model.init(key, feats, particle_type)
            return params, self.optimizer.init(params)

        return jax.eval_shape(init, jax.random.PRNGKey(self.config.seed), feats, batch.particle_type[0])

    def _ensure_nbrs(self, state: TrainState, batch: Batch) -> None:
        if state.nbrs is None:
            state.nbrs = nb.allocate(self.graph, self._last_input(batch))

    def _grow(self, state: TrainState, batch: Batch, what: str, short: int) -> None:
        self._train_reallocations += 1
        old = nb.capacity(state.nbrs)
        state.nbrs = nb.grow(self.graph, state.nbrs, self._last_input(batch), short=short)
        logger.warning(
            "neighbour list overflow (%s, step %d): re-allocated %s -> %s, redoing the step",
            what,
            state.step,
            old,
            nb.capacity(state.nbrs),
        )

    def _until_it_fits(self, state: TrainState, batch: Batch, what: str, run: Callable[[], tuple]) -> tuple:
        """`run()` (whose last output is the overflow bits) until no buffer ran short, the list
        grown after each overflow; the same batch, noise and unroll each time."""
        self._ensure_nbrs(state, batch)
        for _ in range(MAX_REALLOCATIONS):
            *out, overflow = run()
            if not bool(overflow):
                return tuple(out)
            self._grow(state, batch, what, int(overflow))
        raise StillOverflowing("training graph")

    def loss_and_grad(self, state: TrainState, batch: Batch, unroll: int = 0, keys=None):
        """(mean loss, gradient averaged over the batch) at state.params, re-allocating on overflow."""
        keys = self.step_keys(state.key, state.step, len(batch.positions)) if keys is None else keys
        fn = self.fns["loss_and_grad"]
        loss, grads = self._until_it_fits(
            state,
            batch,
            "loss",
            lambda: fn(
                state.params, self.stats, state.nbrs, batch.positions, batch.particle_type, keys, jnp.int32(unroll)
            ),
        )
        return float(loss), grads

    def update(self, state: TrainState, batch: Batch, unroll: int) -> float:
        """One optimiser step in place (state.step += 1); on overflow re-allocate and redo it."""
        keys = self.step_keys(state.key, state.step, len(batch.positions))
        fn = self.fns["train_step"]
        params, opt_state, loss = self._until_it_fits(
            state,
            batch,
            f"train, unroll {unroll}",
            lambda: fn(
                state.params,
                state.opt_state,
                self.stats,
                state.nbrs,
                batch.positions,
                batch.particle_type,
                keys,
                jnp.int32(unroll),
            ),
        )
        state.params, state.opt_state = params, opt_state
        state.step += 1
        return float(loss)

    @property
    def n_reallocations(self) -> int:
        return self._train_reallocations + self.validation.n_reallocations

    # -- validation (bench.train.validation)
    def valid_samples(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return self.validation.samples()

    def validation_loss(self, params) -> float:
        return self.validation.loss(params, self.stats)

    def selection_horizon(self) -> int:
        return self.validation.horizon()

    def horizon_outcomes(self, params) -> list[HorizonOutcome]:
        return self.validation.horizon_outcomes(Simulator.from_case(self.case, params))

    # -- checkpoints
    def save(self, state: TrainState, folder: str | Path, extra: dict | None = None) -> Path:
        info = {
            "neighbor_capacity": nb.capacity(state.nbrs) if state.nbrs is not None else None,
            "best_val_loss": state.best_val_loss if math.isfinite(state.best_val_loss) else None,
            "best_step": state.best_step,
            "best_held": state.best_held,
            "dataset_dir": str(self.dataset_dir.resolve()),
            "scene": self.scene.name,
            "dim": int(self.metadata["dim"]),
            "eval_history": state.eval_history,
            "wall_s": state.wall_s,
            **(extra or {}),
        }
        return save_checkpoint(
            folder,
            params=state.params,
            opt_state=state.opt_state,
            step=state.step,
            jax_key=state.key,
            numpy_rng=state.sampler.state,
            config=self.config.to_dict(),
            extra=info,
        )

    def restore(self, folder: str | Path, batch: Batch | None = None) -> TrainState:
        """A state from a checkpoint, onto this trainer's pytree structure; the neighbour list gets
        the saved capacity exactly (built on the batch of the step it resumes at)."""
        raw = load_checkpoint(folder)
        theirs = (raw.config.get("model"), raw.config.get("variant"), raw.extra.get("scene"), raw.extra.get("dim"))
        ours = (
            self.config.model,
            self.config.variant,
            self.scene.name if self.scene else None,
            int(self.metadata["dim"]),
        )
        if any(t is not None and o is not None and t != o for t, o in zip(theirs, ours)):
            raise ValueError(
                f"{folder}: a checkpoint of {_run_label(*theirs)}, this training is {_run_label(*ours)}; "
                "move that checkpoint away or pass another --out"
            )
        template = self.init_state()
        try:
            ckpt = load_checkpoint(folder, template.params, template.opt_state)
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(
                f"{folder}: the checkpoint does not fit this training's model ({' '.join(str(e).split())}); "
                "move it away or pass another --out"
            ) from None
        saved = TrainConfig.from_dict(ckpt.config)
        now = self.config.to_dict()
        diff = {k for k, v in saved.to_dict().items() if k != "step_max" and now[k] != v}
        if diff:
            logger.warning("resuming with a config that differs from the checkpoint's in %s", sorted(diff))
        template.sampler.state = ckpt.numpy_rng
        state = TrainState(ckpt.params, ckpt.opt_state, ckpt.step, jnp.asarray(ckpt.jax_key), template.sampler)
        state.best_val_loss = ckpt.extra.get("best_val_loss") or math.inf
        state.best_step = ckpt.extra.get("best_step", -1)
        state.best_held = ckpt.extra.get("best_held", 0)
        # validations up to the checkpoint's step (a "best" checkpoint is older than the last ones)
        state.eval_history = [e for e in ckpt.extra.get("eval_history", []) if e["step"] <= ckpt.step]
        state.wall_s = float(ckpt.extra.get("wall_s", 0.0))
        cap = ckpt.extra.get("neighbor_capacity")
        if cap is not None:
            batch = batch if batch is not None else self.batch(state.step)
            state.nbrs = nb.allocate(self.graph, self._last_input(batch), capacity=cap)
        return state


def _run_label(model, variant, scene, dim) -> str:
    return f"{model} {variant} on {scene} ({dim}D)"
