"""Tests for the flax SEGNN port (bench.models.segnn)."""

import e3nn_jax as e3nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from e3nn_jax import Irreps, IrrepsArray
from random_graph import random_graph_features

from bench.models.segnn import (
    SEGNN,
    O3TensorProduct,
    count_params,
    gate,
    node_irreps,
    segnn_for,
    weight_balanced_irreps,
)

N_NODES = 40
N_EDGES = 200
TINY = dict(scalar_units=8, num_mp_steps=2)  # hidden 4x0e+4x1o


def make_inputs(key, dim, n=N_NODES, e=N_EDGES, bound=False, force=False, vel_mag=False, self_edges=8):
    """Random graph in the project's feature layout; includes self-edges (rel_disp = 0)."""
    return random_graph_features(key, dim, n, e, bound, force, vel_mag, self_edges=self_edges, bound_range=(-1.0, 1.0))


def transform(feats, q):
    """Apply the orthogonal matrix q (dim x dim) to every vector feature."""
    n = feats["vel_hist"].shape[0]
    dim = q.shape[0]
    out = dict(feats)
    out["vel_hist"] = (feats["vel_hist"].reshape(n, 5, dim) @ q.T).reshape(n, 5 * dim)
    out["rel_disp"] = feats["rel_disp"] @ q.T
    if "force" in feats:
        out["force"] = feats["force"] @ q.T
    if "bound" in feats:  # [lo-distance vector, hi-distance vector]
        lo, hi = feats["bound"][:, :dim], feats["bound"][:, dim:]
        out["bound"] = jnp.concatenate([lo @ q.T, hi @ q.T], axis=1)
    return out


def random_orthogonal(seed, dim, det):
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(dim, dim)))
    q = q * np.sign(np.diag(r))
    if np.sign(np.linalg.det(q)) != det:
        q[:, 0] = -q[:, 0]
    assert np.isclose(np.linalg.det(q), det)
    return jnp.asarray(q, jnp.float32)


def tiny_model(dim, feats, homogeneous, **kw):
    return segnn_for(
        dim,
        has_bound="bound" in feats,
        has_force="force" in feats,
        has_magnitudes="vel_mag" in feats,
        homogeneous_particles=homogeneous,
        **{**TINY, **kw},
    )


# ---- 1. hidden irreps ------------------------------------------------------------------------------
@pytest.mark.parametrize("units,expected", [(64, "32x0e+32x1o"), (128, "64x0e+64x1o"), (8, "4x0e+4x1o")])
def test_weight_balanced_hidden_irreps(units, expected):
    assert weight_balanced_irreps(units, Irreps.spherical_harmonics(1), lmax=1) == Irreps(expected)
    model = SEGNN(node_irreps="5x1o", scalar_units=units, homogeneous_particles=True, particle_dimension=2)
    assert model.resolved_hidden_irreps() == Irreps(expected)


def test_explicit_hidden_irreps_override():
    model = SEGNN(node_irreps="5x1o", hidden_irreps="3x0e+2x1o", homogeneous_particles=True, particle_dimension=3)
    assert model.resolved_hidden_irreps() == Irreps("3x0e+2x1o")


# ---- 2. parameter counts -----------------------------------------------------------------------------
def closed_form_count(n, steps, decoder_blocks, n_vels=5):
    """Hand count for hidden nx0e+nx1o, attributes 0e+1o, node feats {n_vels}x1o, 2 blocks per step.

    A TP from a x0e + a x1o inputs gives 2a x0e + 2a x1o (+1e, 2e, unused); a gate layer maps it to
    2n x0e + n x1o (weights 2a*2n + 2a*n, 2n biases), a linear TP to n x0e + n x1o (2a*n + 2a*n, n).
    """
    gate_from = lambda a: 2 * a * 2 * n + 2 * a * n + 2 * n  # noqa: E731
    lin_from = lambda a: 2 * a * n + 2 * a * n + n  # noqa: E731
    embed = n_vels * n + n_vels * n + n  # 5x1o x (0e+1o) -> 5x0e + 5x1o (+1e, 2e)
    layer = gate_from(2 * n + 1) + gate_from(n) + gate_from(2 * n) + lin_from(n)
    decoder = decoder_blocks * gate_from(n) + 2 * n  # output 1x1o, no bias
    return embed + steps * layer + decoder


