"""GNS training loop after LagrangeBench's Trainer (../shared/reference/lagrangebench.md §3, §5).

One training step (step s, batch of B windows of isl + 1 + max(unrolls) frames):
  1. random-walk noise on the input window (key fold_in(run key, s), split per item; walls get none);
  2. cell list on the noisy most recent input frame, features (`build_features`);
  3. pushforward: u ~ PushforwardSampler(s); u times, without gradient: model -> integrate (from the
     clean window, walls not reset, as LagrangeBench) -> shift window -> new graph and features;
  4. target = target_acceleration(noisy window, unroll=u); loss `masked_mse`; AdamW update.
If a neighbour buffer overflows anywhere in the step, the list is re-allocated and the same step
redone (same batch, noise and u; the step counter does not advance).

Determinism: data order from a numpy permutation seeded by (seed, epoch), noise from (key, step), u
from a checkpointed numpy Generator, and the neighbour capacities are checkpointed too, so a resumed
run repeats the uninterrupted one bit for bit.

Evaluation (every eval_every steps): rollouts of eval_rollout_steps on the first eval_n_trajs
validation chunks (predict, integrate, kinematic particles set to ground truth, shift window);
val loss = mean over chunks of the mean over steps of mean over (N, dim) of disp(pred, truth)².
The best one is kept in out_dir/best/, the latest in out_dir/latest/ (see bench.train.checkpoint).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from bench.atomic import first_missing, remove_empty_parents
from bench.case import step as case_step
from bench.case.horizon import HorizonOutcome, HorizonProbe
from bench.case.learned_case import LearnedCase
from bench.case.step import StepStatic
from bench.data.h5format import read_split
from bench.data.metadata import FEATURE_PERIODICITY
from bench.data.windows import eval_chunks, train_windows
from bench.train import neighbors as nb
from bench.train.checkpoint import CHECKPOINT_FILE, load_checkpoint, save_checkpoint
from bench.train.external_force import ForceTreatment
from bench.train.features import WALL_DISTANCES, FeatureConfig, kinematic_mask, random_walk_noise, target_acceleration
from bench.train.pushforward import DEFAULT_PROBS, DEFAULT_STEPS, DEFAULT_UNROLLS, PushforwardSampler, validate_pushforward

logger = logging.getLogger(__name__)
MAX_REALLOCATIONS = 20  # per step / rollout, before giving up


# ---- configuration -----------------------------------------------------------------------------
# the lowest value of the numeric TrainConfig fields that have one (0 disables the *_every ones)
_MINIMUM = {"latent_size": 1, "num_mp_steps": 1, "blocks_per_step": 1, "lr_start": 0, "lr_decay_steps": 1, "lr_warmup_steps": 0,
            "lr_decay_rate": 0, "lr_end": 0, "weight_decay": 0, "noise_std": 0, "wall_loss_weight": 1, "wall_distance_reach": 1, "batch_size": 1, "step_max": 0,
            "input_seq_length": 2, "capacity_multiplier": 1, "eval_every": 0, "eval_n_trajs": -1,
            "eval_rollout_steps": 1, "select_rollout_steps": -1, "log_every": 0, "checkpoint_every": 0}  # fmt: skip


def _check_field(name: str, annotation: str, v: Any) -> None:
    """A TrainConfig value of the annotated type (int, float, bool, str, optional, tuple of numbers)."""

    def number(x, integer: bool) -> bool:
        if isinstance(x, bool) or not isinstance(x, (int, np.integer) if integer else (int, float, np.integer, np.floating)):
            return False
        try:
            return integer or math.isfinite(x)
        except OverflowError:  # an integer beyond float range
            return False

    def numbers(x, integer: bool) -> bool:
        return isinstance(x, (list, tuple)) and all(number(e, integer) for e in x)

    if v is None and "None" in str(annotation):
        return
    check, what = {
        "int": (lambda: number(v, True), "an integer"), "float": (lambda: number(v, False), "a finite number"),
        "bool": (lambda: isinstance(v, (bool, np.bool_)), "true or false"), "str": (lambda: isinstance(v, str), "a string"),
        "tuple[int, ...]": (lambda: numbers(v, True), "a list of integers"),
        "tuple[float, ...]": (lambda: numbers(v, False), "a list of finite numbers"),
    }.get(str(annotation).replace(" | None", ""), (lambda: True, ""))  # fmt: skip
    if not check():
        raise ValueError(f"TrainConfig {name} must be {what}, got {v!r}; fix {name} in experiments/train.yaml")


@dataclass(frozen=True)
class TrainConfig:
    # "baseline" or "g" (external force removed from the target, added back at inference)
    variant: str = "baseline"
    # model: "gns" (latent_size = MLP width) or "segnn" (latent_size = scalar units, isotropic stats)
    model: str = "gns"
    latent_size: int = 128
    num_mp_steps: int = 10
    blocks_per_step: int = 2
    # SEGNN only (LagrangeBench's model keys): spherical-harmonics orders of the attributes and of
    # the hidden irreps, how the velocity attribute aggregates the history ("avg" | "last"), and
    # the decoder's gated blocks (None: blocks_per_step, as LagrangeBench 0.2.0 builds it)
    segnn_lmax_attributes: int = 1
    segnn_lmax_hidden: int = 1
    segnn_velocity_aggregate: str = "avg"
    segnn_decoder_blocks: int | None = None
    # optimiser: adamw(exponential_decay(lr_start, lr_decay_steps, lr_decay_rate, end_value=lr_end)),
    # LagrangeBench's; with lr_warmup_steps > 0 the rate first rises linearly from 0 to lr_start
    # over those steps and the decay starts after them (a short training cannot afford the early
    # Adam steps at the full rate on untrained normalisation-scale outputs)
    lr_start: float = 5e-4
    lr_decay_steps: int = 100_000
    lr_decay_rate: float = 0.1
    lr_end: float = 1e-6
    lr_warmup_steps: int = 0
    weight_decay: float = 1e-8
    # data
    noise_std: float = 3e-4
    # the one-step loss of a fluid particle with a wall particle among its graph neighbours counts
    # this many times (1: LagrangeBench's plain mean); a short training then sees the walls'
    # restoring response, which a rollout needs, in more than the few near-wall samples it has
    wall_loss_weight: float = 1.0
    batch_size: int = 1
    step_max: int = 500_000
    input_seq_length: int = 6
    magnitude_features: bool = False
    capacity_multiplier: float | None = None  # None: 1.25, or 2.0 for walled scenes
    # which axes the model's graph and features wrap: "scene", the scene's (walls are walls, with a
    # `bound` feature per walled axis); "lagrangebench", LagrangeBench's reading of the metadata
    # (every axis periodic as soon as one flag is, `bound` only when none is), for models trained
    # by LagrangeBench, whose walled datasets say periodic everywhere. The relaxation, the metrics
    # and the divergence test always keep the scene's walls.
    feature_periodicity: str = "scene"
    # where the `bound` feature (distance to the walls, per walled axis, over the connectivity
    # radius) measures from: "bounds", the dataset's bounds, clipped at 1 (LagrangeBench; the bounds
    # lie 2.5 dx beyond the stored wall layer, so every fluid particle inside reads 1), or
    # "wall_layer", the stored wall layer, clipped at wall_distance_reach radii
    # (bench.train.features.feature_config)
    wall_distance: str = "bounds"
    wall_distance_reach: float = 1.0
    # pushforward
    pushforward_steps: tuple[int, ...] = DEFAULT_STEPS
    pushforward_unrolls: tuple[int, ...] = DEFAULT_UNROLLS
    pushforward_probs: tuple[float, ...] = DEFAULT_PROBS
    seed: int = 0
    # evaluation, logging, checkpoints (0 disables)
    eval_every: int = 10_000
    eval_n_trajs: int = 50  # -1: every validation chunk
    eval_rollout_steps: int = 20
    # which checkpoint is kept as best/: 0 the lowest validation MSE (LagrangeBench); N > 0 the
    # validation chunks are also rolled out over N steps at each validation, and a checkpoint with
    # more of them holding the horizon (bench.case.horizon: never diverged, and closer to the
    # truth than standing still) beats one with fewer, the validation MSE deciding between
    # equals; -1 N = the scene's test horizon at the dataset's preset. A short training's
    # rollouts flicker between holding and leaving the domain from one validation to the next.
    select_rollout_steps: int = 0
    log_every: int = 1000
    checkpoint_every: int = 10_000

    def __post_init__(self):
        for f in dataclasses.fields(self):
            _check_field(f.name, f.type, getattr(self, f.name))
        for name in ("pushforward_steps", "pushforward_unrolls", "pushforward_probs"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        validate_pushforward(self.pushforward_steps, self.pushforward_unrolls, self.pushforward_probs)
        if self.model not in ("gns", "segnn"):
            raise ValueError(f"model must be 'gns' or 'segnn', got {self.model!r}")
        if self.variant not in ("baseline", "g"):
            raise ValueError(f"variant must be 'baseline' or 'g', got {self.variant!r}")
        if self.segnn_velocity_aggregate not in ("avg", "last"):
            raise ValueError(f"segnn_velocity_aggregate must be 'avg' or 'last', got {self.segnn_velocity_aggregate!r}")
        if self.wall_distance not in WALL_DISTANCES:
            raise ValueError(f"wall_distance must be one of {', '.join(WALL_DISTANCES)}, got {self.wall_distance!r}")
        if self.feature_periodicity not in FEATURE_PERIODICITY:
            raise ValueError(f"feature_periodicity must be one of {', '.join(FEATURE_PERIODICITY)}, got {self.feature_periodicity!r}")
        for name, lowest in _MINIMUM.items():
            v = getattr(self, name)
            if v is not None and v < lowest:
                fix = "pass --steps N >= 0 or fix step_max" if name == "step_max" else f"fix {name}"
                raise ValueError(f"TrainConfig {name} must be >= {lowest:g}, got {v!r}; {fix} in experiments/train.yaml")

    @property
    def max_unroll(self) -> int:
        return max(self.pushforward_unrolls)

    @property
    def window_length(self) -> int:
        return self.input_seq_length + 1 + self.max_unroll

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown TrainConfig keys: {sorted(unknown)}")
        return cls(**d)


def optimizer_settings(config: TrainConfig) -> tuple:
    """The optimiser's hashable settings (part of the jitted step's static key)."""
    return (config.lr_start, config.lr_decay_steps, config.lr_decay_rate, config.lr_end, config.lr_warmup_steps,
            config.weight_decay)  # fmt: skip


def learning_rate_schedule(lr_start: float, decay_steps: int, rate: float, end: float, warmup: int = 0) -> optax.Schedule:
    """Exponential decay from lr_start (LagrangeBench), after a linear warm-up from 0 when warmup > 0."""
    decay = optax.exponential_decay(init_value=lr_start, transition_steps=decay_steps, decay_rate=rate, end_value=end)
    if warmup <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, lr_start, warmup), decay], [warmup])


def make_optimizer(settings: tuple) -> optax.GradientTransformation:
    """adamw on the schedule of `optimizer_settings(config)`."""
    lr_start, decay_steps, rate, end, warmup, wd = settings
    return optax.adamw(learning_rate_schedule(lr_start, decay_steps, rate, end, warmup), weight_decay=wd)


# ---- loss --------------------------------------------------------------------------------------
def masked_mse(pred: jax.Array, target: jax.Array, particle_type: jax.Array, weight: jax.Array | None = None) -> jax.Array:
    """LagrangeBench `_mse` for one sample: Σ_dim (pred - target)², zero on kinematic particles
    (types -1, 1, 2), summed and divided by the number of non-kinematic particles. With `weight`
    (N,), the weighted mean over the non-kinematic particles."""
    moving = ~kinematic_mask(particle_type)
    err = jnp.where(moving, jnp.sum((pred - target) ** 2, axis=-1), 0.0)
    if weight is None:
        return jnp.sum(err) / jnp.maximum(jnp.sum(moving), 1)
    w = jnp.where(moving, weight, 0.0)
    return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1e-12)


def near_wall_weight(nbrs, particle_type: jax.Array, factor: float) -> jax.Array:
    """(N,) `factor` for a fluid (non-kinematic) particle with a kinematic (wall or lid) particle
    among its graph neighbours, else 1."""
    senders, receivers = nb.edges(nbrs)
    n = particle_type.shape[0]
    kin = jnp.concatenate([kinematic_mask(particle_type), jnp.zeros((1,), bool)])  # padding index n
    sees_wall = jnp.zeros((n + 1,), bool).at[receivers].max(kin[senders])[:n]
    return jnp.where(sees_wall & ~kin[:n], factor, 1.0)


# ---- jitted pieces (cached across Trainer instances with the same static setup) ----------------
@dataclass(frozen=True)
class _Static:
    model: Any  # GNS or SEGNN (flax modules)
    fcfg: FeatureConfig
    graph: nb.GraphSpec
    noise_std: float
    wall_loss_weight: float
    isl: int
    optimizer_key: tuple  # optimizer_settings(config)
    force: ForceTreatment


@functools.lru_cache(maxsize=16)
def _compiled(st: _Static):
    model, fcfg, isl = st.model, st.fcfg, st.isl
    disp, shift = st.graph.space()
    optimizer = make_optimizer(st.optimizer_key)

    step_static = StepStatic(model, fcfg, st.graph, st.force, isl)

    def graph_features(window, ptype, nbrs, stats):
        return case_step.graph_features(step_static, window, ptype, nbrs, stats)

    def prepare(params, stats, nbrs, pos, ptype, key, unroll):
        """One sample (N, W, dim) -> (features after the pushforward, target, loss weight, overflow)."""
        noisy = random_walk_noise(key, pos, ptype, st.noise_std, isl, shift_fn=shift)
        feats, nbrs_s = graph_features(noisy, ptype, nbrs, stats)
        weight = near_wall_weight(nbrs_s, ptype, st.wall_loss_weight)
        target = target_acceleration(noisy, stats, disp, isl, unroll)
        # _g: the force at the target's middle frame, the most recent (noisy) input after the unroll
        r_t = jax.lax.dynamic_index_in_dim(noisy, isl - 1 + unroll, axis=1, keepdims=False)
        target = st.force.subtract_from_normalized_target(target, r_t, stats)

        def body(_, carry):
            window, feats, nbrs_s = carry
            window = case_step.shift_window(window, case_step.predict_next(step_static, params, stats, feats, window, ptype))
            feats, nbrs_s = graph_features(window, ptype, nbrs_s, stats)
            return window, feats, nbrs_s

        # starts from the clean window (LagrangeBench), first features noisy
        _, feats, nbrs_s = jax.lax.fori_loop(0, unroll, body, (pos[:, :isl], feats, nbrs_s))
        return jax.lax.stop_gradient(feats), target, weight, nbrs_s.overflow  # which buffer ran short (bits)

    def batch_loss(params, feats, targets, weights, ptypes):
        # lax.map, not vmap: a vmapped model batches its gathers and segment sums, which XLA on
        # CPU runs several times slower (measured: 0.66 s of a 1.85 s GNS-10-128 step at batch 1)
        pred = jax.lax.map(lambda fp: model.apply(params, fp[0], fp[1])["acc"], (feats, ptypes))
        # LagrangeBench sums the per-sample gradients over the batch; we AVERAGE them on purpose
        # (the mean loss), so the step size does not depend on batch_size.
        if st.wall_loss_weight == 1.0:
            return jnp.mean(jax.vmap(masked_mse)(pred, targets, ptypes))
        return jnp.mean(jax.vmap(masked_mse)(pred, targets, ptypes, weights))

    @jax.jit
    def loss_and_grad(params, stats, nbrs, pos, ptypes, keys, unroll):
        feats, targets, weights, overflow = jax.lax.map(
            lambda args: prepare(params, stats, nbrs, *args, unroll), (pos, ptypes, keys)
        )
        loss, grads = jax.value_and_grad(batch_loss)(params, feats, targets, weights, ptypes)
        return loss, grads, jnp.bitwise_or.reduce(overflow)

    @jax.jit
    def train_step(params, opt_state, stats, nbrs, pos, ptypes, keys, unroll):
        loss, grads, overflow = loss_and_grad(params, stats, nbrs, pos, ptypes, keys, unroll)
        updates, new_opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), new_opt_state, loss, overflow

    @jax.jit
    def init_features(stats, nbrs, pos, ptype):
        feats, nbrs = graph_features(pos, ptype, nbrs, stats)
        return feats

    @jax.jit
    def rollout(params, stats, nbrs, traj, ptype):
        """traj (N, isl + n, dim): per-step MSE (n,) and overflow."""
        kin = kinematic_mask(ptype)[:, None]
        truth = jnp.moveaxis(traj[:, isl:], 1, 0)  # (n, N, dim)

        def step(carry, gt):
            window, nbrs_s = carry
            nxt, nbrs_s = case_step.model_step(step_static, params, stats, nbrs_s, window, ptype)
            nxt = jnp.where(kin, gt, nxt)
            window = case_step.shift_window(window, nxt)
            return (window, nbrs_s), jnp.mean(disp(nxt, gt) ** 2)

        (_, nbrs_s), mse = jax.lax.scan(step, (traj[:, :isl], nbrs), truth)
        return mse, nbrs_s.overflow

    return dict(optimizer=optimizer, loss_and_grad=loss_and_grad, train_step=train_step,
                init_features=init_features, rollout=rollout)  # fmt: skip


# ---- state and trainer -------------------------------------------------------------------------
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
        static = _Static(self.model, self.fcfg, self.graph, float(config.noise_std), float(config.wall_loss_weight), isl,
                         optimizer_settings(config), self.force)  # fmt: skip
        self.fns = _compiled(static)
        self.optimizer = self.fns["optimizer"]

        self.windows = train_windows([t.position.shape[0] for t in self.train_trajs], isl, config.max_unroll)
        if config.batch_size > len(self.windows):
            raise ValueError(f"batch_size {config.batch_size} exceeds the {len(self.windows)} training windows")
        if config.batch_size > 1 and len({t.position.shape[1] for t in self.train_trajs}) > 1:
            raise ValueError("batch_size > 1 needs the same particle count in every training trajectory")
        self.steps_per_epoch = len(self.windows) // config.batch_size  # drop_last
        self._valid = None
        self._eval_nbrs = None
        self._eval_first: dict[int, dict[str, int]] = {}  # validation chunk -> first frame's list capacity
        self._horizon_probe = None
        self.n_reallocations = 0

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
        sampler = PushforwardSampler(self.config.pushforward_steps, self.config.pushforward_unrolls,
                                     self.config.pushforward_probs, self.config.seed)  # fmt: skip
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
        self.n_reallocations += 1
        old = nb.capacity(state.nbrs)
        state.nbrs = nb.grow(self.graph, state.nbrs, self._last_input(batch), short=short)
        logger.warning("neighbour list overflow (%s, step %d): re-allocated %s -> %s, redoing the step",
                       what, state.step, old, nb.capacity(state.nbrs))  # fmt: skip

    def loss_and_grad(self, state: TrainState, batch: Batch, unroll: int = 0, keys=None):
        """(mean loss, gradient averaged over the batch) at state.params, re-allocating on overflow."""
        self._ensure_nbrs(state, batch)
        keys = self.step_keys(state.key, state.step, len(batch.positions)) if keys is None else keys
        for _ in range(MAX_REALLOCATIONS):
            loss, grads, overflow = self.fns["loss_and_grad"](
                state.params, self.stats, state.nbrs, batch.positions, batch.particle_type, keys, jnp.int32(unroll)
            )
            if not bool(overflow):
                return float(loss), grads
            self._grow(state, batch, "loss", int(overflow))
        raise RuntimeError(f"neighbour list still overflows after {MAX_REALLOCATIONS} re-allocations")

    def update(self, state: TrainState, batch: Batch, unroll: int) -> float:
        """One optimiser step in place (state.step += 1); on overflow re-allocate and redo it."""
        self._ensure_nbrs(state, batch)
        keys = self.step_keys(state.key, state.step, len(batch.positions))
        for _ in range(MAX_REALLOCATIONS):
            params, opt_state, loss, overflow = self.fns["train_step"](
                state.params, state.opt_state, self.stats, state.nbrs, batch.positions, batch.particle_type,
                keys, jnp.int32(unroll),
            )  # fmt: skip
            if not bool(overflow):
                state.params, state.opt_state = params, opt_state
                state.step += 1
                return float(loss)
            self._grow(state, batch, f"train, unroll {unroll}", int(overflow))
        raise RuntimeError(f"neighbour list still overflows after {MAX_REALLOCATIONS} re-allocations")

    # -- evaluation
    def valid_samples(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The first eval_n_trajs validation chunks, each cut to (N, isl + eval_rollout_steps, dim)."""
        if self._valid is None:
            isl, n = self.config.input_seq_length, self.config.eval_rollout_steps
            trajs = read_split(self.dataset_dir, "valid")
            shortest = min(t.position.shape[0] for t in trajs)
            if isl + n > shortest and shortest > isl:
                # a short validation split (e.g. the tiny 3D channel): validate on what it holds
                logger.warning("validation trajectories hold %d frames: validating on %d rollout steps instead of %d",
                               shortest, shortest - isl, n)  # fmt: skip
                n = shortest - isl
            chunks = eval_chunks([t.position.shape[0] for t in trajs], isl, n)
            if self.config.eval_n_trajs >= 0:
                chunks = chunks[: self.config.eval_n_trajs]
            self._valid = [
                (np.swapaxes(trajs[c.trajectory].position[c.start : c.start + isl + n], 0, 1),
                 np.asarray(trajs[c.trajectory].particle_type, np.int32))
                for c in chunks
            ]  # fmt: skip
        return self._valid

    def evaluate(self, params) -> float:
        """Mean over the validation chunks of the mean position MSE over the rollout steps; inf
        when a rollout clusters its particles (its neighbour list outgrows nb.COLLAPSE_FACTOR times
        its first frame's), which then scores as diverged instead of growing the list toward N^2."""
        isl = self.config.input_seq_length
        losses = []
        for i, (traj, ptype) in enumerate(self.valid_samples()):
            if i not in self._eval_first:  # the size each chunk's first frame needs, once per training
                self._eval_first[i] = nb.capacity(nb.allocate(self.graph, traj[:, isl - 1]))
            if self._eval_nbrs is None or self._eval_nbrs.reference_position.shape[0] != traj.shape[0]:
                self._eval_nbrs = nb.allocate(self.graph, traj[:, isl - 1])
            nbrs = self._eval_nbrs
            for _ in range(MAX_REALLOCATIONS):
                mse, overflow = self.fns["rollout"](params, self.stats, nbrs, traj, ptype)
                if not bool(overflow):
                    self._eval_nbrs = nbrs  # later validations start from the size that held
                    losses.append(float(jnp.mean(mse)))
                    break
                self.n_reallocations += 1
                # a clustering model overflows again soon: grow 2x (each new capacity recompiles the rollout)
                nbrs = nb.grow(self.graph, nbrs, traj[:, isl - 1], growth=2.0, short=int(overflow))
                if nb.outgrows(nbrs, self._eval_first[i]):
                    logger.warning("validation rollout %d clustered its particles (neighbour list > %gx its first "
                                   "frame's): scored as diverged", i, nb.COLLAPSE_FACTOR)  # fmt: skip
                    losses.append(math.inf)
                    break
                logger.warning("neighbour list overflow in evaluation: re-allocated, redoing the rollout")
            else:
                raise RuntimeError(f"neighbour list still overflows after {MAX_REALLOCATIONS} re-allocations")
        return float(np.mean(losses))

    def selection_horizon(self) -> int:
        """The rollout length of `select_rollout_steps` (0: selection by validation MSE alone)."""
        n = self.config.select_rollout_steps
        if n >= 0:
            return n
        preset = (self.metadata.get("bench") or {}).get("preset")
        if self.scene is None or preset is None:
            raise ValueError(f"{self.dataset_dir}: select_rollout_steps -1 needs the scene's test horizon, but the "
                             "metadata names no bench scene/preset; set select_rollout_steps to a step count")  # fmt: skip
        return self.scene.preset(preset).n_rollout_steps

    def horizon_outcomes(self, params) -> list[HorizonOutcome]:
        """Each of the first eval_n_trajs validation chunks rolled out without relaxation over
        `selection_horizon()` steps: diverged step, MSE, and the MSE of standing still."""
        from bench.evaluate import split_chunks
        from bench.rollout import Simulator

        if self._horizon_probe is None:
            n = self.selection_horizon()
            chunks = split_chunks(self.dataset_dir, "valid", self.config.input_seq_length, n, self.config.eval_n_trajs)
            self._horizon_probe = HorizonProbe(self.metadata, chunks, self.config.input_seq_length, n)
        return self._horizon_probe.outcomes(Simulator.from_trainer(self, params))

    # -- checkpoints
    def save(self, state: TrainState, folder: str | Path, extra: dict | None = None) -> Path:
        info = {"neighbor_capacity": nb.capacity(state.nbrs) if state.nbrs is not None else None,
                "best_val_loss": state.best_val_loss if math.isfinite(state.best_val_loss) else None,
                "best_step": state.best_step, "best_held": state.best_held, "dataset_dir": str(self.dataset_dir.resolve()),
                "scene": self.scene.name, "dim": int(self.metadata["dim"]), "eval_history": state.eval_history,
                "wall_s": state.wall_s, **(extra or {})}  # fmt: skip
        return save_checkpoint(folder, params=state.params, opt_state=state.opt_state, step=state.step,
                               jax_key=state.key, numpy_rng=state.sampler.state, config=self.config.to_dict(),
                               extra=info)  # fmt: skip

    def restore(self, folder: str | Path, batch: Batch | None = None) -> TrainState:
        """A state from a checkpoint, onto this trainer's pytree structure; the neighbour list gets
        the saved capacity exactly (built on the batch of the step it resumes at)."""
        raw = load_checkpoint(folder)
        theirs = (raw.config.get("model"), raw.config.get("variant"), raw.extra.get("scene"), raw.extra.get("dim"))
        ours = (self.config.model, self.config.variant, self.scene.name if self.scene else None, int(self.metadata["dim"]))
        if any(t is not None and o is not None and t != o for t, o in zip(theirs, ours)):
            raise ValueError(f"{folder}: a checkpoint of {_run_label(*theirs)}, this training is {_run_label(*ours)}; "
                             "move that checkpoint away or pass another --out")  # fmt: skip
        template = self.init_state()
        try:
            ckpt = load_checkpoint(folder, template.params, template.opt_state)
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{folder}: the checkpoint does not fit this training's model ({' '.join(str(e).split())}); "
                             "move it away or pass another --out") from None  # fmt: skip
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


