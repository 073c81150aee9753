"""Momentum equation terms (Adami, Hu & Adams 2012/2013 as in jax-sph), summed over pairs.

Notation: i receives, j is the neighbour, r_ij = r_i - r_j, W' = dW/dr <= 0, V = m / rho,
c_ij = (V_i^2 + V_j^2) / m_i * W'(d) / d.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_antisymmetric

ARTIFICIAL_SOUND_SPEED = 10.0  # jax-sph hard-codes c_ab = 10 * u_ref with u_ref = 1, also for DAM (c0 = 14.1)


def pair_coefficient(rho: jax.Array, dw_ij: jax.Array, pairs: Pairs, mass: float, n: int) -> jax.Array:
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    v2 = (mass / rho) ** 2
    return (v2[i] + v2[j]) / mass * dw_ij * pairs.inv_d


def pair_pressure(rho: jax.Array, p: jax.Array, pairs: Pairs, n: int) -> jax.Array:
    """p~_ij = (rho_j p_i + rho_i p_j) / (rho_i + rho_j), the density-weighted pair pressure (eq. 10)."""
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    return (rho[j] * p[i] + rho[i] * p[j]) / (rho[i] + rho[j])


def tensile_pressure(p_tilde: jax.Array, w_ij: jax.Array, w_dx: float, epsilon: float, exponent: int = 4) -> jax.Array:
    """Monaghan's (2000) artificial pressure, written on the pair pressure: where p~_ij < 0 it adds
    epsilon |p~_ij| (W(d_ij) / W(dx))^exponent, zero where p~_ij >= 0.

    Under tension (p~ < 0) the pressure term pulls a pair together, more strongly as it closes, and
    particles clump into pairs (the tensile instability). The added term is a repulsion that grows
    faster than the pull as the pair closes: at d = dx it takes epsilon of the tension away, and at
    d -> 0 (quintic kernel, W(0)/W(dx) = 2.54) the pair pressure is p~ (1 - 41.6 epsilon). Monaghan's
    epsilon = 0.2, exponent 4. Positive pressures are left as they are (Monaghan's optional 0.01 term
    for them is not used), so a flow that never goes into tension runs unchanged.
    """
    f = w_ij / w_dx
    return jnp.where(p_tilde < 0.0, -epsilon * p_tilde * f**exponent, 0.0)


def pressure_viscous_acceleration(
    rho: jax.Array,
    p: jax.Array,
    u: jax.Array,
    c_ij: jax.Array,
    pairs: Pairs,
    eta: float,
    n: int,
    stress: jax.Array | None = None,
    p_pair_extra: jax.Array | None = None,
) -> jax.Array:
    """Σ_j c_ij [ -p~_ij r_ij + ½(A_i + A_j) r_ij + eta (u_i - u_j) ], p~ density-weighted (eq. 7-8, 10).

    `p_pair_extra` (per pair) is added to p~_ij: the tensile correction (`tensile_pressure`)."""
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    p_tilde = pair_pressure(rho, p, pairs, n)
    if p_pair_extra is not None:
        p_tilde = p_tilde + p_pair_extra
    a = -p_tilde[:, None] * pairs.r_ij
    if eta:
        a = a + eta * (u[i] - u[j])
    if stress is not None:
        a = a + 0.5 * jnp.einsum("pab,pb->pa", stress[i] + stress[j], pairs.r_ij)
    return sum_antisymmetric(c_ij[:, None] * a, pairs, n)  # c_ij symmetric, every term of a antisymmetric


def transport_stress(rho: jax.Array, u: jax.Array, v: jax.Array) -> jax.Array:
    """A = rho u (v - u)^T, the extra stress of the transport-velocity formulation (Adami 2013)."""
    return rho[:, None, None] * u[:, :, None] * (v - u)[:, None, :]


def background_pressure_acceleration(c_ij: jax.Array, pairs: Pairs, p_b: float, n: int) -> jax.Array:
    """Σ_j c_ij p_b r_ij: the background-pressure push that homogenises particles (p_b < 0 repels)."""
    return sum_antisymmetric((c_ij * p_b)[:, None] * pairs.r_ij, pairs, n)


def artificial_viscosity_acceleration(
    rho: jax.Array,
    u: jax.Array,
    dw_ij: jax.Array,
    pairs: Pairs,
    fluid: jax.Array,
    mass: float,
    alpha: float,
    h: float,
    n: int,
) -> jax.Array:
    """Monaghan's artificial viscosity on fluid-fluid pairs, both signs of u_ij·r_ij (as jax-sph)."""
    i, j = jnp.minimum(pairs.i, n - 1), pairs.j
    both_fluid = fluid[i] & fluid[j]
    u_dot_r = jnp.sum((u[i] - u[j]) * pairs.r_ij, axis=-1)
    rho_bar = 0.5 * (rho[i] + rho[j])
    scale = mass * alpha * h * ARTIFICIAL_SOUND_SPEED * u_dot_r * dw_ij * pairs.inv_d
    scale = jnp.where(both_fluid, scale / (rho_bar * (pairs.d**2 + 0.01 * h * h)), 0.0)
    return sum_antisymmetric(scale[:, None] * pairs.r_ij, pairs, n)  # scale is symmetric
