"""`bench datasets verify`: check a dataset folder and report every problem in one line each."""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.data.errors import DatasetError
from bench.data.h5format import PARTICLE_TYPES, SPLITS, open_split, read_trajectory, trajectory_keys
from bench.data.metadata import LAGRANGEBENCH_KEYS, box_size, load_metadata, periodic_axes
from bench.data.statistics import normalization_statistics
from bench.scenes import scene_from_metadata

FRAME_CHUNK = 1000  # frames read at a time for the value checks, so paper-size files fit in memory
BOUNDS_TOLERANCE = 1e-5  # relative to the box; float32 storage may round a wrapped position onto hi


@dataclass
class VerifyReport:
    folder: str
    summary: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def problem(self, path, text: str) -> None:
        self.problems.append(f"{path}: {text}")

    def text(self) -> str:
        lines = [f"dataset {self.folder}"]
        lines += [f"  {s}" for s in self.summary]
        lines += [f"  note: {n}" for n in self.notes]
        lines += [f"ERROR {p}" for p in self.problems]
        lines.append("OK" if self.ok else f"FAILED: {len(self.problems)} problem(s)")
        return "\n".join(lines)


def verify_dataset(folder: str | Path, check_statistics: bool = False) -> VerifyReport:
    folder = Path(folder)
    report = VerifyReport(str(folder))
    try:
        metadata = load_metadata(folder)
    except DatasetError as e:
        report.problems.append(str(e))
        return report
    dim = metadata["dim"]
    meta_path = folder / "metadata.json"
    absent = [k for k in LAGRANGEBENCH_KEYS if k not in metadata]
    if absent:
        report.notes.append(
            f"metadata lacks informational key(s) {', '.join(absent)} (LagrangeBench does not read them)"
        )
    scene = scene_from_metadata(metadata)
    periodic = np.array(periodic_axes(metadata))
    pbc_meta = metadata["periodic_boundary_conditions"][:dim]
    if scene is not None and tuple(pbc_meta) != scene.periodic:
        report.notes.append(
            f"metadata periodic_boundary_conditions {pbc_meta} differ from the {scene.name} scene's "
            f"{list(scene.periodic)} "
            "(jax-sph writes all True); the scene's are used"
        )
    lo = np.asarray(metadata["bounds"], dtype=np.float64)[:, 0]
    box = box_size(metadata)
    tol = BOUNDS_TOLERANCE * box
    report.summary.append(
        f"{metadata.get('case', '?')} {dim}D, dx {metadata['dx']}, dt {metadata['dt']} x {metadata['write_every']}, "
        f"box {box.tolist()}, R {metadata['default_connectivity_radius']}, periodic {periodic.tolist()}"
    )

    counts = {}
    stats_input = []
    for split in SPLITS:
        try:
            f = open_split(folder, split)
        except DatasetError as e:
            report.problems.append(str(e))
            continue
        with f:
            path = folder / f"{split}.h5"
            keys = trajectory_keys(f)
            if not keys:
                report.problem(path, "holds no trajectory groups")
                continue
            lengths, n_particles = set(), set()
            for key in keys:
                where = f"{path}[{key}]"
                try:
                    traj_meta = _check_trajectory(f, key, where, metadata, lo, box, tol, periodic, report)
                except DatasetError as e:
                    report.problems.append(str(e))
                    continue
                if traj_meta is None:
                    continue
                lengths.add(traj_meta[0])
                n_particles.add(traj_meta[1])
                if check_statistics and not report.problems:  # statistics are compared only then
                    t = read_trajectory(f, key)
                    stats_input.append((t.position, t.particle_type))
            if len(lengths) > 1:
                report.problem(
                    path, f"trajectories have different lengths {sorted(lengths)}; LagrangeBench reads T from the first"
                )
            counts[split] = len(keys)
            report.summary.append(f"{split}: {len(keys)} trajectories, T {sorted(lengths)}, N {sorted(n_particles)}")

    for split, key in (("train", "num_trajs_train"), ("test", "num_trajs_test"), ("valid", "num_trajs_test")):
        if key in metadata and split in counts and metadata[key] != counts[split]:
            report.problem(meta_path, f"{key} is {metadata[key]} but {split}.h5 holds {counts[split]} trajectories")

    _check_force_file(folder, metadata, scene, report)
    if check_statistics and stats_input and not report.problems:
        recomputed = normalization_statistics(stats_input, box, periodic)
        for k, v in recomputed.items():
            if not np.allclose(v, metadata[k], rtol=1e-3, atol=1e-9):
                report.problem(meta_path, f"{k} {metadata[k]} differs from the recomputed {v}")
        report.summary.append(
            "statistics: recomputed vel/acc mean and std match metadata" if report.ok else "statistics: mismatch"
        )
    return report


