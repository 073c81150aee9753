"""Validation during training: the validation loss (rollouts of eval_rollout_steps on the first
eval_n_trajs validation chunks, kinematic particles set to the truth; the mean over chunks of the
mean over steps of the position MSE) and, for checkpoint selection, how those chunks fare over a
longer horizon without relaxation (bench.horizon)."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from bench.case import graph as nb
from bench.case.simulator import Simulator
from bench.data.h5format import read_split
from bench.evaluate import chunks_of
from bench.horizon import HorizonOutcome, HorizonProbe
from bench.overflow import MAX_REALLOCATIONS, StillOverflowing

logger = logging.getLogger(__name__)


class Validation:
    """The validation of one training. `fns["validation_rollout"]` is the jitted rollout
    (bench.train.step), read at each call."""

    def __init__(self, config, dataset_dir: Path, metadata: dict[str, Any], scene, graph: nb.GraphSpec, fns: dict):
        self.config, self.dataset_dir, self.metadata, self.scene = config, dataset_dir, metadata, scene
        self.graph, self.fns = graph, fns
        self._samples: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.nbrs = None  # the list the last validation held with (later ones start from its size)
        self._first: dict[int, dict[str, int]] = {}  # chunk -> its first frame's list capacity
        self._horizon_probe: HorizonProbe | None = None
        self.n_reallocations = 0

    def samples(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The first eval_n_trajs validation chunks, each (N, isl + eval_rollout_steps, dim)."""
        if self._samples is None:
            isl, n = self.config.input_seq_length, self.config.eval_rollout_steps
            trajs = read_split(self.dataset_dir, "valid")
            shortest = min(t.position.shape[0] for t in trajs)
            if isl + n > shortest and shortest > isl:
                # a short validation split (e.g. the tiny 3D channel): validate on what it holds
                logger.warning(
                    "validation trajectories hold %d frames: validating on %d rollout steps instead of %d",
                    shortest,
                    shortest - isl,
                    n,
                )
                n = shortest - isl
            self._samples = chunks_of(trajs, isl, n, self.config.eval_n_trajs)
        return self._samples

    def loss(self, params, stats) -> float:
        """Mean over the validation chunks of the mean position MSE over the rollout steps; inf
        when a rollout clusters its particles (its neighbour list outgrows nb.COLLAPSE_FACTOR times
        its first frame's), which then scores as diverged instead of growing the list toward N^2."""
        isl = self.config.input_seq_length
        losses = []
        for i, (traj, ptype) in enumerate(self.samples()):
            if i not in self._first:  # the size each chunk's first frame needs, once per training
                self._first[i] = nb.capacity(nb.allocate(self.graph, traj[:, isl - 1]))
            if self.nbrs is None or self.nbrs.reference_position.shape[0] != traj.shape[0]:
                self.nbrs = nb.allocate(self.graph, traj[:, isl - 1])
            nbrs = self.nbrs
            for _ in range(MAX_REALLOCATIONS):
                mse, overflow = self.fns["validation_rollout"](params, stats, nbrs, traj, ptype)
                if not bool(overflow):
                    self.nbrs = nbrs
                    losses.append(float(jnp.mean(mse)))
                    break
                self.n_reallocations += 1
                # a clustering model overflows again soon: grow 2x (each new capacity recompiles the rollout)
                nbrs = nb.grow(self.graph, nbrs, traj[:, isl - 1], growth=2.0, short=int(overflow))
                if nb.outgrows(nbrs, self._first[i]):
                    logger.warning(
                        "validation rollout %d clustered its particles (neighbour list > %gx its first "
                        "frame's): scored as diverged",
                        i,
                        nb.COLLAPSE_FACTOR,
                    )
                    losses.append(math.inf)
                    break
                logger.warning("neighbour list overflow in validation: re-allocated, redoing the rollout")
            else:
                raise StillOverflowing("validation graph")
        return float(np.mean(losses))

    def horizon(self) -> int:
        """The rollout length of `select_rollout_steps` (0: selection by validation MSE alone)."""
        n = self.config.select_rollout_steps
        if n >= 0:
            return n
        preset = (self.metadata.get("bench") or {}).get("preset")
        if self.scene is None or preset is None:
            raise ValueError(
                f"{self.dataset_dir}: select_rollout_steps -1 needs the scene's test horizon, but the "
                "metadata names no bench scene/preset; set select_rollout_steps to a step count"
            )
        return self.scene.preset(preset).n_rollout_steps

    def horizon_outcomes(self, sim: Simulator) -> list[HorizonOutcome]:
        """Each of the first eval_n_trajs validation chunks rolled out by `sim` without relaxation
        over `horizon()` steps: diverged step, MSE, and the MSE of standing still."""
        if self._horizon_probe is None:
            isl, n = self.config.input_seq_length, self.horizon()
            chunks = chunks_of(read_split(self.dataset_dir, "valid"), isl, n, self.config.eval_n_trajs)
            self._horizon_probe = HorizonProbe(self.metadata, chunks, isl, n)
        return self._horizon_probe.outcomes(sim)
