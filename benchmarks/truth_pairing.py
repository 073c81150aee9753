"""A dataset's ground truth over time: fluid in pairs (nearest fluid neighbour closer than 0.5 dx),
fluid at the upper wall of the last axis (within 1.5 dx of its stored layer: a dam break's
ceiling), and the bulk's p99 of |rho/rho0 - 1| (bench datasets validate's density band), per frame
(every --every frames), the median and the largest over the dataset's runs.

    python benchmarks/truth_pairing.py datasets/verdict/2D_DAM_1622_3kevery50 [--every 25]

docs/findings.md ("The DAM ground truth past t = 5.4") has its table for the verdict DAM set.
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.spatial import cKDTree

from bench.particle_types import FLUID
from bench.validation import PAIRED_DX, bulk_density, load_for_validation


def frame_numbers(r: np.ndarray, fluid: np.ndarray, data, ceiling: float | None) -> tuple[int, int, float]:
    boxsize = np.where(data.periodic, data.box, 1e9)
    rw = np.where(data.periodic, np.mod(r, data.box), r)
    nearest = cKDTree(rw[fluid], boxsize=boxsize).query(rw[fluid], k=2)[0][:, 1]
    rho, bulk = bulk_density(r, fluid, data)
    on_ceiling = 0 if ceiling is None else int((rw[fluid, -1] > ceiling - 1.5 * data.dx).sum())
    p99 = float(np.quantile(np.abs(rho[bulk] - 1.0), 0.99)) if bulk.any() else float("nan")
    return int((nearest < PAIRED_DX * data.dx).sum()), on_ceiling, p99


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--every", type=int, default=25, help="frame interval")
    args = ap.parse_args(argv)
    data = load_for_validation(args.dataset)
    fluid = data.tags == FLUID
    walls = data.runs[0][0][~fluid]
    ceiling = float(walls[:, -1].max()) if (~fluid).any() and not data.periodic[-1] else None
    n_frames = min(len(run) for run in data.runs)
    print(
        f"{args.dataset}: {len(data.runs)} runs, {int(fluid.sum())} fluid particles, dx {data.dx:g}; median (largest)"
    )
    print(f"frame      t   paired < {PAIRED_DX:g} dx   at the ceiling   bulk p99 |rho/rho0 - 1|")
    for k in range(0, n_frames, args.every):
        a = np.array([frame_numbers(run[k], fluid, data, ceiling) for run in data.runs])
        print(
            f"{k:5d} {k * data.frame_dt:6.2f}   {np.median(a[:, 0]):6.0f} ({a[:, 0].max():4.0f})"
            f"      {np.median(a[:, 1]):5.0f} ({a[:, 1].max():3.0f})"
            f"     {np.median(a[:, 2]):.3f} ({np.max(a[:, 2]):.3f})"
        )


if __name__ == "__main__":
    main()
