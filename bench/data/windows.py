"""Samples of a split, as LagrangeBench's H5Dataset cuts them.

train: sliding windows of `input_seq_length + 1 + max_pushforward` frames, stride 1, so each
trajectory gives T - window + 1 samples.
valid/test: non-overlapping chunks of `input_seq_length + n_rollout_steps` frames,
T // chunk per trajectory; when only one chunk fits, the whole trajectory [0:T] is the sample
(how LagrangeBench evaluates full DAM rollouts of 395 steps).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Window:
    trajectory: int
    start: int
    stop: int  # exclusive


def train_windows(lengths: list[int], input_seq_length: int = 6, max_pushforward: int = 3) -> list[Window]:
    window = input_seq_length + 1 + max_pushforward
    short = [i for i, t in enumerate(lengths) if t < window]
    if short:
        raise ValueError(
            f"training windows need {window} frames (input {input_seq_length} + 1 target + {max_pushforward} "
            f"pushforward), but trajectory {short[0]} has {lengths[short[0]]}; use longer trajectories or fewer unrolls"
        )
    return [Window(i, s, s + window) for i, t in enumerate(lengths) for s in range(t - window + 1)]


def eval_chunks(lengths: list[int], input_seq_length: int = 6, n_rollout_steps: int = 20) -> list[Window]:
    chunk = input_seq_length + n_rollout_steps
    if n_rollout_steps < 1:
        raise ValueError(f"n_rollout_steps must be >= 1, got {n_rollout_steps}")
    windows = []
    for i, t in enumerate(lengths):
        n_split = t // chunk
        if n_split == 0:
            raise ValueError(
                f"an evaluation chunk needs {chunk} frames (input {input_seq_length} + {n_rollout_steps} rollout "
                "steps), "
                f"but trajectory {i} has {t}; lower n_rollout_steps to at most {t - input_seq_length}"
            )
        if n_split == 1:
            windows.append(Window(i, 0, t))
        else:
            windows.extend(Window(i, k * chunk, (k + 1) * chunk) for k in range(n_split))
    return windows
