"""Kinetic energy from finite-difference velocities, and MSE_Ekin (the paper's definition).

E(k) = dx^dim * sum_i |v_i|^2 with v = (x_{k+1} - x_k) / (dt * write_every), mass dx^dim (rho = 1),
all particles. There is NO factor 1/2, as in the authors' code, so that our MSE_Ekin numbers are
comparable with the paper's tables (with the 1/2 they would be 4x smaller). Evaluated on frame
pairs (k, k+1) for k = 0, s, 2s, ... of the predicted frames (stride s, 10 by default).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def kinetic_energy(traj: jax.Array, displacement: Callable, frame_time: float, dx: float, stride: int = 1) -> jax.Array:
    """(T, N, dim) -> E at k = 0, s, 2s, ... < T - 1, shape (ceil((T-1)/s),)."""
    dim = traj.shape[-1]
    v = displacement(traj[1::stride], traj[0:-1:stride]) / frame_time
    return dx**dim * jnp.sum(v**2, axis=(-1, -2))


def kinetic_energy_sq_error(
    pred: jax.Array, target: jax.Array, displacement: Callable, frame_time: float, dx: float, stride: int = 1
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(E_pred, E_target, (E_pred - E_target)^2) on the strided frame pairs; MSE_Ekin is the mean of the last."""
    e_p = kinetic_energy(pred, displacement, frame_time, dx, stride)
    e_t = kinetic_energy(target, displacement, frame_time, dx, stride)
    return e_p, e_t, (e_p - e_t) ** 2
