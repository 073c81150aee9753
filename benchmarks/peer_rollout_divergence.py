"""When a peer's rollouts diverge, by bench's own test (bench.metrics.divergence).

Reads the npz that ``benchmarks/peer_lagrangebench_curve.py --final-rollout-steps N --rollout-out F``
writes (predicted and true positions of the validation chunks, for the best and the last
parameters) and prints, per chunk, the first diverged step (non-finite, or fluid more than
LAYER_ALLOWANCE_DX dx past the stored wall layer), the MSE over the horizon (up to that step where
it diverged) and that MSE over the one of leaving every particle at its last input position
(MSE / still), so a peer's model is judged by the rule our tables use.

The wall test needs the dataset's own periodicity: a walled dataset given to LagrangeBench's
SEGNN must say periodic on every axis (its 2D bound feature raises otherwise, LagrangeBench quirk
7), so ``--dataset`` names the original folder, whose metadata.json has the true flags.

Run::

    python benchmarks/peer_rollout_divergence.py lb_segnn_rollouts.npz \\
        --dataset datasets/cpu/2D_LDC_733_0.5kevery50
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from bench.metrics.divergence import first_diverged_step
from bench.particle_types import FLUID


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rollouts", help="npz of peer_lagrangebench_curve.py --rollout-out")
    ap.add_argument(
        "--dataset", required=True, help="the original dataset folder (its metadata.json: bounds, dx, periodicity)"
    )
    args = ap.parse_args()
    meta = json.loads((Path(args.dataset) / "metadata.json").read_text())
    bounds = np.asarray(meta["bounds"], float)
    periodic = np.asarray(meta["periodic_boundary_conditions"], bool)
    dx = float(meta["dx"])
    f = np.load(args.rollouts)
    truth, ptype = f["truth"], f["particle_type"]  # (B, T, N, d) after the input window, (N,)
    fluid = ptype == FLUID
    box = bounds[:, 1] - bounds[:, 0]

    def image(d):  # minimum image on the periodic axes
        return np.where(periodic, d - box * np.round(d / box), d)

    steps = {"best": int(f["best_step"]), "last": int(f["last_step"])}
    print(
        f"{args.rollouts}: {truth.shape[0]} chunks, {truth.shape[1]} steps, walls on axes "
        f"{np.flatnonzero(~periodic).tolist()}"
    )
    for tag in ("best", "last"):
        if f"pred_{tag}" not in f:
            print(f"{tag}: no rollout in the file")
            continue
        pred = f[f"pred_{tag}"]
        for b in range(pred.shape[0]):
            at = first_diverged_step(pred[b], bounds[:, 0], bounds[:, 1], periodic, dx, fluid=fluid)
            n = pred.shape[1] if at is None else at
            err = image(pred[b, :n] - truth[b, :n]) ** 2
            still = image(f["last_input"][b][None] - truth[b, :n]) ** 2
            mse, mse_still = float(np.mean(err)), float(np.mean(still))
            held = "held" if at is None else f"diverged at step {at}"
            print(
                f"{tag} (training step {steps[tag]}), chunk {b}: {held}; MSE {mse:.3e}, MSE / still "
                f"{mse / mse_still:.2f}"
            )


if __name__ == "__main__":
    main()
