"""Every bench task runs with jax_enable_x64 on (the SPH solver needs float64); the learned
models must still run in float32. A numpy float64 scalar or a default-dtype initializer in a
parameter makes that parameter float64, and then every matmul it touches runs in float64
(measured: GNS-5-64 training on tgv2d 7.5 -> 13.7 steps/s once fixed)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from random_graph import random_graph_features

from bench.case.checkpoint import load_checkpoint, save_checkpoint
from bench.models.gns import GNS
from bench.models.segnn import segnn_for


def _float64_matmuls(fn, *args) -> list:
    jaxpr = jax.make_jaxpr(fn)(*args)
    found = []

    def walk(j):
        for e in j.eqns:
            if e.primitive.name == "dot_general" and any(str(v.aval.dtype) == "float64" for v in e.outvars):
                found.append(tuple(e.outvars[0].aval.shape))
            for p in e.params.values():
                for q in p if isinstance(p, (list, tuple)) else [p]:
                    inner = getattr(q, "jaxpr", None)
                    if inner is not None:
                        walk(getattr(inner, "jaxpr", inner))

    walk(jaxpr.jaxpr)
    return found


def _models(dim, feats):
    yield GNS(particle_dimension=dim, latent_size=16, num_mp_steps=2)
    yield segnn_for(
        dim,
        has_bound="bound" in feats,
        has_force="force" in feats,
        has_magnitudes="vel_mag" in feats,
        homogeneous_particles=False,
        scalar_units=8,
        num_mp_steps=2,
    )


@pytest.mark.parametrize("dim", [2, 3])
def test_models_stay_float32_under_x64(dim):
    with jax.enable_x64(True):
        feats, ptype = random_graph_features(jax.random.PRNGKey(dim), dim, 20, 80, True, True, True)
        # float32 features, as build_features makes them from stored positions
        feats = jax.tree.map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, feats)
        for model in _models(dim, feats):
            params = model.init(jax.random.PRNGKey(0), feats, ptype)
            wide = [
                jax.tree_util.keystr(p)
                for p, x in jax.tree_util.tree_leaves_with_path(params)
                if x.dtype != jnp.float32
            ]
            assert not wide, f"{type(model).__name__} parameters not float32 under x64: {wide}"
            assert model.apply(params, feats, ptype)["acc"].dtype == jnp.float32

            def loss(p):
                return jnp.sum(model.apply(p, feats, ptype)["acc"] ** 2)

            assert not _float64_matmuls(jax.grad(loss), params), f"{type(model).__name__}: float64 matmuls"


def test_a_float64_checkpoint_restores_as_float32(tmp_path):
    """Checkpoints written before 0.4.0 hold float64 GNS kernels; restored onto the model's
    (float32) template they come back float32 with the same values."""
    feats, ptype = random_graph_features(jax.random.PRNGKey(0), 2, 10, 30)
    model = GNS(particle_dimension=2, latent_size=8, num_mp_steps=1)
    params = model.init(jax.random.PRNGKey(1), feats, ptype)
    opt = optax.adamw(1e-3)
    wide = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    save_checkpoint(
        tmp_path, params=wide, opt_state=opt.init(wide), step=3, jax_key=np.zeros(2, np.uint32), numpy_rng={}, config={}
    )
    template = jax.eval_shape(lambda: params)
    ckpt = load_checkpoint(tmp_path, template, jax.eval_shape(lambda: opt.init(params)))
    assert {x.dtype for x in jax.tree.leaves(ckpt.params)} == {np.dtype(np.float32)}
    for a, b in zip(jax.tree.leaves(ckpt.params), jax.tree.leaves(params)):
        np.testing.assert_array_equal(a, b)
