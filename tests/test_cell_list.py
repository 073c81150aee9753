import numpy as np
import pytest
from scipy.spatial import cKDTree

from bench.sph.cell_list import CellListFns
from bench.sph.space import box_space


def pair_set(idx, n):
    j, i = np.asarray(idx)
    keep = i < n
    return set(zip(i[keep].tolist(), j[keep].tolist()))


def reference_pairs(r, box, periodic, cutoff):
    boxsize = np.where(periodic, box, 1e9)
    tree = cKDTree(np.where(periodic, np.mod(r, box), r), boxsize=boxsize)
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    n = len(r)
    out = {(a, a) for a in range(n)}
    out |= {(int(a), int(b)) for a, b in pairs} | {(int(b), int(a)) for a, b in pairs}
    return out


@pytest.mark.parametrize(
    "box,periodic",
    [
        ((1.0, 2.0, 0.5), (True, True, True)),  # z holds 1 cell of cutoff + skin
        ((1.5, 1.5, 0.5), (False, False, True)),  # walled x, y; thin periodic z
        ((1.0, 0.6), (True, True)),  # 2 cells along y
        ((3.0, 2.0), (False, True)),
    ],
)
@pytest.mark.parametrize("half", [False, True])
def test_same_pairs_as_kdtree(box, periodic, half):
    rng = np.random.default_rng(0)
    box = np.asarray(box)
    n = 600
    r = rng.uniform(0, 1, (n, len(box))) * box
    cutoff, skin = 0.25, 0.04
    disp, _ = box_space(box, periodic)
    fns = CellListFns(disp, box, periodic, cutoff, skin, half=half)

    def reference(r):
        full = reference_pairs(r, box, np.asarray(periodic), cutoff + skin)
        return {(a, b) for a, b in full if b < a} if half else full  # a half list: j < i only

    nbrs = fns.allocate(r)
    assert not bool(nbrs.did_buffer_overflow)
    got = pair_set(nbrs.idx, n)
    # the list holds every pair within cutoff + skin, and nothing beyond it
    assert got == reference(r)
    if half:
        assert 2 * len(got) + n == len(reference_pairs(r, box, np.asarray(periodic), cutoff + skin))
    i = np.asarray(nbrs.idx[1])
    assert np.all(np.diff(i) >= 0), "i must be sorted for sorted segment sums"
    # after a small move the list is kept; after a large one it is rebuilt and still exact
    small = nbrs.update(r + skin / 4)
    assert pair_set(small.idx, n) == got
    moved = np.where(
        periodic,
        np.mod(r + rng.normal(0, 0.05, r.shape), box),
        np.clip(r + rng.normal(0, 0.05, r.shape), 0, box - 1e-9),
    )
    rebuilt = nbrs.update(moved)
    if not bool(rebuilt.did_buffer_overflow):
        assert pair_set(rebuilt.idx, n) == reference(moved)


def test_overflow_is_flagged():
    rng = np.random.default_rng(1)
    box = np.array([1.0, 1.0])
    r = rng.uniform(0, 1, (400, 2))
    disp, _ = box_space(box, (True, True))
    fns = CellListFns(disp, box, (True, True), 0.2, 0.0, capacity_multiplier=1.0)
    nbrs = fns.allocate(r)
    crowded = 0.5 + 0.3 * (r - 0.5)
    assert bool(nbrs.update(crowded).did_buffer_overflow)


def test_bucket_rounds_up_by_at_most_an_eighth():
    from bench.sph.cell_list import bucket, bucket_cell_slots

    for n in range(1, 200):
        assert n <= bucket_cell_slots(n) <= n + 3 or bucket_cell_slots(n) == bucket(n)

    for n in list(range(1, 300)) + [1000, 4097, 12345, 10**6 + 1]:
        b = bucket(n)
        assert n <= b <= max(16, 1.125 * n + 1), (n, b)
        assert bucket(b) == b  # a bucket is its own bucket: grown lists stay on the grid
    assert len({bucket(n) for n in range(1000, 1100)}) <= 2


