"""LagrangeBench's training noise: a random walk on the input velocities (`add_gns_noise`)."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.case.features import DEFAULT_INPUT_SEQ_LENGTH, kinematic_mask


def random_walk_noise(
    key: jax.Array,
    positions: jax.Array,
    particle_type: jax.Array,
    noise_std: float,
    input_seq_length: int = DEFAULT_INPUT_SEQ_LENGTH,
    *,
    shift_fn: Callable,
) -> jax.Array:
    """`add_gns_noise`: noisy positions (N, T, dim), T >= input_seq_length.

    Velocity noise is a random walk whose last step has std `noise_std` (each of the isl-1 steps
    N(0, 1)·noise_std/sqrt(isl-1), cumsum over time); the position noise integrates it,
    [0, cumsum(velocity noise)]. Kinematic particles get none; every frame after the input window
    gets the last input frame's noise, so the target corrects the noisy last velocity.
    """
    isl = input_seq_length
    n, t, dim = positions.shape
    if t < isl or isl < 2:
        raise ValueError(f"need 2 <= input_seq_length ({isl}) <= frames ({t})")
    eps = jax.random.normal(key, (n, isl - 1, dim), dtype=positions.dtype)
    vel_noise = jnp.cumsum(eps * (noise_std / np.sqrt(isl - 1)), axis=1)
    pos_noise = jnp.concatenate([jnp.zeros_like(vel_noise[:, :1]), jnp.cumsum(vel_noise, axis=1)], axis=1)
    pos_noise = jnp.where(kinematic_mask(particle_type)[:, None, None], 0.0, pos_noise)
    after = jnp.broadcast_to(pos_noise[:, -1:], (n, t - isl, dim))
    pos_noise = jnp.concatenate([pos_noise, after], axis=1)
    return shift_fn(positions, pos_noise).astype(positions.dtype)
