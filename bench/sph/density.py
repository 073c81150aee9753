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


def density_diffusion_rate(
    rho: jax.Array,
    g_at_r: jax.Array | None,
    dw_ij: jax.Array,
    pairs: Pairs,
    fluid: jax.Array,
    mass: float,
    delta: float,
    h: float,
    c0: float,
    rho0: float,
    n: int,
) -> jax.Array:
    """The delta-SPH diffusive term (Molteni & Colagrossi 2009) with the hydrostatic part of the
    density difference taken out (Fourtakas et al. 2019), on fluid-fluid pairs:

        D_i = 2 delta h c0 Σ_j (rho_j - rho_i - rho_0 g · (r_j - r_i) / c0^2) (-W'_ij / d_ij) V_j.

    It smooths the density field the continuity equation carries (its pressure noise), and without
    the hydrostatic term it would drive the fluid under gravity towards uniform density (a spurious
    flow near the free surface). With the linear EoS p = c0^2 (rho - rho_0) the hydrostatic density
    difference is exactly rho_0 g · (r_j - r_i) / c0^2. Walls are left out: their density is
    extrapolated from the fluid's pressure every step.
    """
    i, j = jnp.minimum(pairs.i, n - 1), jnp.minimum(pairs.j, n - 1)
    k = jnp.where(fluid[i] & fluid[j], 2.0 * delta * h * c0 * mass * (-dw_ij) * pairs.inv_d, 0.0)
    psi = rho[j] - rho[i]
    if g_at_r is not None:
        # r_j - r_i = -r_ij; gravity is uniform over a pair's support, so g at i stands for both
        psi = psi + rho0 * jnp.sum(g_at_r[i] * pairs.r_ij, axis=-1) / (c0 * c0)
    return sum_directed(k * psi / rho[j], -k * psi / rho[i], pairs, n)