@pytest.mark.parametrize(
    "steps,expected,docs",
    [(10, 365_152, 360_000), (5, 188_992, 183_000)],  # LagrangeBench docs: SEGNN-10-64 360K, SEGNN-5-64 183K
)
def test_param_count_tgv2d(steps, expected, docs):
    feats, ptype = make_inputs(jax.random.PRNGKey(0), dim=2, n=8, e=16)
    model = SEGNN(
        node_irreps=node_irreps(2, 5, False, False, True),
        scalar_units=64,
        num_mp_steps=steps,
        homogeneous_particles=True,
        particle_dimension=2,
    )
    n_params = count_params(jax.eval_shape(model.init, jax.random.PRNGKey(0), feats, ptype))
    print(f"SEGNN-{steps}-64 tgv2d: {n_params} parameters (docs {docs // 1000}K, ratio {n_params / docs:.4f})")
    assert n_params == expected == closed_form_count(32, steps, decoder_blocks=2)
    assert abs(n_params - docs) / docs < 0.10

    # The docs' numbers are exactly the pre-0.2.0 decoder with one gated block (O3Decoder's default).
    old = model.clone(decoder_blocks=1)
    n_old = count_params(jax.eval_shape(old.init, jax.random.PRNGKey(0), feats, ptype))
    print(f"  with decoder_blocks=1: {n_old}")
    assert n_old == closed_form_count(32, steps, decoder_blocks=1)
    assert abs(n_old - docs) / docs < 0.005


# ---- tensor-product building blocks --------------------------------------------------------------
def test_tensor_product_matches_e3nn_linear_and_init():
    """O3TensorProduct == e3nn.flax.Linear(out, biases, element/element) on the *unfiltered* product,
    with the same parameters; init U(-1/sqrt(fan_in), 1/sqrt(fan_in)), biases 0."""
    key = jax.random.PRNGKey(1)
    x = e3nn.normal("6x0e+5x1o+2x0e+1x1o", key, (7,))
    y = e3nn.spherical_harmonics("0e+1o", jax.random.normal(jax.random.PRNGKey(2), (7, 3)), True)
    out = "16x0e+8x1o"
    tp = O3TensorProduct(out)
    params = tp.init(jax.random.PRNGKey(3), x, y)
    z = tp.apply(params, x, y)
    assert z.irreps == Irreps(out)

    ref = e3nn.flax.Linear(out, biases=True, path_normalization="element", gradient_normalization="element")
    full = e3nn.tensor_product(x, y)  # 14x0e+14x1o+6x1e+6x2e
    assert set(params["params"]) == set(ref.init(jax.random.PRNGKey(0), full)["params"])
    # perturb the (zero-initialised) biases so they are exercised too
    p2 = jax.tree_util.tree_map_with_path(lambda path, v: v + 0.3 if "b[" in jax.tree_util.keystr(path) else v, params)
    np.testing.assert_allclose(tp.apply(p2, x, y).array, ref.apply(p2, full).array, rtol=1e-5, atol=1e-6)

    fan_in = 14  # regrouped x = 8x0e+6x1o; 0e out <- 8 (0e x 0e) + 6 (1o x 1o), 1o out <- 8 + 6
    for name, w in params["params"].items():
        if name.startswith("b["):
            assert np.all(w == 0)
        else:
            s = 1 / np.sqrt(fan_in)
            assert np.abs(w).max() <= s and np.abs(w).max() > 0.8 * s, name
            assert abs(np.mean(w**2) - s**2 / 3) < 0.3 * s**2 / 3, name


def test_gate_matches_e3nn_normalized_gate():
    x = e3nn.normal("12x0e+4x1o", jax.random.PRNGKey(0), (5,))
    ref = e3nn.gate(x, even_act=jax.nn.silu, odd_gate_act=jax.nn.sigmoid)
    np.testing.assert_allclose(gate(x).array, ref.array, rtol=1e-6, atol=1e-7)
    assert gate(x).irreps == Irreps("8x0e+4x1o")


