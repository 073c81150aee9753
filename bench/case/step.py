"""The one learned-simulator step: graph and features of the input window, model, integration
(adding back the external force a `_g` model leaves out), and the window shifted by the new frame.

Training's pushforward, the trainer's validation rollouts and `bench.case.simulator.Simulator` all call
these, so the three cannot drift apart. Pure functions of a hashable `StepStatic` (model, feature
config, graph, force treatment, input length), traced into the callers' jitted code."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp

from bench.case import graph as nb
from bench.case.features import build_features, integrate


@dataclass(frozen=True)
class StepStatic:
    model: Any  # GNS or SEGNN (flax modules)
    fcfg: Any  # bench.case.features.FeatureConfig
    graph: nb.GraphSpec
    force: Any  # bench.case.external_force.ForceTreatment
    isl: int  # input_seq_length: frames in the window


def graph_features(st: StepStatic, window: jax.Array, ptype: jax.Array, nbrs, stats):
    """(features, updated list) of a window (N, >= isl, dim); the graph is built on frame isl - 1."""
    nbrs = nbrs.update(window[:, st.isl - 1])
    senders, receivers = nb.edges(nbrs)
    return build_features(window, ptype, senders, receivers, stats, st.fcfg), nbrs


def predict_next(st: StepStatic, params, stats, feats: dict, window: jax.Array, ptype: jax.Array) -> jax.Array:
    """The next frame (N, dim) from features `feats` of the window."""
    disp, shift = st.graph.space()
    acc = st.model.apply(params, feats, ptype)["acc"]
    return integrate(acc, window, stats, disp, shift, external_acc=st.force.add_to_prediction(window[:, -1]))


def shift_window(window: jax.Array, nxt: jax.Array) -> jax.Array:
    """Drop the oldest frame, append `nxt`."""
    return jnp.concatenate([window[:, 1:], nxt[:, None]], axis=1)


def model_step(st: StepStatic, params, stats, nbrs, window: jax.Array, ptype: jax.Array):
    """(next frame, updated list): features of the window, then `predict_next`."""
    feats, nbrs = graph_features(st, window, ptype, nbrs, stats)
    return predict_next(st, params, stats, feats, window, ptype), nbrs
