"""Autoregressive rollouts of a learned simulator, with or without the Neural SPH relaxation.

Per step, from the window of the last 6 frames:
  model -> integrate (adding back (dt·write_every)² f for `_g` models) -> kinematic particles
  (walls, lid) to the ground truth -> relaxation (if configured) -> shift the window.
Walls are set before relaxing (the relaxation pushes fluid against the true walls); with
`walls_first=False` they are set after it, the authors' order (neuralsph.md §7.5).

The model step and the relaxation are jitted separately and timed separately (per step, after
`block_until_ready`). Either neighbour list overflowing re-allocates it and redoes the step. A
rollout that produces a non-finite position, fluid beyond the walls (bench.metrics.divergence), or a
model or relaxation that collapses particles into clusters (either neighbour list outgrowing
COLLAPSE_FACTOR times its first frame's) stops there and is marked diverged at that step (the
remaining frames are NaN; metrics stop at that step).
Trajectories run one after another: on a CPU a vmapped model is slower than a loop (batched
gathers and scatters; benchmarks/train_throughput.py compares them), so there is nothing to gain.
"""

from __future__ import annotations

import collections
import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from bench.case import graph as nb
from bench.case.features import kinematic_mask
from bench.case.learned_case import LearnedCase
from bench.case.step import StepStatic, model_step, shift_window
from bench.geometry.box import DxGeometry, Geometry
from bench.metrics.divergence import outside_walls, walls_crossed
from bench.overflow import MAX_REALLOCATIONS, StillOverflowing
from bench.particle_types import FLUID
from bench.relax import Relaxation, RelaxParams, relaxation_for

log = logging.getLogger(__name__)

# a graph or relaxation list that must grow beyond this factor of its first frame's has clustered
# particles far outside the weakly compressible band: the rollout is marked diverged at that step
COLLAPSE_FACTOR = nb.COLLAPSE_FACTOR


@dataclass
class RolloutResult:
    positions: np.ndarray  # (n_steps, N, dim) predicted frames (NaN after a divergence)
    model_s: np.ndarray  # (n_steps,) wall time of the model step (features + model + integrate)
    relax_s: np.ndarray  # (n_steps,) wall time of the relaxation (0 without)
    diverged_at: int | None = None  # first diverged predicted frame
    reallocations: int = 0
    # how it diverged: "non-finite", "collapsed" (clustered particles), or the walls fluid left
    # through ("x+", "x+ y-": bench.metrics.divergence.walls_crossed); None while it held
    diverged_how: str | None = None

    @property
    def step_s(self) -> np.ndarray:
        return self.model_s + self.relax_s


@functools.lru_cache(maxsize=16)
def _model_step(st: StepStatic) -> Callable:
    return jax.jit(functools.partial(model_step, st))


_RELAXATIONS: collections.OrderedDict = collections.OrderedDict()
_RELAXATIONS_KEPT = 4


def compiled_relaxation(
    metadata: dict[str, Any], scene, ptype: np.ndarray, viscous: bool, walls: np.ndarray | None = None
) -> tuple[Relaxation, Callable]:
    """The relaxation of a dataset's particle set and its jitted `relax`, shared by every simulator
    of that dataset (a model and its `_g` variant relax alike), the last few kept. walls (N, dim):
    positions whose wall particles the tank's missing wall layers are rebuilt from
    (`RelaxParams.complete_walls`); None relaxes against the stored layer."""
    ptype = np.asarray(ptype, np.int32)
    wall_key = None
    if walls is not None:
        walls = np.asarray(walls, np.float64)
        wall_key = walls[ptype != FLUID].tobytes()
    key = (DxGeometry.from_metadata(metadata), getattr(scene, "name", None), ptype.tobytes(), bool(viscous), wall_key)
    if key not in _RELAXATIONS:
        rlx = relaxation_for(metadata, scene, ptype, walls)
        _RELAXATIONS[key] = (rlx, jax.jit(functools.partial(rlx.relax, viscous=bool(viscous))))
        while len(_RELAXATIONS) > _RELAXATIONS_KEPT:
            _RELAXATIONS.popitem(last=False)
    _RELAXATIONS.move_to_end(key)
    return _RELAXATIONS[key]


@functools.lru_cache(maxsize=8)
def _compiled_carry(rlx: Relaxation) -> Callable:
    return jax.jit(rlx.carry_displacement)


