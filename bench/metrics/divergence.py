"""When a rollout has diverged: the first step with a non-finite position, a fluid particle that
has left a walled domain, or a kinetic energy 100x above the ground truth's.

Leaving the domain: on a walled axis the dataset's bounds enclose the solver's N_WALL_LAYERS wall
layers, and the dataset stores only the innermost one, (N_WALL_LAYERS - 0.5) dx inside the bound
(bench and LagrangeBench datasets alike). A fluid particle more than LAYER_ALLOWANCE_DX dx beyond
that stored layer has passed through the wall and is where the solver had its outer wall layers:
out of the tank. The true flow stays on the fluid side of the stored layer (`bench datasets
validate` checks it with this same test), so a model that puts fluid there is no longer simulating
the scene, whatever its MSE says.

The energy test compares with the running maximum of the true energy (up to that step), not its
current value: in a decaying flow (TGV loses 99% of its energy over a cpu rollout) a model that
merely fails to dissipate would otherwise be called diverged; MSE_Ekin already scores that. 100x
the largest energy the true flow ever had is a blow-up.

A diverged rollout's metrics are reported up to that step and the rollout is flagged; it is never
averaged in as NaN.
"""

from __future__ import annotations

import numpy as np

from bench.scenes import N_WALL_LAYERS

ENERGY_FACTOR = 100.0
LAYER_ALLOWANCE_DX = 2.0  # in dx beyond the stored (innermost) wall layer
# the line of the wall test, in dx beyond the bounds: the stored layer lies N_WALL_LAYERS - 0.5 dx inside
# them, so this is 0.5 dx inside the bound (-0.5), where the solver's outermost wall layer was
OUTSIDE_MARGIN_DX = LAYER_ALLOWANCE_DX - (N_WALL_LAYERS - 0.5)


def outside_walls(frames: np.ndarray, lower, upper, periodic, dx: float, fluid: np.ndarray | None = None) -> np.ndarray:
    """Per frame of frames (..., N, dim): does a (fluid) particle lie more than LAYER_ALLOWANCE_DX dx
    beyond the stored wall layer on a walled axis, i.e. beyond the bounds `lower`, `upper` (the
    dataset's, enclosing N_WALL_LAYERS layers) by more than OUTSIDE_MARGIN_DX dx? Periodic axes never
    count; NaN positions count as inside (the non-finite test catches them). `fluid` (N,) bool
    restricts the test to those particles."""
    below, above = _beyond_walls(frames, lower, upper, periodic, dx, fluid)
    return (below | above).any(axis=(-2, -1))


def _beyond_walls(frames, lower, upper, periodic, dx: float, fluid) -> tuple[np.ndarray, np.ndarray]:
    """(below, above), each (..., N, dim) bool: the (fluid) particle lies beyond the lower / upper
    wall of that walled axis, by outside_walls' test."""
    frames = np.asarray(frames)
    walled = ~np.asarray(periodic, bool)
    margin = OUTSIDE_MARGIN_DX * float(dx)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    with np.errstate(invalid="ignore"):
        below, above = (frames < lower - margin) & walled, (frames > upper + margin) & walled
    if fluid is not None:
        keep = np.asarray(fluid, bool)[..., None]
        below, above = below & keep, above & keep
    return below, above


def walls_crossed(frame: np.ndarray, lower, upper, periodic, dx: float, fluid: np.ndarray | None = None) -> list[str]:
    """The walls that (fluid) particles of one frame (N, dim) lie beyond by outside_walls' test, as
    "x-" (the lower wall of axis x), "y+" (the upper wall of axis y), ...: where a rollout that left
    the domain left it."""
    below, above = _beyond_walls(frame, lower, upper, periodic, dx, fluid)
    names = "xyz"
    return [
        f"{names[a]}{sign}"
        for a in range(below.shape[-1])
        for sign, hit in (("-", below), ("+", above))
        if hit[:, a].any()
    ]


def first_diverged_step(
    pred: np.ndarray,
    lower,
    upper,
    periodic,
    dx: float,
    e_pred: np.ndarray | None = None,
    e_target: np.ndarray | None = None,
    energy_stride: int = 1,
    fluid: np.ndarray | None = None,
) -> int | None:
    """Index of the first diverged predicted frame of pred (T, N, dim), or None.

    e_pred/e_target: kinetic energies on the frame pairs (k, k+1), k = 0, s, 2s, ...; energy
    divergence at pair k marks frame k + 1. fluid (N,): the particles the wall test applies to
    (default all; kinematic particles follow the truth anyway).
    """
    pred = np.asarray(pred)
    t = pred.shape[0]
    bad = ~np.isfinite(pred).all(axis=(1, 2))
    bad |= outside_walls(pred, lower, upper, periodic, dx, fluid)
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
