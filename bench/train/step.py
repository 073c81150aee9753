"""The jitted training step: noise, graph and features, pushforward, target, loss and the AdamW
update, for a batch of windows; and the validation rollout. Compiled once per static setup
(`TrainStatic`) and shared by every Trainer with the same one.

One training step (step s, batch of B windows of isl + 1 + max(unrolls) frames):
  1. random-walk noise on the input window (key fold_in(run key, s), split per item; walls get none);
  2. graph on the noisy most recent input frame, features (`build_features`);
  3. pushforward: u times, without gradient: model -> integrate (from the clean window, walls not
     reset, as LagrangeBench) -> shift window -> new graph and features;
  4. target = target_acceleration(noisy window, unroll=u); loss `masked_mse`; AdamW update.
Every function returns which neighbour buffer ran short (bits); the caller re-allocates and redoes
the step.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax

from bench.case import graph as nb
from bench.case import step as case_step
from bench.case.external_force import ForceTreatment
from bench.case.features import FeatureConfig, kinematic_mask, target_acceleration
from bench.case.step import StepStatic
from bench.train.noise import random_walk_noise
from bench.train.objective import make_optimizer, masked_mse, near_wall_weight


@dataclass(frozen=True)
class TrainStatic:
    model: Any  # GNS or SEGNN (flax modules)
    fcfg: FeatureConfig
    graph: nb.GraphSpec
    noise_std: float
    wall_loss_weight: float
    isl: int
    optimizer_key: tuple  # optimizer_settings(config)
    force: ForceTreatment
    # LagrangeBench SUMS the per-sample gradients over the batch (its loss is their mean); bench
    # averages them, so the step size does not depend on batch_size. True: LagrangeBench's sum
    # (the step-parity tests set it; no training spec does)
    sum_batch_gradients: bool = False


@functools.lru_cache(maxsize=16)
def compiled_training(st: TrainStatic) -> dict[str, Any]:
    """{optimizer, loss_and_grad, train_step, init_features, validation_rollout} for `st`."""
    model, fcfg, isl = st.model, st.fcfg, st.isl
    disp, shift = st.graph.space()
    optimizer = make_optimizer(st.optimizer_key)

    step_static = StepStatic(model, fcfg, st.graph, st.force, isl)

    def graph_features(window, ptype, nbrs, stats):
        return case_step.graph_features(step_static, window, ptype, nbrs, stats)

    def prepare(params, stats, nbrs, pos, ptype, key, unroll):
        """One sample (N, W, dim) -> (features after the pushforward, target, loss weight, overflow)."""
        noisy = random_walk_noise(key, pos, ptype, st.noise_std, isl, shift_fn=shift)
        feats, nbrs_s = graph_features(noisy, ptype, nbrs, stats)
        weight = near_wall_weight(nbrs_s, ptype, st.wall_loss_weight)
        target = target_acceleration(noisy, stats, disp, isl, unroll)
        # _g: the force at the target's middle frame, the most recent (noisy) input after the unroll
        r_t = jax.lax.dynamic_index_in_dim(noisy, isl - 1 + unroll, axis=1, keepdims=False)
        target = st.force.subtract_from_normalized_target(target, r_t, stats)

        def body(_, carry):
            window, feats, nbrs_s = carry
            window = case_step.shift_window(
                window, case_step.predict_next(step_static, params, stats, feats, window, ptype)
            )
            feats, nbrs_s = graph_features(window, ptype, nbrs_s, stats)
            return window, feats, nbrs_s

        # starts from the clean window (LagrangeBench), first features noisy
        _, feats, nbrs_s = jax.lax.fori_loop(0, unroll, body, (pos[:, :isl], feats, nbrs_s))
        return jax.lax.stop_gradient(feats), target, weight, nbrs_s.overflow  # which buffer ran short (bits)

    def batch_loss(params, feats, targets, weights, ptypes):
        # lax.map, not vmap: a vmapped model batches its gathers and segment sums, which XLA on a
        # CPU runs several times slower (benchmarks/train_throughput.py compares the two)
        pred = jax.lax.map(lambda fp: model.apply(params, fp[0], fp[1])["acc"], (feats, ptypes))
        if st.wall_loss_weight == 1.0:
            losses = jax.vmap(masked_mse)(pred, targets, ptypes)
        else:
            losses = jax.vmap(masked_mse)(pred, targets, ptypes, weights)
        return jnp.sum(losses) if st.sum_batch_gradients else jnp.mean(losses)

    @jax.jit
    def loss_and_grad(params, stats, nbrs, pos, ptypes, keys, unroll):
        """(the mean loss over the batch, its gradient, overflow bits); with sum_batch_gradients
        the gradient of the summed loss."""
        feats, targets, weights, overflow = jax.lax.map(
            lambda args: prepare(params, stats, nbrs, *args, unroll), (pos, ptypes, keys)
        )
        loss, grads = jax.value_and_grad(batch_loss)(params, feats, targets, weights, ptypes)
        if st.sum_batch_gradients:
            loss = loss / pos.shape[0]
        return loss, grads, jnp.bitwise_or.reduce(overflow)

    @jax.jit
    def train_step(params, opt_state, stats, nbrs, pos, ptypes, keys, unroll):
        loss, grads, overflow = loss_and_grad(params, stats, nbrs, pos, ptypes, keys, unroll)
        updates, new_opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), new_opt_state, loss, overflow

    @jax.jit
    def init_features(stats, nbrs, pos, ptype):
        feats, nbrs = graph_features(pos, ptype, nbrs, stats)
        return feats

    @jax.jit
    def validation_rollout(params, stats, nbrs, traj, ptype):
        """traj (N, isl + n, dim): per-step MSE (n,) and overflow."""
        kin = kinematic_mask(ptype)[:, None]
        truth = jnp.moveaxis(traj[:, isl:], 1, 0)  # (n, N, dim)

        def step(carry, gt):
            window, nbrs_s = carry
            nxt, nbrs_s = case_step.model_step(step_static, params, stats, nbrs_s, window, ptype)
            nxt = jnp.where(kin, gt, nxt)
            window = case_step.shift_window(window, nxt)
            return (window, nbrs_s), jnp.mean(disp(nxt, gt) ** 2)

        (_, nbrs_s), mse = jax.lax.scan(step, (traj[:, :isl], nbrs), truth)
        return mse, nbrs_s.overflow

    return dict(
        optimizer=optimizer,
        loss_and_grad=loss_and_grad,
        train_step=train_step,
        init_features=init_features,
        validation_rollout=validation_rollout,
    )