def _check_trajectory(f, key, where, metadata, lo, box, tol, periodic, report) -> tuple[int, int] | None:
    group = f.get(key)
    if group is None or not hasattr(group, "keys"):
        report.problem(where, "is not a trajectory group")
        return None
    for name in ("position", "particle_type"):
        if name not in group:
            report.problem(where, f"has no '{name}' dataset")
            return None
    pos, ptype = group["position"], group["particle_type"]
    dim = metadata["dim"]
    if pos.ndim != 3 or pos.shape[2] != dim:
        report.problem(where, f"position has shape {pos.shape}, expected (T, N, {dim}) for a {dim}D dataset")
        return None
    if pos.dtype != np.float32:
        report.problem(where, f"position is {pos.dtype}, LagrangeBench stores float32")
    if ptype.shape != (pos.shape[1],):
        report.problem(where, f"particle_type has shape {ptype.shape}, expected ({pos.shape[1]},) to match position")
        return None
    if not np.issubdtype(ptype.dtype, np.integer):
        report.problem(where, f"particle_type is {ptype.dtype}, expected integers")
        return None
    try:
        tags = ptype[()]
    except OSError as e:
        raise DatasetError(where, f"particle_type cannot be read ({e})", "the file is corrupt; regenerate it") from None
    bad = sorted(set(np.unique(tags).tolist()) - set(PARTICLE_TYPES))
    if bad:
        report.problem(where, f"particle_type holds unknown tags {bad}; allowed {list(PARTICLE_TYPES)}")
    if pos.shape[1] > metadata["num_particles_max"]:
        report.problem(where, f"{pos.shape[1]} particles exceed num_particles_max {metadata['num_particles_max']}")
    real = tags != -1
    for start in range(0, pos.shape[0], FRAME_CHUNK):
        try:
            chunk = pos[start : start + FRAME_CHUNK][:, real]
        except OSError as e:
            raise DatasetError(
                where, f"position cannot be read ({e})", "the file is truncated or corrupt; regenerate it"
            ) from None
        finite = np.isfinite(chunk)
        if not finite.all():
            t, i, _ = np.argwhere(~finite)[0]
            report.problem(where, f"position has NaN/inf values (first at frame {start + t}, particle {i})")
            return pos.shape[0], pos.shape[1]
        outside = (chunk < lo - tol) | (chunk > lo + box + tol)
        if outside.any():
            t, i, d = np.argwhere(outside)[0]
            report.problem(
                where,
                f"particle {i} at frame {start + t} is outside the bounds on axis {d} "
                f"({chunk[t, i, d]:.6g} not in [{lo[d]:.6g}, {lo[d] + box[d]:.6g}])",
            )
            return pos.shape[0], pos.shape[1]
    return pos.shape[0], pos.shape[1]


def _check_force_file(folder: Path, metadata: dict, scene, report: VerifyReport) -> None:
    path = folder / "force.py"
    if scene is not None and scene.has_external_force and not path.is_file():
        report.problem(
            path,
            f"missing; {scene.name} has an external force and LagrangeBench needs force_fn; "
            f"regenerate with `bench datasets generate {scene.name}`",
        )
        return
    if path.is_file():
        try:
            tree = ast.parse(path.read_text())
        except SyntaxError as e:
            report.problem(path, f"is not valid Python ({e.msg}, line {e.lineno})")
            return
        if not any(isinstance(n, ast.FunctionDef) and n.name == "force_fn" for n in tree.body):
            report.problem(path, "defines no function force_fn(r)")
