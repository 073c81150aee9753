"""Rollouts over a horizon, scored for checkpoint selection: did each chunk hold, and did it do
better than standing still?

A chunk *holds* the horizon when its rollout (no relaxation) never diverged
(bench.metrics.divergence: non-finite, fluid beyond the walls, 100x the true kinetic energy) and
its position MSE over the horizon is below that of standing still, every particle left at its
last input position. The second condition keeps an early, nearly static model from counting: it
never leaves the domain, and it never beats doing nothing either."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.metrics.rollout_metrics import MetricComputer, MetricConfig
from bench.relax import RelaxParams


def standing_still_mse(metrics: MetricComputer, traj: np.ndarray, ptype: np.ndarray, isl: int, n_steps: int) -> float:
    """Position MSE over `n_steps` of a "rollout" that leaves every particle at its last input
    position, on the chunk traj (N, >= isl + n_steps, dim): the score of doing nothing, which a
    model's MSE_n has to beat to say anything. `metrics` is a MetricComputer whose metrics include
    "mse" (stride 1), so this MSE is the one the model is scored with (minimum image on periodic
    axes, every particle)."""
    traj = np.asarray(traj)
    truth = np.transpose(traj[:, isl : isl + n_steps], (1, 0, 2))
    frozen = np.broadcast_to(traj[:, isl - 1][None], truth.shape)
    return float(np.mean(metrics.trajectory(frozen, truth, ptype).series["mse"][1]))


@dataclass(frozen=True)
class HorizonOutcome:
    diverged_at: int | None  # first diverged step, None if the rollout stayed sane
    mse: float | None  # position MSE over the steps it held (None: no finite step, or none held)
    still_mse: float  # position MSE of standing still over the whole horizon
    # how it diverged: the walls fluid crossed ("x+"), "energy" (100x the true kinetic energy),
    # "non-finite" or "collapsed" (bench.case.simulator.RolloutResult.diverged_how)
    diverged_how: str | None = None

    @property
    def held(self) -> bool:
        return self.diverged_at is None and self.mse is not None and bool(self.mse < self.still_mse)


class HorizonProbe:
    """The chunks of one split rolled out over `n_steps`; the standing-still MSE of each is
    computed once."""

    def __init__(self, metadata: dict, chunks: list, isl: int, n_steps: int):
        self.chunks, self.isl, self.n_steps = chunks, isl, n_steps
        self.metrics = MetricComputer(metadata, MetricConfig(stride=1, metrics=("mse",)))
        self.still = [self._still_mse(traj, ptype) for traj, ptype in chunks]

    def _truth(self, traj: np.ndarray) -> np.ndarray:
        return np.transpose(np.asarray(traj)[:, self.isl : self.isl + self.n_steps], (1, 0, 2))

    def _still_mse(self, traj: np.ndarray, ptype: np.ndarray) -> float:
        return standing_still_mse(self.metrics, traj, ptype, self.isl, self.n_steps)

    def outcomes(self, sim) -> list[HorizonOutcome]:
        """`sim` (bench.case.simulator.Simulator) rolled out on every chunk."""
        out = []
        for (traj, ptype), still in zip(self.chunks, self.still):
            res = sim.rollout(traj, ptype, self.n_steps, RelaxParams())
            tm = self.metrics.trajectory(res.positions, self._truth(traj), ptype, res.diverged_at)
            mse = tm.time_mean("mse")
            # None, not NaN: the outcomes go into JSON (checkpoints, eval histories)
            how = res.diverged_how if tm.diverged_at == res.diverged_at else "energy"
            out.append(HorizonOutcome(tm.diverged_at, mse if np.isfinite(mse) else None, still, how))
        return out
