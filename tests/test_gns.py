"""Tests for the flax GNS port (bench.models.gns)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_graph import random_graph_features

from bench.models.gns import GNS, count_params

N_NODES = 50
N_EDGES = 300
LATENT = 16


def make_inputs(key, dim, n=N_NODES, e=N_EDGES, bound=False, force=False, vel_mag=False):
    return random_graph_features(key, dim, n, e, bound, force, vel_mag)


def init_apply(model, feats, ptype, key=jax.random.PRNGKey(42)):
    params = model.init(key, feats, ptype)
    return params, model.apply(params, feats, ptype)["acc"]


@pytest.mark.parametrize(
    "latent,steps,expected",
    [(128, 10, 1_211_538), (64, 5, 160_914)],  # LagrangeBench docs, tgv2d
)
def test_param_count_tgv2d(latent, steps, expected):
    feats, ptype = make_inputs(jax.random.PRNGKey(0), dim=2, n=8, e=16)
    model = GNS(particle_dimension=2, latent_size=latent, num_mp_steps=steps, blocks_per_step=2)
    shapes = jax.eval_shape(model.init, jax.random.PRNGKey(0), feats, ptype)
    assert count_params(shapes) == expected


def test_init_matches_haiku_linear():
    """hk.Linear default: truncated normal (+-2) times 1/sqrt(fan_in), no truncation rescaling."""
    feats, ptype = make_inputs(jax.random.PRNGKey(0), dim=2, n=8, e=16)
    model = GNS(particle_dimension=2, latent_size=128, num_mp_steps=1)
    params = model.init(jax.random.PRNGKey(3), feats, ptype)["params"]
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    kernels = [(jax.tree_util.keystr(p), v) for p, v in flat if "kernel" in jax.tree_util.keystr(p)]
    biases = [v for p, v in flat if "bias" in jax.tree_util.keystr(p) and "LayerNorm" not in jax.tree_util.keystr(p)]
    assert kernels and biases
    for v in biases:
        assert np.all(np.asarray(v) == 0.0)
    big = [v for _, v in kernels if v.shape == (256, 128)]  # node-update first layer
    w = np.asarray(big[0]) * np.sqrt(256)
    assert np.abs(w).max() <= 2.0 + 1e-6
    trunc_std = 0.87962566103423978  # std of N(0,1) truncated to [-2, 2]
    assert abs(w.std() - trunc_std) < 0.02


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("bound,force", [(False, False), (True, False), (False, True), (True, True)])
def test_output_shape_and_finite(dim, bound, force):
    feats, ptype = make_inputs(jax.random.PRNGKey(dim), dim, bound=bound, force=force, vel_mag=bound)
    model = GNS(particle_dimension=dim, latent_size=LATENT, num_mp_steps=2)
    _, acc = init_apply(model, feats, ptype)
    assert acc.shape == (N_NODES, dim)
    assert np.all(np.isfinite(np.asarray(acc)))


def test_padding_particle_type_does_not_crash():
    feats, ptype = make_inputs(jax.random.PRNGKey(1), 2)
    ptype = ptype.at[-5:].set(-1)
    model = GNS(particle_dimension=2, latent_size=LATENT, num_mp_steps=2)
    _, acc = init_apply(model, feats, ptype)
    assert np.all(np.isfinite(np.asarray(acc)))


def _pad_edges(feats, key, n_pad, n_nodes, dim):
    k1, k2 = jax.random.split(key)
    pad_idx = jnp.full((n_pad,), n_nodes, jnp.int32)
    out = dict(feats)
    out["senders"] = jnp.concatenate([feats["senders"], pad_idx])
    out["receivers"] = jnp.concatenate([feats["receivers"], pad_idx])
    # non-trivial edge features on padding edges, so the test would catch leakage
    out["rel_disp"] = jnp.concatenate([feats["rel_disp"], jax.random.normal(k1, (n_pad, dim))])
    out["rel_dist"] = jnp.concatenate([feats["rel_dist"], jax.random.uniform(k2, (n_pad, 1)) + 0.5])
    return out


@pytest.mark.parametrize("dim", [2, 3])
def test_padded_edges_contribute_nothing(dim):
    feats, ptype = make_inputs(jax.random.PRNGKey(10 + dim), dim)
    model = GNS(particle_dimension=dim, latent_size=LATENT, num_mp_steps=3)
    params, acc = init_apply(model, feats, ptype)
    padded = _pad_edges(feats, jax.random.PRNGKey(99), 77, N_NODES, dim)
    acc_pad = model.apply(params, padded, ptype)["acc"]
    np.testing.assert_allclose(np.asarray(acc_pad), np.asarray(acc), rtol=0, atol=1e-7)


def test_real_extra_edge_changes_output():
    """Control for the padding test: an extra in-range edge must change the output."""
    dim = 2
    feats, ptype = make_inputs(jax.random.PRNGKey(5), dim)
    model = GNS(particle_dimension=dim, latent_size=LATENT, num_mp_steps=3)
    params, acc = init_apply(model, feats, ptype)
    extra = dict(feats)
    extra["senders"] = jnp.concatenate([feats["senders"], jnp.array([1], jnp.int32)])
    extra["receivers"] = jnp.concatenate([feats["receivers"], jnp.array([0], jnp.int32)])
    extra["rel_disp"] = jnp.concatenate([feats["rel_disp"], jnp.array([[0.3, -0.2]])])
    extra["rel_dist"] = jnp.concatenate([feats["rel_dist"], jnp.array([[0.36]])])
    acc2 = model.apply(params, extra, ptype)["acc"]
    assert np.abs(np.asarray(acc2 - acc)).max() > 1e-4


@pytest.mark.parametrize("dim", [2, 3])
def test_permutation_equivariance(dim):
    key = jax.random.PRNGKey(20 + dim)
    feats, ptype = make_inputs(key, dim, bound=True, force=True)
    model = GNS(particle_dimension=dim, latent_size=LATENT, num_mp_steps=3)
    params, acc = init_apply(model, feats, ptype)

    k_node, k_edge = jax.random.split(jax.random.fold_in(key, 1))
    perm = jax.random.permutation(k_node, N_NODES)  # new node i = old node perm[i]
    inv = jnp.argsort(perm)
    eperm = jax.random.permutation(k_edge, N_EDGES)  # also shuffle edge order
    pf = {k: feats[k][perm] for k in ("vel_hist", "bound", "force")}
    pf["rel_disp"] = feats["rel_disp"][eperm]
    pf["rel_dist"] = feats["rel_dist"][eperm]
    pf["senders"] = inv[feats["senders"]][eperm].astype(jnp.int32)
    pf["receivers"] = inv[feats["receivers"]][eperm].astype(jnp.int32)
    acc_p = model.apply(params, pf, ptype[perm])["acc"]
    assert not np.allclose(np.asarray(acc_p), np.asarray(acc))  # the permutation is non-trivial
    np.testing.assert_allclose(np.asarray(acc_p), np.asarray(acc[perm]), rtol=0, atol=1e-5)


def _random_rotation(key, dim):
    q, r = jnp.linalg.qr(jax.random.normal(key, (dim, dim)))
    q = q * jnp.sign(jnp.diag(r))
    return q.at[:, 0].multiply(jnp.linalg.det(q))  # proper rotation, det +1


@pytest.mark.parametrize("dim", [2, 3])
def test_not_rotation_equivariant(dim):
    """Sanity check: plain GNS is not E(n)-equivariant."""
    key = jax.random.PRNGKey(30 + dim)
    feats, ptype = make_inputs(key, dim)
    model = GNS(particle_dimension=dim, latent_size=LATENT, num_mp_steps=3)
    params, acc = init_apply(model, feats, ptype)
    rot = _random_rotation(jax.random.fold_in(key, 7), dim)
    assert np.allclose(np.asarray(rot @ rot.T), np.eye(dim), atol=1e-5)
    assert abs(float(jnp.linalg.det(rot)) - 1.0) < 1e-5
    rf = dict(feats)
    rf["vel_hist"] = (feats["vel_hist"].reshape(N_NODES, 5, dim) @ rot.T).reshape(N_NODES, 5 * dim)
    rf["rel_disp"] = feats["rel_disp"] @ rot.T
    acc_r = model.apply(params, rf, ptype)["acc"]
    expected = acc @ rot.T
    rel = float(jnp.linalg.norm(acc_r - expected) / jnp.linalg.norm(expected))
    assert rel > 1e-3