def clear_compiled_relaxations() -> None:
    _RELAXATIONS.clear()
    _compiled_carry.cache_clear()


def forget_neighbour_buffer_sizes() -> None:
    """Every neighbour list the next rollout, training or metric allocates is sized from its own
    frames: the cached relaxations drop the lists they kept and every cell list its remembered
    sizes. The compiled functions stay (a size seen before is still compiled). The harness calls
    this before each task, so that a run's numbers depend on its inputs, not on the runs before
    it in the same process (buffer lengths change the order of floating-point sums)."""
    from bench.sph.cell_list import forget_buffer_sizes

    for rlx, _ in _RELAXATIONS.values():
        rlx.forget_lists()
    forget_buffer_sizes()


class Simulator:
    """A learned simulator bound to one dataset: model, parameters, statistics, graph and force
    treatment (everything `Trainer` resolved), plus the relaxation of that dataset."""

    def __init__(self, model, params, stats, fcfg, graph, force, metadata: dict, scene, isl: int = 6):
        self.model, self.params, self.stats = model, params, stats
        self.fcfg, self.graph, self.force = fcfg, graph, force
        self.metadata, self.scene, self.isl = metadata, scene, isl
        self.geometry = Geometry.from_metadata(metadata)
        self._step = _model_step(StepStatic(model, fcfg, graph, force, isl))
        self.metric_computers: dict = {}  # bench.evaluate keeps its MetricComputers here (compiled once)

    @classmethod
    def from_case(cls, case: LearnedCase, params) -> "Simulator":
        return cls(
            case.model, params, case.stats, case.fcfg, case.graph, case.force, case.metadata, case.scene, case.isl
        )

    def relaxation(
        self, ptype: np.ndarray, viscous: bool, walls: np.ndarray | None = None
    ) -> tuple[Relaxation, Callable]:
        return compiled_relaxation(self.metadata, self.scene, ptype, viscous, walls)

    def rollout(
        self,
        traj: np.ndarray,
        ptype: np.ndarray,
        n_steps: int,
        relax: RelaxParams = RelaxParams(),
        *,
        walls_first: bool = True,
        params_for_step: Callable[[int], Any] | None = None,
        progress: Callable[[int], None] | None = None,
        teacher_forcing: bool = False,
    ) -> RolloutResult:
        """traj (N, T, dim) with T >= isl + n_steps (the ground truth after the inputs gives the
        kinematic particles); returns the n_steps predicted frames.

        teacher_forcing: every step starts from the ground truth's window, not the rollout's own,
        so each frame is one step's error (with the oracle model: what the relaxation alone does
        to a true frame)."""
        traj = np.asarray(traj)
        ptype = np.asarray(ptype, np.int32)
        isl = self.isl
        if traj.ndim != 3 or traj.shape[1] < isl + n_steps:
            raise ValueError(f"trajectory of shape {traj.shape} holds fewer than {isl} + {n_steps} frames")
        n, _, dim = traj.shape
        kin = np.asarray(kinematic_mask(jnp.asarray(ptype)))[:, None]
        kin_j = jnp.asarray(kin)
        dtype = self.stats.acc_std.dtype if traj.dtype == np.float64 else jnp.float32
        traj_j = jnp.asarray(traj, dtype)
        window = traj_j[:, :isl]
        nbrs = nb.allocate(self.graph, np.asarray(window[:, isl - 1]))
        graph0 = nb.capacity(nbrs)
        rlx = rlx_fn = rlx_nbrs = None
        if relax.enabled:
            walls = np.asarray(window[:, isl - 1]) if relax.complete_walls else None
            rlx, rlx_fn = self.relaxation(ptype, relax.viscous, walls)
            rlx_nbrs = rlx.first_list(window[:, isl - 1])
            rlx_pairs0 = rlx_nbrs.idx.shape[1]
            carry = _compiled_carry(rlx) if relax.carried < 1 else None
            moved = jnp.asarray(1.0 - relax.carried, dtype)
        alpha, beta, loops = jnp.asarray(relax.alpha, dtype), jnp.asarray(relax.beta, dtype), jnp.int32(relax.loops)
        lower, upper = np.asarray(self.fcfg.bounds_lo), np.asarray(self.fcfg.bounds_hi)
        # the scene's walls, whatever the model wraps (an imported LagrangeBench model wraps every axis)
        periodic, dx = np.asarray(self.geometry.periodic), self.geometry.dx
        fluid = ~kin[:, 0]
        out = np.full((n_steps, n, dim), np.nan, dtype=np.asarray(traj_j[:1, :1]).dtype)
        model_s = np.zeros(n_steps)
        relax_s = np.zeros(n_steps)
        diverged, diverged_how, reallocs = None, None, 0
        for t in range(n_steps):
            gt = traj_j[:, isl + t]
            params = self.params if params_for_step is None else params_for_step(t)
            t0 = time.perf_counter()
            for _ in range(MAX_REALLOCATIONS):
                nxt, new_nbrs = self._step(params, self.stats, nbrs, window, ptype)
                nxt.block_until_ready()
                if not bool(new_nbrs.did_buffer_overflow):
                    break
                nbrs = nb.grow(
                    self.graph, nbrs, np.asarray(window[:, isl - 1]), growth=1.5, short=int(new_nbrs.overflow)
                )
                reallocs += 1
                if nb.outgrows(nbrs, graph0, COLLAPSE_FACTOR):
                    break
            else:
                raise StillOverflowing("graph")
            if nb.outgrows(nbrs, graph0, COLLAPSE_FACTOR):
                diverged, diverged_how = t, "collapsed"  # the model clustered the last frame's particles
                log.warning(
                    "rollout diverged at step %d: the model clustered particles (graph neighbour list "
                    "> %dx its first frame's)",
                    t + 1,  # 1-based, as every step the suite reports
                    COLLAPSE_FACTOR,
                )
                break
            nbrs = new_nbrs
            model_s[t] = time.perf_counter() - t0
            if walls_first or rlx is None:
                nxt = jnp.where(kin_j, gt, nxt)
            collapsed = False
            if rlx is not None and bool(jnp.all(jnp.isfinite(nxt))):
                t0 = time.perf_counter()
                for attempt in range(MAX_REALLOCATIONS):
                    relaxed, new_rlx_nbrs = rlx_fn(nxt, window[:, -1], rlx_nbrs, alpha, beta, loops)
                    relaxed.block_until_ready()
                    if not bool(new_rlx_nbrs.did_buffer_overflow):
                        break
                    if not bool(jnp.all(jnp.isfinite(relaxed))):
                        collapsed = True  # blew up inside the loops: no list size can hold it
                        break
                    # the overflow happened inside the loops: size the list on the densest state seen
                    candidates = [nxt] + ([relaxed] if bool(jnp.all(jnp.isfinite(relaxed))) else [])
                    extra = 4 * (attempt + 1)
                    rlx_nbrs = max((rlx.allocate(c, extra) for c in candidates), key=lambda lst: lst.idx.shape[1])
                    reallocs += 1
                    if rlx_nbrs.idx.shape[1] > COLLAPSE_FACTOR * rlx_pairs0:
                        collapsed = True
                        break
                else:
                    # no capacity holds the state (particles out of the cell grid, or clustered past
                    # what the growth reaches): a degenerate state, the rollout's divergence
                    collapsed = True
                if not collapsed:
                    if attempt:  # re-allocated in this step: later rollouts start from this size
                        rlx.keep_list(new_rlx_nbrs)
                    rlx_nbrs = new_rlx_nbrs
                    if carry is not None and not teacher_forcing:
                        window = carry(window, nxt, relaxed, moved)
                nxt = relaxed
                relax_s[t] = time.perf_counter() - t0
                if not walls_first:
                    nxt = jnp.where(kin_j, gt, nxt)
            if collapsed:
                diverged, diverged_how = t, "collapsed"
                log.warning(
                    "rollout diverged at step %d: the relaxation collapsed particles into clusters "
                    "(3 dx neighbour buffer > %dx its initial size, or no size holds the state)",
                    t + 1,
                    COLLAPSE_FACTOR,
                )
                break
            frame = np.asarray(nxt)
            out[t] = frame
            if not np.isfinite(frame).all() or outside_walls(frame, lower, upper, periodic, dx, fluid):
                diverged = t
                diverged_how = (
                    " ".join(walls_crossed(frame, lower, upper, periodic, dx, fluid))
                    if np.isfinite(frame).all()
                    else "non-finite"
                )
                out[t:] = np.nan
                log.warning(
                    "rollout diverged at step %d (%s)",
                    t + 1,
                    diverged_how if diverged_how == "non-finite" else f"fluid beyond the {diverged_how} wall",
                )
                break
            window = shift_window(window, gt if teacher_forcing else nxt)
            if progress is not None:
                progress(t + 1)
        return RolloutResult(out, model_s, relax_s, diverged, reallocs, diverged_how)


