"""Density MAE and Dirichlet energy of the predicted density field (the authors' `comp_rho`).

rho_i = sum_j m W_ij (quintic, h = dx, cutoff 3 dx, self term included), every particle treated as
fluid; values below 0.98 are set to 1 (free surfaces are not errors), no upper clip, so only
over-dense clusters count: rho-MAE = mean_i |rho_i - 1|. The Dirichlet energy is
0.5 * dx^dim * sum_i |grad rho_i|^2 with the plain SPH gradient sum_j m W'(d_ij) e_ij on the
raw (unthresholded) field. Computed in units of dx (m = 1, h = 1; grad rho scales by 1/dx) on a
3 dx cell list, not the authors' all-pairs list (O(N^2) memory).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from bench.sph.kernel import QuinticKernel
from bench.sph.pairs import pair_geometry, sum_over_i

FREE_SURFACE_THRESHOLD = 0.98


def density_and_gradient(r_hat: jax.Array, idx: jax.Array, displacement: Callable) -> tuple[jax.Array, jax.Array]:
    """(rho (N,), grad rho (N, dim)) in dx units from a 3 dx neighbour list `idx`."""
    n, dim = r_hat.shape
    kernel = QuinticKernel(dim, 1.0)
    pairs = pair_geometry(r_hat, idx, displacement, coincide=1e-12)
    w = jnp.where(pairs.valid, kernel.w(pairs.d), 0.0)
    dw = jnp.where(pairs.valid, kernel.grad_w(pairs.d), 0.0)
    rho = sum_over_i(w, pairs, n)
    grad = sum_over_i((dw * pairs.inv_d)[:, None] * pairs.r_ij, pairs, n)
    return rho, grad


def density_mae(rho: jax.Array) -> jax.Array:
    rho = jnp.where(rho < FREE_SURFACE_THRESHOLD, 1.0, rho)
    return jnp.mean(jnp.abs(rho - 1.0))


def dirichlet_energy(grad_rho_hat: jax.Array, dx: float) -> jax.Array:
    """0.5 dx^dim sum |grad rho|^2, grad rho = grad_hat / dx in physical units."""
    dim = grad_rho_hat.shape[-1]
    return 0.5 * dx**dim * jnp.sum(grad_rho_hat**2) / dx**2
