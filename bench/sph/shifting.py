"""Particle shifting: a small displacement per step, down the gradient of the particle concentration,
that keeps the fluid particles from clustering into pairs and voids.

    dr_i = -A h |u_i| dt grad C_i,   grad C_i = Σ_j V_j [1 + R (W_ij / W(dx))^4] grad_i W_ij

Fick's law with the diffusion coefficient of Skillen et al. (2013), A h |u_i| dt, so a particle
moves by a fraction of its own advection per step and a fluid at rest is left as it is; the factor
[1 + R (W / W(dx))^4] (Sun et al. 2017, R = 0.2) makes the push grow as a pair closes, where
grad W alone vanishes. V_j = m / rho_j; walls count in the sum, so fluid is kept off them too, and
are never shifted. The shift is capped at MAX_SHIFT h per step.

At a free surface grad C points into the fluid (the support is cut off there) and the full shift
would carry particles out through it. At a free-surface particle (bench.sph.free_surface), and
within the kernel's reach of one, only the shift's part along the surface is kept: the shift less
its part along the plain grad C (without R), which there is the cut-off support's. Shifting the
surface particles too (along the surface) is what keeps pairs from forming there: in a
free-surface flow under tension most pairs form at the surface.

The solver moves the particle by dr after the step's forces and, with the continuity equation,
adds the density change the displacement makes (bench.sph.solver), so a shift that compresses the
fluid raises its pressure; without that the summation density of the shifted positions drifts
out of the weakly compressible band while the carried density stays at 1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bench.sph.pairs import Pairs, sum_directed

ANTI_CLUMPING = 0.2  # Sun et al. 2017's R
MAX_SHIFT = 0.1  # per step, in units of h


def shifting_displacement(
    rho: jax.Array,
    u: jax.Array,
    w_ij: jax.Array,
    dw_ij: jax.Array,
    pairs: Pairs,
    fluid: jax.Array,
    at_surface: jax.Array,
    mass: float,
    h: float,
    dt: float,
    coefficient: float,
    w_dx: float,
    n: int,
) -> jax.Array:
    """dr (N, dim) for every particle: zero on walls, along the surface where `at_surface` (at or
    near a free surface: bench.sph.free_surface.surface_and_near)."""
    i, j = jnp.minimum(pairs.i, n - 1), jnp.minimum(pairs.j, n - 1)
    vol = mass / rho
    grad_w = (dw_ij * pairs.inv_d)[:, None] * pairs.r_ij

    def gradient(weight: jax.Array) -> jax.Array:
        g = weight[:, None] * grad_w
        return sum_directed(vol[j][:, None] * g, -vol[i][:, None] * g, pairs, n)

    grad_c = gradient(1.0 + ANTI_CLUMPING * (w_ij / w_dx) ** 4)
    speed = jnp.sqrt(jnp.sum(u * u, axis=-1))
    dr = -(coefficient * h * dt * speed)[:, None] * grad_c
    # at and near a free surface grad C is mostly the cut-off support (it points into the fluid):
    # only the shift's part along the surface is kept
    normal = gradient(jnp.ones_like(w_ij))
    normal = normal / jnp.maximum(jnp.sqrt(jnp.sum(normal * normal, axis=-1)), 1e-12)[:, None]
    tangential = dr - jnp.sum(dr * normal, axis=-1)[:, None] * normal
    dr = jnp.where(at_surface[:, None], tangential, dr)
    size = jnp.sqrt(jnp.sum(dr * dr, axis=-1))
    cap = MAX_SHIFT * h
    dr = dr * jnp.where(size > cap, cap / jnp.where(size > 0, size, 1.0), 1.0)[:, None]
    return jnp.where(fluid[:, None], dr, 0.0)
