"""The wall layers a dataset left out, rebuilt from the one it stores.

The solver walls a tank with `n_layers` layers (bench.scenes.N_WALL_LAYERS: 3, the quintic
kernel's support of 3 dx), and the datasets (bench's and LagrangeBench's alike) keep only the
innermost one, (n_layers - 0.5) dx inside the bounds of each walled axis. Summed over that one
layer, the first fluid row has a truncated kernel (rho ~ 0.993 on a lattice, so a small suction),
and a fluid particle that reaches the layer finds nothing behind it to push it back.
`complete_wall_layers` extrudes the stored layer outwards, one dx at a time, to the solver's
n_layers layers (corners filled), for the relaxation's density and pressure.

Only the tank's walls are rebuilt: a stored wall particle counts as tank wall where it lies on the
stored layer's plane of a walled axis (found from the particles, `_stored_plane`). Obstacles
inside the tank (scene files' discs and boxes) keep their one stored layer.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

ON_PLANE_DX = 0.25  # a wall particle this close (in dx) to the stored layer's plane lies on it
SAME_SITE_DX = 0.25  # two wall particles this close are the same lattice site


def complete_wall_layers(
    walls: np.ndarray,
    lower,
    upper,
    periodic,
    dx: float,
    n_layers: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(ghosts (G, dim), source (G,)): the missing outer layers of the tank's walls, and for each
    ghost the index into `walls` (M, dim) of the stored particle it was extruded from (its type
    and prescribed velocity). A site already held by a stored particle or by another ghost is
    given once. No walled axis, or no wall particle on a stored plane: no ghosts."""
    walls = np.asarray(walls, dtype=np.float64)
    dim = walls.shape[1] if walls.ndim == 2 else len(lower)
    if walls.size == 0 or n_layers <= 1:
        return np.zeros((0, dim)), np.zeros(0, dtype=np.int64)
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    # per particle and axis: -1 on the lower stored plane, +1 on the upper, 0 elsewhere
    side = np.zeros(walls.shape, dtype=np.int64)
    for a in range(dim):
        if periodic[a]:
            continue
        for sign, bound in ((-1, lower[a]), (1, upper[a])):
            plane = _stored_plane(walls[:, a], bound, sign, dx, n_layers)
            if plane is not None:
                side[:, a] += np.where(np.abs(walls[:, a] - plane) < ON_PLANE_DX * dx, sign, 0)
    ghosts, source = [], []
    for i in np.flatnonzero((side != 0).any(axis=1)):
        axes = np.flatnonzero(side[i])
        for steps in itertools.product(range(n_layers), repeat=len(axes)):
            if not any(steps):
                continue
            g = walls[i].copy()
            g[axes] += side[i, axes] * np.asarray(steps) * dx
            ghosts.append(g)
            source.append(i)
    if not ghosts:
        return np.zeros((0, dim)), np.zeros(0, dtype=np.int64)
    ghosts, source = np.asarray(ghosts), np.asarray(source, dtype=np.int64)
    # drop sites the stored layer already holds (a stored row that runs into the corner), then
    # keep one ghost per site (a corner reached from two walls)
    d, _ = cKDTree(walls).query(ghosts, k=1, distance_upper_bound=SAME_SITE_DX * dx)
    keep = ~np.isfinite(d)
    ghosts, source = ghosts[keep], source[keep]
    tree = cKDTree(ghosts)
    first = np.ones(len(ghosts), bool)
    for a, b in sorted(tree.query_pairs(SAME_SITE_DX * dx)):
        if first[a]:
            first[b] = False
    return ghosts[first], source[first]


def _stored_plane(coord: np.ndarray, bound: float, sign: int, dx: float, n_layers: int) -> float | None:
    """Where the stored layer of one wall lies along its axis: the coordinate most wall particles
    within n_layers dx of the bound share (a wall's own row outnumbers the few corner particles of
    the walls across it). Not at a fixed inset: a tank whose length is no multiple of dx (DAM)
    leaves its far wall's layer off the (n_layers - 0.5) dx line. None: no wall near that bound."""
    near = coord[np.abs(coord - bound) < (n_layers + 0.5) * dx]
    if near.size == 0:
        return None
    site_of = np.round(near / (ON_PLANE_DX * dx)).astype(np.int64)
    sites, counts = np.unique(site_of, return_counts=True)
    # ties go to the site nearest the fluid (the innermost)
    best = sites[counts == counts.max()]
    site = best.max() if sign < 0 else best.min()
    return float(near[site_of == site].mean())
