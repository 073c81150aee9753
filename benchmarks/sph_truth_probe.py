"""One run of a scene's ground truth with solver options changed, probed as it goes: the fluid in
pairs (nearest fluid neighbour closer than 0.5 dx), the bulk's p99 of |rho/rho0 - 1| (the
summation density of `bench datasets validate`'s bulk, against all three wall layers), and the
bulk particles whose summation density is below the band while their carried (continuity) density
is not. No dataset is written; a run that fails says where.

    python benchmarks/sph_truth_probe.py dam2d --preset verdict --seed 0 --frames 400 \
        --set particle_shifting=1.0 [--set density_diffusion=0.1] [--json out.json]

`--set FIELD=VALUE` changes one SPHConfig field (bench/sph/solver.py) of the preset's
configuration, which holds the preset's own regularisation (the verdict DAM: particle shifting 0.5
and bulk summation); `--set particle_shifting=0 --set bulk_summation=0` is the authors' scheme there.
docs/findings.md ("The DAM
ground truth: tensile correction, particle shifting, density diffusion") has its tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
from scipy.spatial import cKDTree

jax.config.update("jax_enable_x64", True)

from bench.particle_types import FLUID  # noqa: E402
from bench.scene_setup import (  # noqa: E402
    initial_velocity,
    prescribed_wall_velocity,
    production_config,
    production_particles,
    relax_lattice,
)
from bench.scenes import get_scene  # noqa: E402
from bench.sph.solver import SimulationError, SPHConfig, SPHSolver  # noqa: E402
from bench.validation import DENSITY_BAND, PAIRED_DX, bulk_density  # noqa: E402


def _overrides(items: list[str]) -> dict:
    fields = {f.name for f in dataclasses.fields(SPHConfig)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--set {item!r}: give FIELD=VALUE with FIELD one of {', '.join(sorted(fields))}")
        out[key] = value.lower() in ("1", "true") if key == "bulk_summation" else float(value)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("--preset", default="verdict")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--every", type=int, default=25, help="probe every this many frames")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--json", default=None, help="write the probes here")
    args = ap.parse_args(argv)
    scene = get_scene(args.scene)
    over = _overrides(args.set)
    cfg = production_config(scene, args.preset, **over)
    preset = scene.presets[args.preset]
    relaxed = relax_lattice(scene, args.preset, args.seed)
    r, tags = production_particles(scene, args.preset, relaxed)
    solver = SPHSolver(cfg, tags, prescribed_wall_velocity(scene, tags))
    fluid = tags == FLUID
    u = np.zeros_like(r)
    u[fluid] = initial_velocity(scene, r[fluid])
    state, nbrs = solver.initial_state(r, u)
    data = SimpleNamespace(
        scene=SimpleNamespace(dim=scene.dim), dx=cfg.dx, periodic=np.asarray(cfg.periodic), box=np.asarray(cfg.box)
    )
    boxsize = np.where(data.periodic, data.box, 1e9)
    print(f"{args.scene} [{args.preset}] seed {args.seed}, {args.frames} frames, options {over or 'none'}")
    print("frame  paired  bulk p99  bulk n  sparse (summation < band, carried in it)")
    rows, failed, t0 = [], None, time.time()
    for frame in range(1, args.frames + 1):
        try:
            state, nbrs = solver.advance(state, nbrs, preset.write_every, where=f"frame {frame}")
        except SimulationError as e:
            failed = {"frame": frame, "error": str(e)}
            print(f"FAILED at frame {frame}: {e}")
            break
        if frame % args.every:
            continue
        pos = np.asarray(state.r)
        rho, bulk = bulk_density(pos, fluid, data)
        wrapped = np.where(data.periodic, np.mod(pos, data.box), pos)
        nearest = cKDTree(wrapped[fluid], boxsize=boxsize).query(wrapped[fluid], k=2)[0][:, 1]
        paired = float(np.mean(nearest < PAIRED_DX * cfg.dx))
        p99 = float(np.quantile(np.abs(rho[bulk] - 1.0), 0.99)) if bulk.any() else float("nan")
        carried = np.asarray(state.rho)
        sparse = int((bulk & (rho < 1 - DENSITY_BAND) & (np.abs(carried - 1) < DENSITY_BAND)).sum())
        rows.append({"frame": frame, "paired": paired, "p99": p99, "bulk": int(bulk.sum()), "sparse": sparse})
        print(f"{frame:5d}  {paired:6.2%}  {p99:8.4f}  {int(bulk.sum()):6d}  {sparse:4d}   ({time.time() - t0:.0f} s)")
    if rows:
        beyond = [r["frame"] for r in rows if r["p99"] > DENSITY_BAND]
        print(
            f"summary: {'failed at frame ' + str(failed['frame']) if failed else 'held'}; paired at most "
            f"{max(r['paired'] for r in rows):.2%}; bulk p99 at most {max(r['p99'] for r in rows):.3f}, beyond the "
            f"band in {len(beyond)} of {len(rows)} probes (first: {beyond[0] if beyond else '-'})"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"options": over, "rows": rows, "failed": failed}, indent=1))


if __name__ == "__main__":
    main()
