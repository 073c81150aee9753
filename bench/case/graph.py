"""The model's neighbour graph: a cell list over the most recent input frame (LagrangeBench's).

Radius R = metadata["default_connectivity_radius"], skin 0 (every `update` rebuilds), self edges
included, capacity multiplier 1.25 (2.0 for walled scenes, as LagrangeBench's ldc/dam configs).
Edges: senders = idx[0] (the neighbour j), receivers = idx[1] (the centre i, ascending); padding
entries hold index N. The list is symmetric, so the edge set is the same either way round.

`allocate` is not jittable; `CellNeighborList.update` is, with the capacity fixed. On overflow the
caller grows the list with `grow` and redoes the step. A rollout whose list must grow past
COLLAPSE_FACTOR times what its first frame needs (`outgrows`) has clustered its particles: it is
diverged, not grown further (each size recompiles the rollout, and the sizes head for N^2 pairs).
A capacity can be restored exactly (`allocate(..., capacity=...)`), so a resumed run has the same
array shapes as the run it continues.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Callable

import jax.numpy as jnp
import numpy as np

from bench.data.metadata import box_size, periodic_axes
from bench.sph.cell_list import CELL_SHORT, PAIR_SHORT, CellListFns, CellNeighborList, bucket, bucket_cell_slots
from bench.sph.space import box_space

DEFAULT_MULTIPLIER = 1.25
WALLED_MULTIPLIER = 2.0
GROWTH = 1.25  # minimum growth of the pair buffer on an overflow
# a rollout's list grown past this factor of its first frame's (pairs, or particles in one cell)
# holds particles clustered far outside the weakly compressible band (density within ~1 %)
COLLAPSE_FACTOR = 8


@dataclass(frozen=True)
class GraphSpec:
    box: tuple[float, ...]
    periodic: tuple[bool, ...]
    cutoff: float
    capacity_multiplier: float

    def space(self) -> tuple[Callable, Callable]:
        return box_space(self.box, self.periodic)  # one function object per box (box_space caches)


def graph_spec(
    metadata: dict[str, Any], capacity_multiplier: float | None = None, periodic: tuple[bool, ...] | None = None
) -> GraphSpec:
    """Resolve the graph from metadata; multiplier 2.0 when an axis is walled (not periodic), else 1.25.
    `periodic` overrides the scene's axes (bench.data.metadata.model_periodicity)."""
    dim = metadata["dim"]
    periodic = tuple(bool(p) for p in (periodic if periodic is not None else periodic_axes(metadata))[:dim])
    if capacity_multiplier is None:
        capacity_multiplier = DEFAULT_MULTIPLIER if all(periodic) else WALLED_MULTIPLIER
    return GraphSpec(
        box=tuple(float(b) for b in box_size(metadata)[:dim]),
        periodic=periodic,
        cutoff=float(metadata["default_connectivity_radius"]),
        capacity_multiplier=float(capacity_multiplier),
    )


@functools.lru_cache(maxsize=None)
def graph_list_fns(spec: GraphSpec) -> CellListFns:
    displacement, _ = spec.space()
    return CellListFns(
        displacement,
        spec.box,
        spec.periodic,
        cutoff=spec.cutoff,
        skin=0.0,
        capacity_multiplier=spec.capacity_multiplier,
    )


def capacity(nbrs: CellNeighborList) -> dict[str, int]:
    return {"cell": int(nbrs.grid.cell_capacity), "pair": int(nbrs.grid.pair_capacity)}


def outgrows(nbrs: CellNeighborList, first: dict[str, int], factor: float = COLLAPSE_FACTOR) -> bool:
    """Does `nbrs` hold more than `factor` times the buffers `first` (the capacity of a list
    allocated on the rollout's first frame), in pairs or in slots per cell?"""
    now = capacity(nbrs)
    return now["pair"] > factor * first["pair"] or now["cell"] > factor * first["cell"]


def allocate(spec: GraphSpec, r, capacity: dict[str, int] | None = None) -> CellNeighborList:
    """A list built on positions r (N, dim). With `capacity`, exactly those buffer sizes (a restored
    run); an overflow then shows in `did_buffer_overflow` and is handled like any other."""
    nbrs = graph_list_fns(spec).allocate(np.asarray(r))
    return nbrs if capacity is None else _resized(nbrs, r, capacity)


def _resized(nbrs: CellNeighborList, r, capacity: dict[str, int]) -> CellNeighborList:
    """`nbrs` (a list of this graph) rebuilt on r with exactly the given buffer sizes."""
    grid = dataclasses.replace(nbrs.grid, cell_capacity=int(capacity["cell"]), pair_capacity=int(capacity["pair"]))
    n = np.asarray(r).shape[0]
    # placeholders of the new shapes (update's lax.cond needs both branches alike); skin 0: update rebuilds
    idx = jnp.full((2, grid.pair_capacity), n, jnp.int32)
    return dataclasses.replace(nbrs, grid=grid, idx=idx, overflow=jnp.zeros((), jnp.int32)).update(jnp.asarray(r))


def grow(
    spec: GraphSpec, old: CellNeighborList, r, growth: float = GROWTH, short: int | None = None
) -> CellNeighborList:
    """Re-allocate after an overflow from positions r, never smaller than `old` and at least what r
    needs. The buffer that overflowed (`short`, the list's `overflow` bits; both when None) grows to
    at least `growth` times its size (a cell: sqrt(growth), and one slot more), so repeated
    overflows terminate; the other keeps its size unless r needs more. Every new capacity
    recompiles what takes the list: rollouts grow by more than training steps.

    Growing only the short buffer matters when particles pile into a few cells (a model pushing
    fluid through a wall): growing both on every cell overflow leaves a rollout with many times
    the pairs it needs, and every padded pair is computed at each step."""
    fresh = graph_list_fns(spec).allocate(np.asarray(r))
    short = CELL_SHORT | PAIR_SHORT if not short else int(short)
    cell, pair = old.grid.cell_capacity, old.grid.pair_capacity
    if short & CELL_SHORT:
        cell = max(cell + 1, math.ceil(cell * math.sqrt(growth)))
    if short & PAIR_SHORT:
        pair = math.ceil(pair * growth)
    cap = {
        "cell": bucket_cell_slots(max(fresh.grid.cell_capacity, cell)),
        "pair": bucket(max(fresh.grid.pair_capacity, pair)),
    }
    return _resized(fresh, r, cap)  # from the list just built: a second allocation would count r's pairs again


def edges(nbrs: CellNeighborList):
    """(senders, receivers) = (idx[0], idx[1])."""
    return nbrs.idx[0], nbrs.idx[1]
