"""A training's configuration: the learned simulator's settings (bench.case.config.CaseConfig)
and what training adds, the optimiser, the data, the pushforward, validation and checkpoints."""

from __future__ import annotations

from dataclasses import dataclass

from bench.case.config import CaseConfig, check_minimum
from bench.train.pushforward import DEFAULT_PROBS, DEFAULT_STEPS, DEFAULT_UNROLLS, validate_pushforward

# the lowest value of the numeric training fields that have one (0 disables the *_every ones)
_MINIMUM = {
    "lr_start": 0,
    "lr_decay_steps": 1,
    "lr_warmup_steps": 0,
    "lr_decay_rate": 0,
    "lr_end": 0,
    "weight_decay": 0,
    "wall_loss_weight": 1,
    "batch_size": 1,
    "step_max": 0,
    "eval_every": 0,
    "eval_n_trajs": -1,
    "eval_rollout_steps": 1,
    "select_rollout_steps": -1,
    "log_every": 0,
    "checkpoint_every": 0,
}


@dataclass(frozen=True)
class TrainConfig(CaseConfig):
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
    # the one-step loss of a fluid particle with a wall particle among its graph neighbours counts
    # this many times (1: LagrangeBench's plain mean); a short training then sees the walls'
    # restoring response, which a rollout needs, in more than the few near-wall samples it has
    wall_loss_weight: float = 1.0
    batch_size: int = 1
    step_max: int = 500_000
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
    # more of them holding the horizon (bench.horizon: never diverged, and closer to the truth
    # than standing still) beats one with fewer, the validation MSE deciding between equals;
    # -1 N = the scene's test horizon at the dataset's preset. A short training's rollouts flicker
    # between holding and leaving the domain from one validation to the next.
    select_rollout_steps: int = 0
    # the share of step_max before which validations skip those rollouts and count as holding
    # none (the validation MSE still ranks them): a short training's early checkpoints are rarely
    # the ones kept, and over a long horizon the rollouts of a model that clusters its particles
    # can cost as much as the training steps between two validations (docs/verdict.md)
    select_rollouts_from: float = 0.0
    log_every: int = 1000
    checkpoint_every: int = 10_000

    def __post_init__(self):
        super().__post_init__()
        for name in ("pushforward_steps", "pushforward_unrolls", "pushforward_probs"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        validate_pushforward(self.pushforward_steps, self.pushforward_unrolls, self.pushforward_probs)
        check_minimum(type(self).__name__, self, _MINIMUM)
        if not 0.0 <= self.select_rollouts_from <= 1.0:
            raise ValueError(
                f"{type(self).__name__}: select_rollouts_from={self.select_rollouts_from} is a share of "
                "step_max; give one from 0 (every validation runs the selection rollouts) to 1 (the last)"
            )

    @property
    def max_unroll(self) -> int:
        return max(self.pushforward_unrolls)

    @property
    def window_length(self) -> int:
        return self.input_seq_length + 1 + self.max_unroll
