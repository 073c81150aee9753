"""The 3 dx neighbour lists of the dx-unit frame (bench.geometry.box.DxGeometry): the
relaxation's (kept between steps with a skin) and the density metrics' and renders' (allocated
per frame). Cutoff 3 dx: the quintic kernel's support with h = dx."""

from __future__ import annotations

import functools

from bench.geometry.box import DxGeometry
from bench.sph.cell_list import CellListFns
from bench.sph.space import box_space

CUTOFF = 3.0  # in dx
DEFAULT_SKIN = 0.5  # in dx


@functools.lru_cache(maxsize=64)
def relaxation_list_fns(
    geometry: DxGeometry, skin: float = DEFAULT_SKIN, capacity_multiplier: float = 1.25
) -> CellListFns:
    """The relaxation's 3 dx list: a half list (each pair once, bench/sph/pairs.py) from
    bench/sph/cell_list.py, which also handles particles that left a walled box (they are clipped
    into the border cells, not wrapped, so no pair is lost). One object per geometry: the list's
    functions are static data of jitted code, so rollouts share compilations."""
    displacement, _ = box_space(geometry.box, geometry.periodic)
    return CellListFns(displacement, geometry.box, geometry.periodic, CUTOFF, skin, capacity_multiplier, half=True)


@functools.lru_cache(maxsize=64)
def cell_list_fns(geometry: DxGeometry, skin: float = 0.0, capacity_multiplier: float = 1.25) -> CellListFns:
    """The 3 dx list from bench's cell list for any box: its allocation is compiled whole, where
    jax-md's runs dozens of eager operations, so it suits lists allocated once per frame or
    trajectory (metrics, renders)."""
    displacement, _ = box_space(geometry.box, geometry.periodic)
    return CellListFns(displacement, geometry.box, geometry.periodic, CUTOFF, skin, capacity_multiplier)
