"""Displacement and shift with the minimum image along periodic axes only (jax-md style pair)."""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


def box_space(box, periodic) -> tuple[Callable, Callable]:
    """(displacement_fn, shift_fn) for a box periodic along the axes where `periodic` is True.

    Unlike jax-md's `space.periodic`, walled axes are not wrapped: a particle that leaves the
    domain there stays outside, where the solver's domain check finds it.

    A concrete box gives the same two function objects on every call: they are static arguments
    of jitted code (neighbour lists hold `displacement`), so equal boxes share compilations.
    """
    try:
        key = (tuple(float(b) for b in np.ravel(box)), tuple(bool(p) for p in np.ravel(periodic)))
    except (TypeError, jax.errors.ConcretizationTypeError):
        return _box_space(box, periodic)  # a traced box
    return _cached_box_space(*key)


@functools.lru_cache(maxsize=256)
def _cached_box_space(box: tuple[float, ...], periodic: tuple[bool, ...]) -> tuple[Callable, Callable]:
    # numpy constants: dtypes resolve when traced, under the x64 mode of that moment
    return _box_space(np.asarray(box, dtype=float), np.asarray(periodic, dtype=bool))


def _box_space(box, periodic) -> tuple[Callable, Callable]:
    def displacement(ra, rb, **unused_kwargs):  # jax-md passes t=, box= keywords
        d = ra - rb
        return jnp.where(periodic, jnp.mod(d + box / 2, box) - box / 2, d)

    def shift(r, dr):
        r = r + dr
        return jnp.where(periodic, jnp.mod(r, box), r)

    return displacement, shift
