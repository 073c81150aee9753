"""Position MSE per step: mean over particles and dimensions of the (minimum-image) error squared.

A uniform shift by d (a vector) gives |d|^2 / dim: the MSE averages over dimensions, as
LagrangeBench's `mse` does; MSE_400 is its time mean. "all" counts every particle as the paper
does (walls are exact and dilute the error), "fluid" only the fluid.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def position_mse(
    pred: jax.Array, target: jax.Array, displacement: Callable, mask: jax.Array | None = None
) -> jax.Array:
    """(T, N, dim) x 2 -> (T,). With `mask` (N,) bool, the mean over the masked particles only."""
    err = jnp.sum(displacement(pred, target) ** 2, axis=-1)  # (T, N)
    dim = pred.shape[-1]
    if mask is None:
        return jnp.mean(err, axis=-1) / dim
    m = jnp.asarray(mask, err.dtype)
    return jnp.sum(err * m, axis=-1) / (jnp.maximum(jnp.sum(m), 1.0) * dim)