def test_nearby_frames_share_a_list_shape_and_its_compilation():
    """Allocations on two perturbed copies of a lattice give the same buffers, so code compiled
    for the first list runs the second without recompiling (each capacity was a new compile)."""
    import jax
    import jax.numpy as jnp

    box = np.array([1.0, 1.0])
    g = (np.arange(40) + 0.5) / 40
    lattice = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    rng = np.random.default_rng(1)
    disp, _ = box_space(box, (True, True))
    fns = CellListFns(disp, box, (True, True), cutoff=3 / 40, skin=0.0)
    a = fns.allocate(np.mod(lattice + rng.normal(0, 0.02 / 40, lattice.shape), 1.0))
    b = fns.allocate(np.mod(lattice + rng.normal(0, 0.05 / 40, lattice.shape), 1.0))
    assert a.grid == b.grid and a.idx.shape == b.idx.shape

    @jax.jit
    def n_pairs(nbrs):
        return jnp.sum(nbrs.idx[1] < len(lattice))

    assert int(n_pairs(a)) > 0 and int(n_pairs(b)) > 0
    assert n_pairs._cache_size() == 1


def _spread_and_piled(n: int = 200, piled: int = 14):
    """A spread 2D configuration, and the same with `piled` particles moved into one cell apart
    from the others: the cell overflows, the pair count stays within the 1.25x headroom."""
    rng = np.random.default_rng(3)
    r = rng.uniform(0.0, 1.0, (n, 2))
    r = r[np.argsort(r[:, 0])]
    far = np.array([0.92, 0.95])  # the pile: x 0.92 ... 0.985, inside cell (9, 9)
    r = r[np.linalg.norm(r - far, axis=1) > 0.25][: n - piled]  # keep the pile's corner empty
    pile = far + 0.005 * np.arange(piled)[:, None] * np.array([[1.0, 0.0]])
    spread = np.concatenate([r, rng.uniform(0.1, 0.6, (piled, 2))])
    return spread, np.concatenate([r, pile])


def test_overflow_says_which_buffer_ran_short():
    from bench.sph.cell_list import CELL_SHORT, PAIR_SHORT

    box = np.array([1.0, 1.0])
    disp, _ = box_space(box, (False, False))
    fns = CellListFns(disp, box, (False, False), 0.1, 0.0)
    spread, piled = _spread_and_piled()
    nbrs = fns.allocate(spread)
    assert int(nbrs.overflow) == 0
    assert int(nbrs.update(piled).overflow) == CELL_SHORT
    dense = 0.5 + 0.2 * (spread - 0.5)  # everything within a few cutoffs: many more pairs per cell
    assert int(nbrs.update(dense).overflow) & PAIR_SHORT
    # sticky: a later frame that fits does not clear the flag of an earlier one
    assert int(nbrs.update(piled).update(spread).overflow) == CELL_SHORT


def test_graph_grow_enlarges_only_the_buffer_that_ran_short():
    from bench.case import graph as nb

    spec = nb.GraphSpec(box=(1.0, 1.0), periodic=(False, False), cutoff=0.1, capacity_multiplier=1.25)
    spread, piled = _spread_and_piled()
    old = nb.allocate(spec, spread)
    short = int(old.update(piled).overflow)
    grown = nb.grow(spec, old, piled, growth=1.5, short=short)
    assert grown.grid.cell_capacity > old.grid.cell_capacity
    assert grown.grid.pair_capacity == old.grid.pair_capacity  # before: grown 1.5x with the cells
    assert not bool(grown.update(piled).did_buffer_overflow)
    assert pair_set(grown.update(piled).idx, len(piled)) == reference_pairs(piled, np.ones(2), np.zeros(2, bool), 0.1)
    # without the bits (an overflow seen elsewhere, e.g. inside a jitted rollout) both grow
    both = nb.grow(spec, old, piled, growth=1.5)
    assert both.grid.pair_capacity >= 1.5 * old.grid.pair_capacity
    assert both.grid.cell_capacity > old.grid.cell_capacity
