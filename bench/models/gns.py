"""Graph Network-based Simulator (Sanchez-Gonzalez et al. 2020) in flax.linen.

A port of ``lagrangebench.models.gns.GNS`` (LagrangeBench 0.2.0, Haiku + jraph):
encode -> ``num_mp_steps`` unshared GraphNetwork blocks with residuals -> decode.
"""

import math
from typing import Dict, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

NODE_FEATURE_KEYS = ("vel_hist", "vel_mag", "bound", "force")
EDGE_FEATURE_KEYS = ("rel_disp", "rel_dist")


def haiku_linear_init(key, shape, dtype=jnp.float32):
    """Default ``hk.Linear`` kernel init: ``TruncatedNormal(stddev=1/sqrt(fan_in))``.

    Haiku's Linear does NOT use ``VarianceScaling``: it samples a standard normal
    truncated to [-2, 2] and multiplies it by 1/sqrt(fan_in) with no correction
    for the truncation, so the realised std is 0.8796/sqrt(fan_in).
    ``nn.initializers.variance_scaling(1.0, "fan_in", "truncated_normal")`` (=
    flax ``lecun_normal``, and also haiku's own ``VarianceScaling``) divides by
    0.8796 so that the realised std is 1/sqrt(fan_in), i.e. ~14% larger weights
    than haiku's Linear.  We therefore sample haiku's way explicitly.
    """
    fan_in = shape[0]
    # a Python float, weakly typed: a numpy float64 scalar would make every kernel float64 under
    # jax_enable_x64 (which every bench task turns on) and the whole model would run in float64
    return jax.random.truncated_normal(key, -2.0, 2.0, shape, dtype) / math.sqrt(fan_in)


def haiku_embed_init(key, shape, dtype=jnp.float32):
    """Default ``hk.Embed`` init: ``TruncatedNormal(stddev=1.0)`` (truncated at +-2)."""
    return jax.random.truncated_normal(key, -2.0, 2.0, shape, dtype)


class MLP(nn.Module):
    """``hk.nets.MLP(sizes, activate_final=False)`` (ReLU), optionally + ``hk.LayerNorm``."""

    sizes: Sequence[int]
    layer_norm: bool = True

    @nn.compact
    def __call__(self, x):
        for i, size in enumerate(self.sizes):
            x = nn.Dense(size, kernel_init=haiku_linear_init, bias_init=nn.initializers.zeros)(x)
            if i < len(self.sizes) - 1:
                x = nn.relu(x)
        if self.layer_norm:
            # hk.LayerNorm(axis=-1, create_scale=True, create_offset=True): eps 1e-5, var = E[(x-mu)^2]
            x = nn.LayerNorm(epsilon=1e-5, use_bias=True, use_scale=True, use_fast_variance=False)(x)
        return x


def build_mlp(latent_size: int, output_size: int, num_hidden_layers: int, is_layer_norm: bool = True) -> MLP:
    """Hidden sizes [latent]*(L-1) + [out]; LayerNorm at the end unless ``is_layer_norm=False``."""
    assert num_hidden_layers >= 1
    return MLP(sizes=tuple([latent_size] * (num_hidden_layers - 1) + [output_size]), layer_norm=is_layer_norm)


class EdgeMLP(nn.Module):
    """The edge update MLP([h_sender, h_receiver, e]) without building the (E, 3L) concatenation.

    Its first layer W = [W_s; W_r; W_e] acts as (h W_s)[senders] + (h W_r)[receivers] + e W_e:
    the node projections cost N x L x L instead of E x L x L (E ~ 8 N), the same function and the
    same parameters (one (3L, L) kernel, fan-in 3L) as the Dense layer it replaces.
    """

    sizes: Sequence[int]

    @nn.compact
    def __call__(self, h, e, senders, receivers):
        width = h.shape[-1]
        kernel = self.param("kernel", haiku_linear_init, (2 * width + e.shape[-1], self.sizes[0]))
        bias = self.param(
            "bias", nn.initializers.zeros, (self.sizes[0],), jnp.float32
        )  # not float_ (float64 under x64)
        proj_s = h @ kernel[:width]
        proj_r = h @ kernel[width : 2 * width]
        x = jnp.take(proj_s, senders, axis=0, mode="clip") + jnp.take(proj_r, receivers, axis=0, mode="clip")
        x = x + e @ kernel[2 * width :] + bias
        if len(self.sizes) > 1:
            x = MLP(self.sizes[1:], layer_norm=True)(nn.relu(x))
        else:
            x = nn.LayerNorm(epsilon=1e-5, use_bias=True, use_scale=True, use_fast_variance=False)(x)
        return x


class GNS(nn.Module):
    """GNS as in LagrangeBench 0.2.0.

    ``model(features, particle_type) -> {"acc": (N, particle_dimension)}``.
    Padding edges carry ``senders == receivers == N``; padding nodes may carry
    ``particle_type == -1`` (clipped to 0 for the embedding lookup).
    """

    particle_dimension: int
    latent_size: int = 128
    blocks_per_step: int = 2
    num_mp_steps: int = 10
    particle_type_embedding_size: int = 16
    num_particle_types: int = 9
    receivers_sorted: bool = False  # receivers ascending (jax-md / bench cell lists): faster segment sums

    def _mlp(self, out=None, layer_norm=True):
        return build_mlp(self.latent_size, self.latent_size if out is None else out, self.blocks_per_step, layer_norm)

    @nn.compact
    def __call__(self, features: Dict[str, jax.Array], particle_type: jax.Array) -> Dict[str, jax.Array]:
        n_nodes = features["vel_hist"].shape[0]
        nodes = jnp.concatenate([features[k] for k in NODE_FEATURE_KEYS if k in features], axis=-1)
        edges = jnp.concatenate([features[k] for k in EDGE_FEATURE_KEYS], axis=-1)
        senders = jnp.asarray(features["senders"], jnp.int32)
        receivers = jnp.asarray(features["receivers"], jnp.int32)

        ptype = jnp.clip(jnp.asarray(particle_type, jnp.int32), 0, self.num_particle_types - 1)
        embed = nn.Embed(self.num_particle_types, self.particle_type_embedding_size, embedding_init=haiku_embed_init)
        nodes = jnp.concatenate([nodes, embed(ptype)], axis=-1)

        # Padding edges (receiver index >= N) must not contribute: gathers clamp, messages are
        # zeroed explicitly, and segment_sum(num_segments=N) would drop them anyway.
        edge_mask = (receivers < n_nodes) & (receivers >= 0) & (senders < n_nodes) & (senders >= 0)
        edge_mask = edge_mask[:, None].astype(edges.dtype)

        # Encoder
        h = self._mlp()(nodes)
        e = self._mlp()(edges)

        # Processor: unshared jraph.GraphNetwork blocks (no globals), residual on nodes and edges
        edge_sizes = tuple([self.latent_size] * self.blocks_per_step)
        for _ in range(self.num_mp_steps):
            e_new = EdgeMLP(edge_sizes)(h, e, senders, receivers)
            aggregated = jax.ops.segment_sum(
                e_new * edge_mask, receivers, num_segments=n_nodes, indices_are_sorted=self.receivers_sorted
            )
            h_new = self._mlp()(jnp.concatenate([h, aggregated], axis=-1))
            h = h + h_new
            e = e + e_new

        # Decoder (no LayerNorm)
        acc = self._mlp(out=self.particle_dimension, layer_norm=False)(h)
        return {"acc": acc}


def count_params(params) -> int:
    """Total number of scalars in a parameter pytree (works on arrays or ShapeDtypeStructs)."""
    return int(sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(params)))
