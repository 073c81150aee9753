"""The cell-list neighbour list of the solver, the relaxation, the model graphs and the metrics.

jax-md's cell list needs at least three cells of size (cutoff + skin) along every axis and
otherwise falls back to all N² pairs. The 3D channel and cavity (z = 0.5 = 6 dx at the cpu
preset) have one or two. Here the neighbouring cells along each axis are deduplicated instead
(one cell: itself; two cells: both), so any box works with the same O(N) search. Its build is
also cheaper than jax-md's on a CPU (the candidates' distances axis by axis, the pairs gathered
by a search rather than scattered).

The list has jax-md's sparse layout and interface: `idx` is (2, capacity) holding (j, i) with
i ascending and padding index N (with `half`, only the pairs with j < i, as jax-md's
OrderedSparse); `update(r)` rebuilds only when a particle moved more than half
the skin since the last build; `did_buffer_overflow` is set when a cell or the pair buffer was
too small, and the caller must re-allocate. `overflow` says which (CELL_SHORT | PAIR_SHORT), so
the caller grows only that buffer: padded pairs cost as much as real ones, and particles piling
into one cell must not inflate the pair buffer.
"""

from __future__ import annotations

import dataclasses
import itertools
import weakref
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.sph.space import minimum_image

CELL_SHORT = 1  # bits of CellNeighborList.overflow: a cell held more particles than its slots
PAIR_SHORT = 2  # more pairs within the cutoff than the pair buffer holds


@dataclasses.dataclass(frozen=True)
class CellGrid:
    n_cells: tuple[int, ...]
    cell_size: tuple[float, ...]
    offsets: tuple[tuple[int, ...], ...]  # deduplicated neighbour-cell offsets
    periodic: tuple[bool, ...]
    cutoff: float  # cutoff + skin
    skin: float
    cell_capacity: int
    pair_capacity: int
    half: bool = False  # each unordered pair once (j < i), no self pairs: jax-md's OrderedSparse
    box: tuple[float, ...] = ()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CellNeighborList:
    idx: jax.Array
    reference_position: jax.Array
    overflow: jax.Array  # int32 bit mask of CELL_SHORT / PAIR_SHORT, sticky until re-allocation
    grid: CellGrid = dataclasses.field(metadata=dict(static=True))
    displacement: Callable = dataclasses.field(metadata=dict(static=True))

    @property
    def did_buffer_overflow(self) -> jax.Array:
        return self.overflow != 0

    def update(self, r: jax.Array) -> "CellNeighborList":
        r = jnp.asarray(r, dtype=self.reference_position.dtype)
        d = self.displacement(r, self.reference_position)
        moved = jnp.max(jnp.sum(d * d, axis=-1)) > (0.5 * self.grid.skin) ** 2

        def rebuild(_):
            idx, overflow = _build(r, self.grid)
            return idx, r, overflow | self.overflow

        def keep(_):
            return self.idx, self.reference_position, self.overflow

        idx, ref, overflow = jax.lax.cond(moved | (self.grid.skin == 0.0), rebuild, keep, None)
        return dataclasses.replace(self, idx=idx, reference_position=ref, overflow=overflow)


def _axis_offsets(n: int, periodic: bool) -> list[int]:
    if not periodic or n >= 3:
        return [-1, 0, 1]
    return list(range(n))  # 1 cell: itself; 2 cells: both, each once


def bucket(n: int) -> int:
    """n rounded up to m * 2^e with 8 <= m < 16 (at most 12.5% more): buffer sizes from nearby
    frames then coincide, and everything compiled for one list's shapes is reused by the next."""
    n = int(n)
    if n <= 16:
        return max(n, 1)
    e = n.bit_length() - 4
    return -(-n >> e) << e


