"""Displacements with the minimum image along periodic axes only (numpy, for data statistics)."""

from __future__ import annotations

import numpy as np


def periodic_displacement(a: np.ndarray, b: np.ndarray, box: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """a - b, wrapped into [-box/2, box/2) along the axes where `periodic` is True."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    wrapped = np.mod(d + box / 2, box) - box / 2
    return np.where(np.asarray(periodic, dtype=bool), wrapped, d)
