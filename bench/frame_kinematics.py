"""Velocities of stored frames: backward finite differences over one stored frame.

One stored frame is dt * write_every of physical time (the solver writes every `write_every`-th
step; LagrangeBench and bench/metrics/kinetic_energy.py use the same interval). Differences take
the minimum image on periodic axes, so a particle that wraps around the box does not show a
jump of one box length.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.data.metadata import box_size, periodic_axes


def frame_time(metadata: dict[str, Any]) -> float:
    """Physical time between two stored frames: dt * write_every."""
    return float(metadata["dt"]) * float(metadata["write_every"])


def frame_velocities(frames: np.ndarray, before: np.ndarray, metadata: dict[str, Any]) -> np.ndarray:
    """frames (T, N, dim) and the frame before the first (N, dim) -> velocities (T, N, dim), float64.

    v_t = (x_t - x_{t-1}) / (dt * write_every), with x_{-1} = `before`; NaN where a position is not
    finite.
    """
    frames = np.asarray(frames, np.float64)
    previous = np.concatenate([np.asarray(before, np.float64)[None], frames[:-1]], axis=0)
    dim = frames.shape[-1]
    box = box_size(metadata)[:dim]
    periodic = np.asarray(periodic_axes(metadata)[:dim], bool)
    with np.errstate(invalid="ignore"):
        d = frames - previous
        d = np.where(periodic, np.mod(d + box / 2, box) - box / 2, d)
    return d / frame_time(metadata)