# ---- 3. equivariance -----------------------------------------------------------------------------
def _relative_error(model, feats, ptype, q, dim):
    params = model.init(jax.random.PRNGKey(7), feats, ptype)
    apply = jax.jit(model.apply)
    out = apply(params, feats, ptype)["acc"]
    out_rot = apply(params, transform(feats, q), ptype)["acc"]
    assert out.shape == (feats["vel_hist"].shape[0], dim)
    assert float(jnp.abs(out).max()) > 1e-3  # not trivially zero
    return float(jnp.abs(out_rot - out @ q.T).max() / jnp.abs(out).max())


# vel_mag: the speeds as scalar (0e) node features, as the cpu preset gives ldc2d's SEGNN; invariant
# inputs, so `transform` leaves them as they are
@pytest.mark.parametrize("vel_mag", [False, True])
@pytest.mark.parametrize("det", [1, -1])
def test_equivariance_3d_o3(det, vel_mag):
    feats, ptype = make_inputs(jax.random.PRNGKey(3), dim=3, bound=True, force=True, vel_mag=vel_mag)
    model = tiny_model(3, feats, homogeneous=False)
    q = random_orthogonal(10 + det, 3, det)
    err = _relative_error(model, feats, ptype, q, 3)
    assert err < 1e-5, err


@pytest.mark.parametrize("vel_mag", [False, True])
@pytest.mark.parametrize("det", [1, -1])
def test_equivariance_2d_plane(det, vel_mag):
    feats, ptype = make_inputs(jax.random.PRNGKey(4), dim=2, bound=True, force=True, vel_mag=vel_mag)
    model = tiny_model(2, feats, homogeneous=False)
    theta = 0.7
    q = jnp.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]], jnp.float32)
    if det < 0:
        q = q @ jnp.diag(jnp.array([1.0, -1.0]))
    err = _relative_error(model, feats, ptype, q, 2)
    assert err < 1e-5, err


# ---- 4. padding edges ----------------------------------------------------------------------------
def test_padding_edges_change_nothing():
    feats, ptype = make_inputs(jax.random.PRNGKey(5), dim=2, bound=True)
    model = tiny_model(2, feats, homogeneous=False)  # 2 steps: padding must not leak through layer 1 either
    params = model.init(jax.random.PRNGKey(0), feats, ptype)
    out = model.apply(params, feats, ptype)["acc"]

    n, pad = N_NODES, 37
    junk = jax.random.normal(jax.random.PRNGKey(9), (pad, 2)) * 5.0  # garbage geometry on padding edges
    padded = dict(feats)
    padded["senders"] = jnp.concatenate([feats["senders"], jnp.full((pad,), n, jnp.int32)])
    padded["receivers"] = jnp.concatenate([feats["receivers"], jnp.full((pad,), n, jnp.int32)])
    padded["rel_disp"] = jnp.concatenate([feats["rel_disp"], junk])
    padded["rel_dist"] = jnp.concatenate([feats["rel_dist"], jnp.linalg.norm(junk, axis=-1, keepdims=True)])
    out_pad = model.apply(params, padded, ptype)["acc"]
    np.testing.assert_allclose(out_pad, out, rtol=1e-5, atol=1e-6)

    # and the padding edges really are in the graph: a real edge instead changes the output
    changed = dict(padded)
    changed["receivers"] = padded["receivers"].at[-1].set(0)
    changed["senders"] = padded["senders"].at[-1].set(1)
    assert float(jnp.abs(model.apply(params, changed, ptype)["acc"] - out).max()) > 1e-6


# ---- 5. shapes and finiteness on dataset-like inputs ----------------------------------------------
@pytest.mark.parametrize(
    "case,dim,bound,force,homogeneous,bound_axes",
    [
        ("tgv2d", 2, False, False, True, None),
        ("ldc2d", 2, True, False, False, None),
        ("dam2d", 2, True, True, False, None),
        ("ldc3d", 3, True, False, False, (0, 1)),  # walls on x and y, periodic z: bound (N, 4)
    ],
)
def test_shapes_and_finite(case, dim, bound, force, homogeneous, bound_axes):
    feats, ptype = make_inputs(jax.random.PRNGKey(6), dim=dim, bound=bound, force=force)
    if bound_axes is not None:
        feats["bound"] = feats["bound"][:, : 2 * len(bound_axes)]
    ptype = ptype.at[-2:].set(-1)  # padding particles
    expected_irreps = {
        "tgv2d": "5x1o",
        "ldc2d": "5x1o+2x1o+9x0e",
        "dam2d": "5x1o+2x1o+1x1o+9x0e",
        "ldc3d": "5x1o+2x1o+9x0e",
    }[case]
    assert node_irreps(dim, 5, bound, force, homogeneous) == expected_irreps
    model = tiny_model(dim, feats, homogeneous, bound_axes=bound_axes)
    params = model.init(jax.random.PRNGKey(0), feats, ptype)
    acc = model.apply(params, feats, ptype)["acc"]
    assert acc.shape == (N_NODES, dim)
    assert bool(jnp.all(jnp.isfinite(acc)))
    assert float(jnp.abs(acc).max()) > 0


