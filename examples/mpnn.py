"""A plain message-passing network as a bench model: the smallest thing the model interface
(bench.models.registry) takes, for researchers to start their own from.

    bench train tgv2d --preset tiny --model examples.mpnn:make_model

or, for the whole chain, `models: [gns, examples.mpnn:make_model]` in a preset of a benchmark spec
(`bench run all --spec FILE`). Run bench from the folder that holds `examples/` (or put it on
PYTHONPATH). Unlike GNS it has no edge state, no residual encoder/decoder MLPs and no layer norm:
per step one edge MLP on (h_sender, h_receiver, edge features), a sum over each receiver's edges
and a node MLP on (h, sum), added to h.
"""

from __future__ import annotations

from typing import Any, Sequence

import jax
import jax.numpy as jnp
from flax import linen as nn

NODE_KEYS = ("vel_hist", "vel_mag", "bound", "force")  # those present are concatenated
N_TYPES = 9  # bench.particle_types' tags (fluid, walls, ...)


class MLP(nn.Module):
    sizes: Sequence[int]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, size in enumerate(self.sizes):
            x = nn.Dense(size)(x)
            if i < len(self.sizes) - 1:
                x = nn.silu(x)
        return x


class MPNN(nn.Module):
    dim: int
    width: int = 32
    steps: int = 2

    @nn.compact
    def __call__(self, features: dict[str, jax.Array], particle_type: jax.Array) -> dict[str, jax.Array]:
        n = features["vel_hist"].shape[0]
        kinds = jax.nn.one_hot(jnp.clip(particle_type, 0, N_TYPES - 1), N_TYPES)
        nodes = jnp.concatenate([features[k] for k in NODE_KEYS if k in features] + [kinds], axis=-1)
        edges = jnp.concatenate([features["rel_disp"], features["rel_dist"]], axis=-1)
        senders, receivers = features["senders"], features["receivers"]
        # padding edges point at index n: gathered clipped, their messages zeroed
        real = ((senders < n) & (receivers < n))[:, None]
        s, r = jnp.clip(senders, 0, n - 1), jnp.clip(receivers, 0, n - 1)
        h = MLP((self.width, self.width))(nodes)
        for _ in range(self.steps):
            message = MLP((self.width, self.width))(jnp.concatenate([h[s], h[r], edges], axis=-1))
            total = jax.ops.segment_sum(jnp.where(real, message, 0.0), r, num_segments=n)
            h = h + MLP((self.width, self.width))(jnp.concatenate([h, total], axis=-1))
        return {"acc": nn.Dense(self.dim)(h)}


def make_model(config: Any, inputs: Any) -> MPNN:
    """The factory bench calls: the width and the number of message-passing steps from the
    training config (latent_size, num_mp_steps), the output dimension from the inputs."""
    return MPNN(dim=inputs.dim, width=config.latent_size, steps=config.num_mp_steps)


make_model.label = "MPNN"  # the name in the tables