# ---- the loop ----------------------------------------------------------------------------------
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
    # "diverged_at" where select_rollout_steps asks for them, and what `on_eval` returned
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
    """Train a GNS up to config.step_max steps; checkpoints in out_dir/latest/ (every
    checkpoint_every steps and at the end) and out_dir/best/ (best validation loss).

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


def _train_loop(trainer: Trainer, state: TrainState, config: TrainConfig, out_dir: Path, progress: bool,
                on_eval: Callable[[Trainer, int, Any], dict[str, Any]] | None = None) -> TrainResult:  # fmt: skip
    result = TrainResult(state.params, state.step, state.step, [], out_dir=out_dir)
    result.eval_history = state.eval_history  # the same list: validations of earlier calls first
    before_s = state.wall_s  # training time of the calls before this one
    t0 = time.perf_counter()

    def elapsed() -> float:
        return before_s + time.perf_counter() - t0 - outside_s

    outside_s = 0.0  # time spent in on_eval, not training
    eval_s = state.eval_history[-1]["eval_s"] if state.eval_history else 0.0  # time in validation (part of wall_s)
    t_log, s_log = t0, state.step
    bar = tqdm(total=config.step_max, initial=state.step, disable=not progress, desc="train", dynamic_ncols=True)
    saved_at = -1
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
                t_log, s_log = now, state.step
                bar.set_postfix(loss=f"{loss:.4g}", steps_s=f"{rate:.1f}")
                logger.info("step %d loss %.6g (%.1f steps/s)", state.step, loss, rate)
            if config.eval_every and state.step % config.eval_every == 0:
                t_eval = time.perf_counter()
                val = trainer.evaluate(state.params)
                held = 0
                entry = {"step": state.step, "val_loss": val}
                if trainer.selection_horizon():
                    outcomes = trainer.horizon_outcomes(state.params)
                    held = sum(o.held for o in outcomes)
                    entry.update(horizon=trainer.selection_horizon(), diverged_at=[o.diverged_at for o in outcomes],
                                 horizon_mse=[o.mse for o in outcomes], still_mse=[o.still_mse for o in outcomes])  # fmt: skip
                eval_s += time.perf_counter() - t_eval
                entry["wall_s"] = elapsed()
                entry["eval_s"] = eval_s
                if on_eval is not None:
                    t_cb = time.perf_counter()
                    entry.update(on_eval(trainer, state.step, state.params))
                    outside_s += time.perf_counter() - t_cb
                result.eval_history.append(entry)
                state.wall_s = elapsed()
                logger.info("step %d val/loss %.6g", state.step, val)
                if better_checkpoint(held, val, state.best_held, state.best_val_loss):
                    state.best_val_loss, state.best_step, state.best_held = val, state.step, held
                    trainer.save(state, out_dir / "best", {"val_loss": val})
            if config.checkpoint_every and state.step % config.checkpoint_every == 0:
                state.wall_s = elapsed()
                trainer.save(state, out_dir / "latest")
                saved_at = state.step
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
