"""Pair geometry from a jax-md sparse neighbour list.

jax-md's sparse list holds (neighbour j, particle i) in idx[0], idx[1]; the i are sorted
ascending with padding index N at the end, so sums over i are sorted segment sums.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Pairs(NamedTuple):
    i: jax.Array  # receiving particle (sorted), N for padding
    j: jax.Array  # neighbour
    r_ij: jax.Array  # r_i - r_j, minimum image, (P, dim)
    d: jax.Array  # |r_ij|
    inv_d: jax.Array  # 1/|r_ij|, 0 where the pair coincides (self pairs, overlapping particles)
    valid: jax.Array  # False for padding


def pair_geometry(r: jax.Array, idx: jax.Array, displacement, coincide: float) -> Pairs:
    n = r.shape[0]
    j, i = idx[0], idx[1]
    valid = i < n
    r_ij = displacement(r[jnp.minimum(i, n - 1)], r[jnp.minimum(j, n - 1)])
    d = jnp.sqrt(jnp.sum(r_ij * r_ij, axis=-1))
    apart = d > coincide
    inv_d = jnp.where(apart, 1.0 / jnp.where(apart, d, 1.0), 0.0)
    return Pairs(i, j, r_ij, d, inv_d, valid)


def sum_over_i(values: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """Σ_j values_ij for every particle i (padding pairs, index N, drop out)."""
    return jax.ops.segment_sum(values, pairs.i, num_segments=n, indices_are_sorted=True)