def test_mismatched_node_irreps_raise():
    feats, ptype = make_inputs(jax.random.PRNGKey(0), dim=2, n=8, e=16, bound=True)
    model = SEGNN(node_irreps="5x1o", homogeneous_particles=True, particle_dimension=2, **TINY)
    with pytest.raises(ValueError, match="node irreps"):
        model.init(jax.random.PRNGKey(0), feats, ptype)
    feats["bound"] = feats["bound"][:, :2]  # one walled axis, but bound_axes not given
    model = SEGNN(node_irreps="5x1o+2x1o", homogeneous_particles=True, particle_dimension=2, **TINY)
    with pytest.raises(ValueError, match="bound_axes"):
        model.init(jax.random.PRNGKey(0), feats, ptype)


def test_2d_embedding_gives_zero_z():
    """A 2D input embedded at z = 0 gives a 3D output with z = 0 (z -> -z is a symmetry of the input),
    so cutting acc[:, :2] loses nothing."""
    feats, ptype = make_inputs(jax.random.PRNGKey(8), dim=2, n=8, e=16)
    model = tiny_model(2, feats, homogeneous=True, num_mp_steps=1)
    params = model.init(jax.random.PRNGKey(0), feats, ptype)
    _, state = model.apply(params, feats, ptype, capture_intermediates=True, mutable=["intermediates"])
    out3d = state["intermediates"]["output"]["__call__"][0]
    assert isinstance(out3d, IrrepsArray) and out3d.irreps == Irreps("1x1o")
    np.testing.assert_allclose(out3d.array[:, 2], 0.0, atol=1e-6)


@pytest.mark.parametrize(
    "dim,kw,homogeneous",
    [(2, {}, True), (3, dict(bound=True, force=True, vel_mag=True), False), (2, dict(bound=True), True)],
)
def test_fused_tensor_products_equal_the_e3nn_path(dim, kw, homogeneous):
    """The lmax-1 fast path uses the same parameters and computes the same function as e3nn's
    tensor_product + Linear, in float64 to round-off (gradients too), with the first message
    product projected at the nodes (the default) and with the edge concatenation built first."""
    with jax.enable_x64(True):
        feats, ptype = make_inputs(jax.random.PRNGKey(dim), dim, **kw)
        feats = jax.tree.map(lambda a: a.astype(jnp.float64) if a.dtype == jnp.float32 else a, feats)
        fused = tiny_model(dim, feats, homogeneous, param_dtype=jnp.float64)
        assert fused.node_level_messages
        plain = fused.clone(fused_tensor_products=False)
        params = plain.init(jax.random.PRNGKey(1), feats, ptype)
        out_plain = plain.apply(params, feats, ptype)["acc"]
        assert float(jnp.abs(out_plain).max()) > 1e-3
        loss = lambda m: lambda p: jnp.sum(jnp.sin(m.apply(p, feats, ptype)["acc"]))  # noqa: E731
        g_plain = jax.grad(loss(plain))(params)
        for model in (fused, fused.clone(node_level_messages=False)):
            assert jax.tree.structure(model.init(jax.random.PRNGKey(1), feats, ptype)) == jax.tree.structure(params)
            np.testing.assert_allclose(model.apply(params, feats, ptype)["acc"], out_plain, rtol=1e-10, atol=1e-12)
            for a, b in zip(jax.tree.leaves(jax.grad(loss(model))(params)), jax.tree.leaves(g_plain)):
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-11)
