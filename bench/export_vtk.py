"""`bench export vtk`: one trajectory as a VTK time series for ParaView.

Each frame is one `.vtu` file (VTK XML UnstructuredGrid with one "vertex" cell per particle),
written with meshio: .vtu rather than .vtp, because meshio has no PolyData writer; ParaView opens
both the same way for particles. A `.pvd` Collection lists the frames with their physical times:

    <VTKFile type="Collection"><Collection><DataSet timestep="t" file="NAME_frame00006.vtu"/>...

Point data of every frame:
  velocity       backward difference over one stored frame, dt * write_every (minimum image on
                 periodic axes, bench/frame_kinematics.py); 3 components, z = 0 in 2D (points too),
                 as ParaView's glyph filters expect
  density        rho/rho_ref (bench.render.particle_density); NaN in a frame with non-finite positions
  particle_type  int32 (0 fluid, 1 wall, 2 moving wall, 3 rigid, -1 padding)

Inputs:
  rollout folder  two series: `rollout_trajK.pvd` (the model's steps) and `truth_trajK.pvd` (the
                  same steps of the ground truth), files `NAME_stepSSSS_frameFFFFF.vtu`: the rollout
                  step (1-based) and its frame in the dataset trajectory, so both series share their
                  times; step 1's velocity differences against the last input frame.
  dataset folder  `SPLIT_trajK.pvd`, files `SPLIT_trajK_frameFFFFF.vtu`: every frame of trajectory K
                  of a split (LagrangeBench format); frame 0 has no frame before it and takes frame
                  1's velocity.
Time of frame i: i * dt * write_every. `every` keeps every N-th frame (velocities still come from
consecutive stored frames). The output folder is written atomically (bench.atomic.atomic_folder).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from bench.atomic import atomic_folder
from bench.data.errors import DatasetError
from bench.data.h5format import open_split, read_trajectory, trajectory_keys
from bench.data.metadata import load_metadata
from bench.frame_kinematics import frame_time, frame_velocities
from bench.render import particle_density
from bench.rollout_folder import RolloutFolder

EXPORT_SUFFIXES = (".vtu", ".pvd")


def detect_input(path: str | Path) -> str:
    """ "rollout" or "dataset", else ValueError naming the path."""
    path = Path(path)
    if not path.is_dir():
        raise ValueError(
            f"{path}: no such folder; pass a rollout folder (summary.json, rollout.npz) or a dataset folder "
            "(metadata.json, {train,valid,test}.h5)"
        )
    if (path / "summary.json").is_file():
        return "rollout"
    if (path / "metadata.json").is_file():
        return "dataset"
    raise ValueError(
        f"{path}: neither a rollout folder (no summary.json) nor a dataset folder (no metadata.json); pass "
        "a folder written by `bench rollout` or `bench run all`, or a LagrangeBench dataset folder"
    )


def check_output(out: str | Path) -> None:
    """Refuse an output that exists and is not an earlier export (it would be replaced whole)."""
    out = Path(out)
    if not out.exists():
        return
    other = [p.name for p in out.iterdir()] if out.is_dir() else None
    if other is not None:
        other = [n for n in other if Path(n).suffix not in EXPORT_SUFFIXES]
    if other is None or other:
        what = "is not a folder" if other is None else f"holds other files ({', '.join(sorted(other)[:3])})"
        raise ValueError(
            f"{out}: exists and {what}; the export replaces its output folder whole, so pass --out a new "
            "folder (or an earlier export's)"
        )


def export_rollout(folder: RolloutFolder, k: int, out: str | Path, every: int = 1, progress: bool = True) -> list[Path]:
    """The model's and the truth's steps of trajectory k; returns the two .pvd paths."""
    pred, truth, before = folder.trajectory(k), folder.truth(k), folder.last_input(k)
    ptype = folder.particle_type(k)
    frames = np.array([folder.frame(k, i) for i in range(folder.n_steps)])
    series = [
        (f"rollout_traj{k}", pred, frame_velocities(pred, before, folder.metadata)),
        (f"truth_traj{k}", truth, frame_velocities(truth, before, folder.metadata)),
    ]
    steps = np.arange(1, folder.n_steps + 1)
    return _write(series, ptype, frames, folder.metadata, Path(out), every, progress, steps)


def export_dataset(
    dataset: str | Path, split: str, k: int, out: str | Path, every: int = 1, progress: bool = True
) -> list[Path]:
    """Every frame of trajectory k of a dataset split; returns the .pvd path (a list of one)."""
    metadata = load_metadata(dataset)
    with open_split(dataset, split) as f:
        keys = trajectory_keys(f)
        if not 0 <= k < len(keys):
            raise DatasetError(
                f.filename,
                f"trajectory {k} is out of range: the {split} split holds trajectories 0..{len(keys) - 1}",
                f"pass --trajectory 0..{len(keys) - 1}",
            )
        traj = read_trajectory(f, keys[k])
    position = traj.position  # (T, N, dim)
    if len(position) > 1:
        velocity = frame_velocities(position[1:], position[0], metadata)
        velocity = np.concatenate([velocity[:1], velocity], axis=0)
    else:
        velocity = np.zeros(position.shape)
    series = [(f"{split}_traj{k}", position, velocity)]
    return _write(series, traj.particle_type, np.arange(len(position)), metadata, Path(out), every, progress)


def _write(
    series: list[tuple[str, np.ndarray, np.ndarray]],
    ptype: np.ndarray,
    frames: np.ndarray,
    metadata: dict[str, Any],
    out: Path,
    every: int,
    progress: bool,
    steps: np.ndarray | None = None,
) -> list[Path]:
    from bench.progress import Progress

    if every < 1:
        raise ValueError(f"--every {every}: must be >= 1")
    check_output(out)
    keep = np.arange(0, len(frames), every)
    dt = frame_time(metadata)
    bar = Progress(len(keep) * len(series), "export", "frames", enabled=progress)
    try:
        with atomic_folder(out) as tmp:
            for name, positions, velocities in series:
                files = []
                for i in keep:
                    step = f"_step{int(steps[i]):04d}" if steps is not None else ""
                    file = f"{name}{step}_frame{int(frames[i]):05d}.vtu"
                    _write_frame(tmp / file, positions[i], velocities[i], ptype, metadata)
                    files.append((float(frames[i]) * dt, file))
                    bar.update(1)
                write_pvd(tmp / f"{name}.pvd", files)
    finally:
        bar.close()
    return [out / f"{name}.pvd" for name, _, _ in series]


def _write_frame(
    path: Path, position: np.ndarray, velocity: np.ndarray, ptype: np.ndarray, metadata: dict[str, Any]
) -> None:
    import meshio

    n, dim = position.shape
    density = particle_density(position, metadata) if np.isfinite(position).all() else np.full(n, np.nan)
    mesh = meshio.Mesh(
        _three(position),
        [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))],
        point_data={
            "velocity": _three(velocity),
            "density": np.asarray(density, np.float64),
            "particle_type": np.asarray(ptype, np.int32),
        },
    )
    mesh.write(path, file_format="vtu")


def _three(a: np.ndarray) -> np.ndarray:
    """(N, 2|3) -> (N, 3), z = 0 in 2D; keeps the dtype (positions stay float32, bit for bit)."""
    a = np.asarray(a)
    if a.shape[1] == 3:
        return a
    return np.concatenate([a, np.zeros((len(a), 3 - a.shape[1]), a.dtype)], axis=1)


def write_pvd(path: Path, files: list[tuple[float, str]]) -> None:
    """A ParaView Collection: (time, relative file name) per frame, in the given order."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    collection = ET.SubElement(root, "Collection")
    for t, file in files:
        ET.SubElement(collection, "DataSet", timestep=repr(t), group="", part="0", file=file)
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
