"""What training minimises and how: LagrangeBench's masked MSE of the normalised acceleration
(with an optional weight near the walls), and AdamW on an exponentially decaying learning rate."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from bench.case import graph as nb
from bench.case.features import kinematic_mask
from bench.train.config import TrainConfig


def optimizer_settings(config: TrainConfig) -> tuple:
    """The optimiser's hashable settings (part of the jitted step's static key)."""
    return (
        config.lr_start,
        config.lr_decay_steps,
        config.lr_decay_rate,
        config.lr_end,
        config.lr_warmup_steps,
        config.weight_decay,
    )


def learning_rate_schedule(
    lr_start: float, decay_steps: int, rate: float, end: float, warmup: int = 0
) -> optax.Schedule:
    """Exponential decay from lr_start (LagrangeBench), after a linear warm-up from 0 when warmup > 0."""
    decay = optax.exponential_decay(init_value=lr_start, transition_steps=decay_steps, decay_rate=rate, end_value=end)
    if warmup <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, lr_start, warmup), decay], [warmup])


def make_optimizer(settings: tuple) -> optax.GradientTransformation:
    """adamw on the schedule of `optimizer_settings(config)`."""
    lr_start, decay_steps, rate, end, warmup, wd = settings
    return optax.adamw(learning_rate_schedule(lr_start, decay_steps, rate, end, warmup), weight_decay=wd)


def masked_mse(
    pred: jax.Array, target: jax.Array, particle_type: jax.Array, weight: jax.Array | None = None
) -> jax.Array:
    """LagrangeBench `_mse` for one sample: Σ_dim (pred - target)², zero on kinematic particles
    (types -1, 1, 2), summed and divided by the number of non-kinematic particles. With `weight`
    (N,), the weighted mean over the non-kinematic particles."""
    moving = ~kinematic_mask(particle_type)
    err = jnp.where(moving, jnp.sum((pred - target) ** 2, axis=-1), 0.0)
    if weight is None:
        return jnp.sum(err) / jnp.maximum(jnp.sum(moving), 1)
    w = jnp.where(moving, weight, 0.0)
    return jnp.sum(w * err) / jnp.maximum(jnp.sum(w), 1e-12)


def near_wall_weight(nbrs, particle_type: jax.Array, factor: float) -> jax.Array:
    """(N,) `factor` for a fluid (non-kinematic) particle with a kinematic (wall or lid) particle
    among its graph neighbours, else 1."""
    senders, receivers = nb.edges(nbrs)
    n = particle_type.shape[0]
    kin = jnp.concatenate([kinematic_mask(particle_type), jnp.zeros((1,), bool)])  # padding index n
    sees_wall = jnp.zeros((n + 1,), bool).at[receivers].max(kin[senders])[:n]
    return jnp.where(sees_wall & ~kin[:n], factor, 1.0)
