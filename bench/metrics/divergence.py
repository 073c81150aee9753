"""When a rollout has diverged: the first step with a non-finite position, a particle far outside
the domain, or a kinetic energy 100x above the ground truth's.

The energy test compares with the running maximum of the true energy (up to that step), not its
current value: in a decaying flow (TGV loses 99% of its energy over a cpu rollout) a model that
merely fails to dissipate would otherwise be called diverged; MSE_Ekin already scores that. 100x
the largest energy the true flow ever had is a blow-up.

A diverged rollout's metrics are reported up to that step and the rollout is flagged; it is never
averaged in as NaN.
"""

from __future__ import annotations

import numpy as np

ENERGY_FACTOR = 100.0
OUTSIDE_MARGIN = 0.5  # in box lengths beyond a walled boundary


def first_diverged_step(pred: np.ndarray, lower, upper, periodic, e_pred: np.ndarray | None = None,
                        e_target: np.ndarray | None = None, energy_stride: int = 1) -> int | None:  # fmt: skip
    """Index of the first diverged predicted frame of pred (T, N, dim), or None.

    e_pred/e_target: kinetic energies on the frame pairs (k, k+1), k = 0, s, 2s, ...; energy
    divergence at pair k marks frame k + 1.
    """
    pred = np.asarray(pred)
    t = pred.shape[0]
    bad = ~np.isfinite(pred).all(axis=(1, 2))
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    walled = ~np.asarray(periodic, bool)
    if walled.any():
        span = upper - lower
        with np.errstate(invalid="ignore"):
            out = (pred < lower - OUTSIDE_MARGIN * span) | (pred > upper + OUTSIDE_MARGIN * span)
        bad |= (out & walled).any(axis=(1, 2))
    if e_pred is not None and e_target is not None:
        e_pred, e_target = np.asarray(e_pred), np.asarray(e_target)
        reference = np.maximum.accumulate(np.where(np.isfinite(e_target), e_target, 0.0)) if e_target.size else e_target
        with np.errstate(invalid="ignore"):
            hot = ~np.isfinite(e_pred) | (e_pred > ENERGY_FACTOR * np.maximum(reference, 1e-30))
        frames = np.arange(len(e_pred)) * energy_stride + 1
        for k in frames[hot]:
            if k < t:
                bad[k] = True
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None
