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


def minimum_image(d, length, inv_length=None):
    """d - L round(d / L): the image of d in [-L/2, L/2].

    Rather than jax-md's mod(d + L/2, L) - L/2: the same image, exact where no wrap is needed,
    and a multiply-add instead of a float modulo, which costs several times the rest of a pair's
    geometry on a CPU. The constants take d's dtype, so float32 positions stay float32 under
    jax_enable_x64.
    """
    inv_length = 1.0 / length if inv_length is None else inv_length
    return d - jnp.asarray(length, d.dtype) * jnp.round(d * jnp.asarray(inv_length, d.dtype))


def _box_space(box, periodic) -> tuple[Callable, Callable]:
    inv_box = 1.0 / box

    def displacement(ra, rb, **unused_kwargs):  # jax-md passes t=, box= keywords
        d = ra - rb
        return jnp.where(periodic, minimum_image(d, box, inv_box), d)

    def shift(r, dr):
        r = r + dr
        # the box in r's dtype, as in `minimum_image`: float32 positions stay float32 under
        # jax_enable_x64, and the modulo's operands never mix a float32 and a float64
        return jnp.where(periodic, jnp.mod(r, jnp.asarray(box, r.dtype)), r)

    return displacement, shift