class OracleModel:
    """A "model" whose output is its parameters: with `oracle_params_for_step`, the normalised
    ground-truth acceleration of each step (minus the external force for `_g`), so a rollout
    must reproduce the stored trajectory to round-off (checks integration, force add-back, walls)."""

    def apply(self, params, features, particle_type):
        del features, particle_type
        return {"acc": params}


def oracle_params_for_step(sim: Simulator, traj: np.ndarray) -> Callable[[int], jax.Array]:
    """params_for_step(t) for OracleModel: the ground truth's normalised acceleration at step t."""
    from bench.case.features import target_acceleration

    disp, _ = sim.graph.space()
    traj_j = jnp.asarray(traj, sim.stats.acc_std.dtype)
    isl = sim.isl

    def params_for_step(t: int) -> jax.Array:
        target = target_acceleration(traj_j, sim.stats, disp, isl, t)
        r_t = traj_j[:, isl - 1 + t]
        return sim.force.subtract_from_normalized_target(target, r_t, sim.stats)

    return params_for_step


def load_simulator(checkpoint: str | Path, dataset_dir: str | Path | None = None) -> tuple[Simulator, LearnedCase]:
    """A Simulator from a training checkpoint folder (`.../best` or `.../latest`) and a dataset
    (default: the one it was trained on). Returns (simulator, the resolved case: config,
    dataset_dir, metadata, scene, statistics, features, graph, model). Reads the metadata, the
    training split's particle tags and one window of the validation split; no Trainer is built
    and no training data loaded.

    A checkpoint of another scene or dimension than the dataset is refused with the reason."""
    from bench.case.checkpoint import load_checkpoint
    from bench.case.config import CaseConfig
    from bench.data.h5format import first_frames
    from bench.data.metadata import load_metadata
    from bench.scenes import scene_from_metadata

    checkpoint = Path(checkpoint)
    if not (checkpoint / "checkpoint.msgpack").is_file():
        hint = (
            " (pass the run's best/ or latest/ folder)"
            if (checkpoint / "best").is_dir() or (checkpoint / "latest").is_dir()
            else ""
        )
        raise ValueError(f"{checkpoint}: no checkpoint.msgpack here{hint}")
    raw = load_checkpoint(checkpoint)
    config = CaseConfig.from_record(raw.config)
    trained_on = raw.extra.get("dataset_dir")
    if dataset_dir is None:
        if trained_on is None:
            raise ValueError(f"{checkpoint}: the checkpoint does not record its dataset; pass --dataset")
        dataset_dir = trained_on
    meta = load_metadata(dataset_dir)
    scene = scene_from_metadata(meta)
    want_scene, want_dim = raw.extra.get("scene"), raw.extra.get("dim")
    if want_dim is not None and int(meta["dim"]) != int(want_dim):
        raise ValueError(
            f"checkpoint {checkpoint} is a {want_dim}D model; dataset {dataset_dir} is {meta['dim']}D: "
            f"use a {want_dim}D dataset of scene {want_scene}"
        )
    if want_scene is not None and scene is not None and scene.name != want_scene:
        raise ValueError(
            f"checkpoint {checkpoint} was trained on {want_scene}; dataset {dataset_dir} is {scene.name}: "
            f"evaluate it on a {want_scene} dataset"
        )
    case = LearnedCase.resolve(config, dataset_dir)
    sample = first_frames(dataset_dir, "valid", case.isl)
    window = np.swapaxes(sample.position, 0, 1)
    try:
        params = load_checkpoint(
            checkpoint, case.parameter_shapes(window, np.asarray(sample.particle_type, np.int32))
        ).params
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(
            f"checkpoint {checkpoint} does not fit dataset {dataset_dir} ({config.model}, "
            f"{meta['case']} {meta['dim']}D): {e}; use the dataset it was trained on"
        ) from e
    return Simulator.from_case(case, params), case