def bucket_cell_slots(n: int) -> int:
    """A cell's slot count rounded up to a multiple of 4 (below 32; `bucket` above), for the same
    reason as `bucket`: occupancies of nearby frames differ by a particle or two."""
    n = int(n)
    return 4 * -(-n // 4) if n < 32 else bucket(n)


def make_grid(
    box, periodic, cutoff: float, skin: float, cell_capacity: int, pair_capacity: int, half: bool = False
) -> CellGrid:
    box = np.asarray(box, dtype=float)
    reach = cutoff + skin
    n = tuple(max(1, int(np.floor(b / reach))) for b in box)
    size = tuple(float(b / k) for b, k in zip(box, n))
    offsets = tuple(itertools.product(*(_axis_offsets(k, p) for k, p in zip(n, periodic))))
    return CellGrid(
        n,
        size,
        offsets,
        tuple(bool(p) for p in periodic),
        reach,
        skin,
        cell_capacity,
        pair_capacity,
        half,
        tuple(float(b) for b in box),
    )


def _cells(r, grid: CellGrid):
    n = jnp.asarray(grid.n_cells)
    c = jnp.floor(r / jnp.asarray(grid.cell_size)).astype(jnp.int32)
    return jnp.clip(c, 0, n - 1)


def _flat(c, n_cells):
    flat = jnp.zeros(c.shape[:-1], jnp.int32)
    for axis in range(len(n_cells) - 1, -1, -1):
        flat = flat * n_cells[axis] + c[..., axis]
    return flat


def _candidates(r, grid: CellGrid):
    """Candidate partners j (N, K*C) from the neighbouring cells, padded with N, and which are
    within the cutoff; plus whether a cell held more particles than its capacity."""
    r = jnp.asarray(r)
    n_particles = r.shape[0]
    n_cells = grid.n_cells
    total = int(np.prod(n_cells))
    cells = _cells(r, grid)
    cell_id = _flat(cells, n_cells)
    order = jnp.argsort(cell_id)
    sorted_ids = cell_id[order]
    start = jnp.searchsorted(sorted_ids, jnp.arange(total), side="left")
    count = jnp.searchsorted(sorted_ids, jnp.arange(total), side="right") - start
    cell_overflow = jnp.max(count) > grid.cell_capacity

    offsets = jnp.asarray(grid.offsets, jnp.int32)  # (K, dim)
    neighbour = cells[:, None, :] + offsets[None]  # (N, K, dim)
    n = jnp.asarray(n_cells)
    periodic = jnp.asarray(grid.periodic)
    inside = jnp.all(periodic | ((neighbour >= 0) & (neighbour < n)), axis=-1)
    neighbour = jnp.where(periodic, jnp.mod(neighbour, n), jnp.clip(neighbour, 0, n - 1))
    nid = _flat(neighbour, n_cells)  # (N, K)
    slot = jnp.arange(grid.cell_capacity)
    k = start[nid][..., None] + slot  # (N, K, C)
    valid = inside[..., None] & (slot < count[nid][..., None])
    j = order[jnp.clip(k, 0, n_particles - 1)]
    j = jnp.where(valid, j, n_particles).reshape(n_particles, -1)
    # the distance axis by axis: gathers and arithmetic on (N, K*C) planes vectorise, where
    # (N, K*C, dim) rows of 2 or 3 do not (far slower on a CPU); the minimum image is
    # box_space's, along the periodic axes
    j_safe = jnp.minimum(j, n_particles - 1)
    d2 = jnp.zeros(j.shape, r.dtype)
    for axis, (length, wrapped) in enumerate(zip(grid.box, grid.periodic)):
        x = r[:, axis]
        d = x[:, None] - x[j_safe]
        if wrapped:
            d = minimum_image(d, length)
        d2 = d2 + d * d
    close = (d2 < grid.cutoff**2) & (j < n_particles)
    if grid.half:
        close = close & (j < jnp.arange(n_particles)[:, None])
    return j, close, cell_overflow


def _build(r, grid: CellGrid):
    n_particles = r.shape[0]
    j, close, cell_overflow = _candidates(r, grid)
    flat_close = close.reshape(-1)
    count = jnp.cumsum(flat_close.astype(jnp.int32))  # close candidates up to and including each
    n_pairs = count[-1]
    # pair p is the (p+1)-th close candidate: a search, then gathers. Scattering every candidate
    # to its slot instead costs ~2.5x the whole build on a CPU (the scatter input is 15x the list)
    source = jnp.searchsorted(count, jnp.arange(1, grid.pair_capacity + 1, dtype=jnp.int32), side="left")
    filled = source < flat_close.shape[0]
    source = jnp.minimum(source, flat_close.shape[0] - 1)
    idx_i = jnp.where(filled, source // close.shape[1], n_particles).astype(jnp.int32)
    idx_j = jnp.where(filled, j.reshape(-1)[source], n_particles).astype(jnp.int32)
    overflow = jnp.where(cell_overflow, CELL_SHORT, 0) | jnp.where(n_pairs > grid.pair_capacity, PAIR_SHORT, 0)
    return jnp.stack([idx_j, idx_i]), overflow.astype(jnp.int32)


def _count_pairs(r, grid: CellGrid) -> jax.Array:
    """The number of pairs within the cutoff, without a pair buffer (sizes `allocate`'s)."""
    return jnp.sum(_candidates(r, grid)[1])


# Allocation runs outside any jit; compiled whole, each new shape costs one compilation instead of
# one per jnp operation (the tiny chain compiled ~50 small executables per allocation).
_build_jit = jax.jit(_build, static_argnums=1)
_count_pairs = jax.jit(_count_pairs, static_argnums=1)


_INSTANCES: "weakref.WeakSet[CellListFns]" = weakref.WeakSet()


def forget_buffer_sizes() -> None:
    """Every cell list of the process forgets the buffer sizes of its earlier allocations."""
    for fns in list(_INSTANCES):
        fns.forget_sizes()


class CellListFns:
    """`allocate` / `update` like jax-md's NeighborListFns.

    An allocation reuses the buffer sizes of the previous one for the same particle count when
    they hold the new frame and are less than twice what it needs: consumers of the list
    compile once per shape. Padding adds no pair, but a buffer of another length can change the
    order of floating-point sums (a float32 training drifts ~1e-4 in 60 steps), so the harness
    calls `forget_buffer_sizes` before every task: a run's sizes depend on its own inputs only,
    not on what ran before it in the process.
    """

    def __init__(
        self,
        displacement,
        box,
        periodic,
        cutoff: float,
        skin: float,
        capacity_multiplier: float = 1.25,
        half: bool = False,
    ):
        self.displacement = displacement
        self.half = half
        self.box = np.asarray(box, dtype=float)
        self.periodic = tuple(periodic)
        self.cutoff = cutoff
        self.skin = skin
        self.capacity_multiplier = capacity_multiplier
        self._last_grid: dict[int, CellGrid] = {}  # particle count -> grid of the last allocation
        _INSTANCES.add(self)

    def forget_sizes(self) -> None:
        """The next allocation sizes its buffers from its own frame, as on a new object."""
        self._last_grid.clear()

    def allocate(self, r, extra_capacity: int = 0) -> CellNeighborList:
        r_np = np.asarray(r)
        n = len(r_np)
        probe = make_grid(self.box, self.periodic, self.cutoff, self.skin, 1, 1, self.half)
        cells = np.clip(np.floor(r_np / np.asarray(probe.cell_size)).astype(int), 0, np.asarray(probe.n_cells) - 1)
        _, occupancy = np.unique(cells, axis=0, return_counts=True)
        cell_need = int(np.ceil(occupancy.max() * self.capacity_multiplier)) + 1
        last = self._last_grid.get(n)
        reuse_cells = last is not None and cell_need <= last.cell_capacity < 2 * cell_need
        grid = (
            last
            if reuse_cells
            else make_grid(self.box, self.periodic, self.cutoff, self.skin, bucket_cell_slots(cell_need), 1, self.half)
        )
        n_pairs = int(_count_pairs(jnp.asarray(r), dataclasses.replace(grid, pair_capacity=1)))
        pair_need = int(n_pairs * self.capacity_multiplier) + n * extra_capacity
        if not (reuse_cells and pair_need <= last.pair_capacity < 2 * pair_need):
            grid = dataclasses.replace(grid, pair_capacity=bucket(pair_need))
        self._last_grid[n] = grid
        idx, overflow = _build_jit(jnp.asarray(r), grid)
        return CellNeighborList(idx, jnp.asarray(r), overflow, grid, self.displacement)
