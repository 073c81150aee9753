"""Displacement and shift with the minimum image along periodic axes only (jax-md style pair)."""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp


def box_space(box, periodic) -> tuple[Callable, Callable]:
    """(displacement_fn, shift_fn) for a box periodic along the axes where `periodic` is True.

    Unlike jax-md's `space.periodic`, walled axes are not wrapped: a particle that leaves the
    domain there stays outside, where the solver's domain check finds it.
    """
    box = jnp.asarray(box)
    periodic = jnp.asarray(periodic, dtype=bool)

    def displacement(ra, rb, **unused_kwargs):  # jax-md passes t=, box= keywords
        d = ra - rb
        return jnp.where(periodic, jnp.mod(d + box / 2, box) - box / 2, d)

    def shift(r, dr):
        r = r + dr
        return jnp.where(periodic, jnp.mod(r, box), r)

    return displacement, shift
