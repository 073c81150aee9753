"""Random graphs in the project's feature layout, for the model tests."""

import jax
import jax.numpy as jnp


def random_graph_features(
    key, dim, n, e, bound=False, force=False, vel_mag=False, self_edges=0, bound_range=(0.0, 1.0)
):
    """Features and particle types of n nodes and e random edges (the first `self_edges` are self
    edges, rel_disp = 0); rel_disp = x[receivers] - x[senders] as bench.case.features builds it."""
    ks = jax.random.split(key, 8)
    pos = jax.random.uniform(ks[0], (n, dim))
    senders = jax.random.randint(ks[1], (e,), 0, n, dtype=jnp.int32)
    receivers = jax.random.randint(ks[2], (e,), 0, n, dtype=jnp.int32)
    receivers = receivers.at[:self_edges].set(senders[:self_edges])
    rel_disp = pos[receivers] - pos[senders]
    feats = {
        "vel_hist": jax.random.normal(ks[3], (n, 5 * dim)),
        "rel_disp": rel_disp,
        "rel_dist": jnp.linalg.norm(rel_disp, axis=-1, keepdims=True),
        "senders": senders,
        "receivers": receivers,
    }
    if vel_mag:
        feats["vel_mag"] = jnp.linalg.norm(feats["vel_hist"].reshape(n, 5, dim), axis=-1)
    if bound:
        feats["bound"] = jax.random.uniform(ks[4], (n, 2 * dim), minval=bound_range[0], maxval=bound_range[1])
    if force:
        feats["force"] = jax.random.normal(ks[5], (n, dim))
    ptype = jax.random.randint(ks[6], (n,), 0, 9, dtype=jnp.int32)
    return feats, ptype
