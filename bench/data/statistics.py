"""vel/acc normalisation statistics exactly as LagrangeBench's gen_dataset.py computes them.

Per-frame differences (position units per frame, not divided by dt), minimum image along the
periodic axes, fluid particles only. Each trajectory of every split (train, valid and test) gets
one mean over (time, particle); the dataset mean is the plain average of those, and the std the
square root of the average of the per-trajectory centred second moments. A std below 1e-7
becomes 1.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from bench.data.space import periodic_displacement
from bench.particle_types import FLUID

STD_FLOOR = 1e-7


def trajectory_moments(
    position: np.ndarray, particle_type: np.ndarray, box: np.ndarray, periodic: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(mean vel, mean vel², mean acc, mean acc²) over (time, fluid particle) of one trajectory."""
    r = np.asarray(position)[:, np.asarray(particle_type) == FLUID]
    if r.shape[1] == 0:
        raise ValueError("trajectory has no fluid particles (particle_type 0); statistics need fluid")
    if r.shape[0] < 3:
        raise ValueError(f"trajectory has {r.shape[0]} frames; acceleration statistics need at least 3")
    vel = periodic_displacement(r[1:], r[:-1], box, periodic)
    acc = vel[1:] - vel[:-1]
    return vel.mean((0, 1)), np.square(vel).mean((0, 1)), acc.mean((0, 1)), np.square(acc).mean((0, 1))


def normalization_statistics(
    trajectories: Iterable[tuple[np.ndarray, np.ndarray]], box: np.ndarray, periodic: np.ndarray
) -> dict[str, list[float]]:
    """vel_mean, vel_std, acc_mean, acc_std from (position, particle_type) pairs of all splits.

    One pass: the per-trajectory centred moment mean((v - m)²) equals mean(v²) - 2 m mean(v) + m²,
    so LagrangeBench's two passes reduce to one in float64.
    """
    moments = [trajectory_moments(p, t, box, periodic) for p, t in trajectories]
    if not moments:
        raise ValueError("no trajectories to compute statistics from")
    v1, v2, a1, a2 = (np.stack(m) for m in zip(*moments))
    vel_mean, acc_mean = v1.mean(0), a1.mean(0)
    vel_var = (v2 - 2 * vel_mean * v1 + vel_mean**2).mean(0)
    acc_var = (a2 - 2 * acc_mean * a1 + acc_mean**2).mean(0)
    vel_std = np.sqrt(np.maximum(vel_var, 0.0))
    acc_std = np.sqrt(np.maximum(acc_var, 0.0))
    vel_std = np.where(vel_std < STD_FLOOR, 1.0, vel_std)
    acc_std = np.where(acc_std < STD_FLOOR, 1.0, acc_std)
    return {
        "vel_mean": vel_mean.tolist(),
        "vel_std": vel_std.tolist(),
        "acc_mean": acc_mean.tolist(),
        "acc_std": acc_std.tolist(),
    }
