"""Chamfer distance: mean nearest-neighbour distance from each cloud to the other, summed.

mean_{y in target} min_x |x - y| + mean_{x in pred} min_y |x - y| (Euclidean, not squared), with a
KD-tree. Periodic axes use the minimum image (the authors' metric ignores periodicity, so a
particle that crossed the seam counted as a full box length off). A shift by d gives 2|d|.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def chamfer_distance(pred: np.ndarray, target: np.ndarray, lower, box, periodic) -> float:
    pred = np.asarray(pred, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    lower = np.asarray(lower, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    periodic = np.asarray(periodic, dtype=bool)
    both = np.concatenate([pred, target]) - lower
    lo, hi = both.min(axis=0), both.max(axis=0)
    size = np.where(periodic, box, 3.0 * (hi - lo) + 1.0)
    shift = np.where(periodic, 0.0, -lo)

    def place(p):
        q = p - lower + shift
        q = np.where(periodic, np.mod(q, box), q)
        return np.minimum(q, np.nextafter(size, 0))  # mod can return exactly L in floating point

    a, b = place(pred), place(target)
    d_ab, _ = cKDTree(b, boxsize=size).query(a)
    d_ba, _ = cKDTree(a, boxsize=size).query(b)
    return float(d_ab.mean() + d_ba.mean())
