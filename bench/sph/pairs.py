"""Pair geometry from a jax-md sparse neighbour list, and the sums over a particle's pairs.

jax-md's sparse list holds (neighbour j, particle i) in idx[0], idx[1]; the i are sorted
ascending with padding index N at the end, so sums over i are sorted segment sums.

A list is *full* (every directed pair i <- j, self pairs included: jax-md's `Sparse` with
mask_self=False) or *half* (each unordered pair once with j < i, no self pairs: jax-md's
`OrderedSparse`). A half list computes each pair's terms once and scatters them to both ends:
a pair term is symmetric (v_ji = v_ij: kernel weights), antisymmetric (v_ji = -v_ij: forces
along r_ij) or directed (v_ji computed apart). The sum functions below take both kinds of list,
so the physics reads the same for either; on a full list the v_ji of a directed sum is unused
and the compiler drops it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Pairs(NamedTuple):
    i: jax.Array  # receiving particle (sorted), N for padding
    j: jax.Array  # neighbour (j < i in a half list), N for padding
    r_ij: jax.Array  # r_i - r_j, minimum image, (P, dim)
    d: jax.Array  # |r_ij|
    inv_d: jax.Array  # 1/|r_ij|, 0 where the pair coincides (self pairs, overlapping particles)
    valid: jax.Array  # False for padding
    half: bool = False  # each unordered pair once, self pairs left out


def pair_geometry(r: jax.Array, idx: jax.Array, displacement, coincide: float, half: bool = False) -> Pairs:
    n = r.shape[0]
    j, i = idx[0], idx[1]
    valid = i < n
    r_ij = displacement(r[jnp.minimum(i, n - 1)], r[jnp.minimum(j, n - 1)])
    d = jnp.sqrt(jnp.sum(r_ij * r_ij, axis=-1))
    apart = d > coincide
    inv_d = jnp.where(apart, 1.0 / jnp.where(apart, d, 1.0), 0.0)
    return Pairs(i, j, r_ij, d, inv_d, valid, half)


def sum_over_i(values: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """Σ over the list's entries of values, at their receiving particle i (padding, index N,
    drops out). On a full list this is Σ_j v_ij; a half list needs the functions below."""
    return jax.ops.segment_sum(values, pairs.i, num_segments=n, indices_are_sorted=True)


def _sum_over_j(values: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    return jax.ops.segment_sum(values, pairs.j, num_segments=n)


def sum_directed(v_ij: jax.Array, v_ji: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """Σ_j v_ij for every particle i, given the pair term seen from each end."""
    if not pairs.half:
        return sum_over_i(v_ij, pairs, n)
    return sum_over_i(v_ij, pairs, n) + _sum_over_j(v_ji, pairs, n)


def sum_symmetric(v_ij: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """Σ_j v_ij for a pair term with v_ji = v_ij (self pairs of a full list included)."""
    return sum_directed(v_ij, v_ij, pairs, n)


def sum_antisymmetric(v_ij: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """Σ_j v_ij for a pair term with v_ji = -v_ij (its self pairs are zero)."""
    if not pairs.half:
        return sum_over_i(v_ij, pairs, n)
    return sum_over_i(v_ij, pairs, n) - _sum_over_j(v_ij, pairs, n)
