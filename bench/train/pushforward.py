"""Pushforward trick (LagrangeBench's `push_forward_sample_steps`).

At training step s, idx = #(steps < s); the unroll u is drawn from unrolls[:idx] with probabilities
proportional to probs[:idx]. With the defaults: only u=0 up to step 20000, then {0,1} as 18:2, ...

The draw uses a numpy Generator seeded from the run seed; one draw per training step (also while
only u=0 is possible), so its state after k steps is a function of (seed, k) and is checkpointed.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

DEFAULT_STEPS = (-1, 20000, 300000, 400000)
DEFAULT_UNROLLS = (0, 1, 2, 3)
DEFAULT_PROBS = (18, 2, 1, 1)
FIX = "fix them in experiments/train.yaml"
_STREAM = 1  # numpy seed [seed, _STREAM], apart from the data order's [seed, 0, epoch]


def validate_pushforward(steps: Sequence[int], unrolls: Sequence[int], probs: Sequence[float]) -> None:
    if not (len(steps) == len(unrolls) == len(probs)) or not steps:
        lengths = f"{len(steps)}/{len(unrolls)}/{len(probs)}"
        raise ValueError(
            "pushforward_steps/pushforward_unrolls/pushforward_probs need the same non-zero length, got "
            f"{lengths}; {FIX}"
        )
    if list(steps) != sorted(steps) or steps[0] >= 0:
        raise ValueError(f"pushforward_steps must be ascending and start below 0 (e.g. -1), got {list(steps)}; {FIX}")
    if any(u < 0 for u in unrolls) or any(p <= 0 for p in probs):
        raise ValueError(
            f"pushforward_unrolls must be >= 0 and pushforward_probs > 0, got {list(unrolls)} / {list(probs)}; {FIX}"
        )


class PushforwardSampler:
    def __init__(
        self,
        steps: Sequence[int] = DEFAULT_STEPS,
        unrolls: Sequence[int] = DEFAULT_UNROLLS,
        probs: Sequence[float] = DEFAULT_PROBS,
        seed: int = 0,
    ):
        validate_pushforward(steps, unrolls, probs)
        self.steps = np.asarray(steps)
        self.unrolls = np.asarray(unrolls, dtype=int)
        self.probs = np.asarray(probs, dtype=float)
        self.rng = np.random.default_rng([int(seed), _STREAM])

    def support(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(unrolls, probabilities) possible at `step`."""
        idx = int((self.steps < step).sum())
        idx = max(idx, 1)  # steps[0] < 0 <= step, so idx >= 1 for every real step
        p = self.probs[:idx]
        return self.unrolls[:idx], p / p.sum()

    def sample(self, step: int) -> int:
        unrolls, p = self.support(step)
        return int(self.rng.choice(unrolls, p=p))

    @property
    def state(self) -> dict:
        return self.rng.bit_generator.state

    @state.setter
    def state(self, value: dict) -> None:
        self.rng.bit_generator.state = value
