"""Density: summation (rho_i = m Σ_j W_ij, self term included) or the continuity equation."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_directed, sum_symmetric


def summation_density(w_ij: jax.Array, pairs: Pairs, mass: float, n: int, w_self: float | None = None) -> jax.Array:
    """m Σ_j W_ij over j = i too. A full list holds the self pairs; a half list does not, and
    `w_self` = W(0) adds them."""
    rho = sum_symmetric(w_ij, pairs, n)
    if pairs.half:
        if w_self is None:
            raise ValueError("summation_density on a half pair list needs w_self = W(0) for the self term")
        rho = rho + w_self
    return mass * rho


def continuity_density_rate(
    rho: jax.Array, u: jax.Array, dw_ij: jax.Array, pairs: Pairs, mass: float, n: int
) -> jax.Array:
    """drho_i/dt = rho_i Σ_j (m / rho_j) (u_i - u_j) · grad_i W_ij (jax-sph, Adami 2012)."""
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    u_ij = u[i] - u[j]
    grad = (dw_ij * pairs.inv_d)[:, None] * pairs.r_ij
    s = jnp.sum(u_ij * grad, axis=-1)  # symmetric: u_ij and grad_i W_ij both change sign
    return sum_directed(rho[i] * (mass / rho[j]) * s, rho[j] * (mass / rho[i]) * s, pairs, n)
