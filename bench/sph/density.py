"""Density: summation (rho_i = m Σ_j W_ij, self term included) or the continuity equation."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_over_i


def summation_density(w_ij: jax.Array, pairs: Pairs, mass: float, n: int) -> jax.Array:
    return mass * sum_over_i(w_ij, pairs, n)


def continuity_density_rate(
    rho: jax.Array, u: jax.Array, dw_ij: jax.Array, pairs: Pairs, mass: float, n: int
) -> jax.Array:
    """drho_i/dt = rho_i Σ_j (m / rho_j) (u_i - u_j) · grad_i W_ij (jax-sph, Adami 2012)."""
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    u_ij = u[i] - u[j]
    grad = (dw_ij * pairs.inv_d)[:, None] * pairs.r_ij
    rate = rho[i] * (mass / rho[j]) * jnp.sum(u_ij * grad, axis=-1)
    return sum_over_i(rate, pairs, n)
