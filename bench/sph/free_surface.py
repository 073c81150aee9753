"""Where a free surface is: particles whose position divergence falls short of a full support.

div r_i = -Σ_j V_j d_ij W'_ij is dim inside the fluid and about dim - 0.7 on a flat surface; a
particle is at the free surface below dim - 0.5 (Lind et al. 2012's 1.5 in 2D), and near it within
the kernel's reach of one. div r tells a surface from a disordered interior where the kernel sum
does not (tests/test_sph_regularisation.py). Walls count in the sum, so fluid along a wall (with
the solver's three layers) is not a surface.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_directed

SURFACE_DIVERGENCE_GAP = 0.5  # div r below dim - this: a free-surface particle


def position_divergence(rho: jax.Array, dw_ij: jax.Array, pairs: Pairs, mass: float, n: int) -> jax.Array:
    i, j = jnp.minimum(pairs.i, n - 1), jnp.minimum(pairs.j, n - 1)
    vol = mass / rho
    return sum_directed(-vol[j] * pairs.d * dw_ij, -vol[i] * pairs.d * dw_ij, pairs, n)


def surface_and_near(
    rho: jax.Array, dw_ij: jax.Array, pairs: Pairs, fluid: jax.Array, mass: float, dim: int, n: int
) -> tuple[jax.Array, jax.Array]:
    """(at the free surface, within the kernel's reach of a free-surface particle), per particle."""
    i, j = jnp.minimum(pairs.i, n - 1), jnp.minimum(pairs.j, n - 1)
    surface = fluid & (position_divergence(rho, dw_ij, pairs, mass, n) < dim - SURFACE_DIVERGENCE_GAP)
    s = surface.astype(dw_ij.dtype)
    near = sum_directed(s[j], s[i], pairs, n) > 0
    return surface, near
