"""The LagrangeBench HDF5 layout: one file per split, one group per trajectory.

    <folder>/metadata.json
    <folder>/{train,valid,test}.h5   groups "00000", "00001", ... each with
        position       float32 (T, N, dim), gzip
        particle_type  int32   (N,)          -1 pad, 0 fluid, 1 wall, 2 moving wall, 3 rigid
    <folder>/force.py                only where the scene has an external force

Writing is atomic: the folder is written under a temporary name beside the target and renamed
into place, so it appears complete or not at all.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import h5py
import numpy as np

from bench.atomic import atomic_folder
from bench.data.errors import DatasetError

SPLITS = ("train", "valid", "test")
PARTICLE_TYPES = (-1, 0, 1, 2, 3)
REGENERATE = "the file is truncated or corrupt; regenerate or re-download it"


@dataclass(frozen=True)
class Trajectory:
    position: np.ndarray  # (T, N, dim) float32
    particle_type: np.ndarray  # (N,) int

    def __post_init__(self):
        if self.position.ndim != 3:
            raise ValueError(f"position must be (T, N, dim), got shape {self.position.shape}")
        if self.particle_type.shape != (self.position.shape[1],):
            raise ValueError(
                f"particle_type must be ({self.position.shape[1]},) to match position {self.position.shape}, "
                f"got {self.particle_type.shape}"
            )


def group_name(index: int) -> str:
    return str(index).zfill(5)


def write_split(path: str | Path, trajectories: list[Trajectory]) -> None:
    with h5py.File(path, "w") as f:
        for i, traj in enumerate(trajectories):
            g = f.create_group(group_name(i))
            g.create_dataset("particle_type", data=np.asarray(traj.particle_type, dtype=np.int32))
            g.create_dataset("position", data=np.asarray(traj.position, dtype=np.float32), compression="gzip")


def write_dataset(
    folder: str | Path,
    splits: dict[str, list[Trajectory]],
    metadata: dict,
    force_source: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a complete dataset folder atomically; return its path."""
    folder = Path(folder)
    missing = [s for s in SPLITS if not splits.get(s)]
    if missing:
        raise ValueError(f"a dataset needs at least one trajectory in every split; empty: {', '.join(missing)}")
    if folder.exists() and not overwrite:
        raise DatasetError(folder, "already exists", "remove it or pass overwrite=True")
    with atomic_folder(folder) as tmp:
        for split in SPLITS:
            write_split(tmp / f"{split}.h5", splits[split])
        if force_source is not None:
            (tmp / "force.py").write_text(force_source)
        (tmp / "metadata.json").write_text(json.dumps(metadata, indent=2))
    return folder


def open_split(folder: str | Path, split: str) -> h5py.File:
    """Open `<folder>/<split>.h5` for reading, with an error that names the file."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
    path = Path(folder) / f"{split}.h5"
    if not path.is_file():
        raise DatasetError(path, "missing", f"a dataset folder needs {', '.join(s + '.h5' for s in SPLITS)}")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        reason = str(e).split("(", 1)[-1].rstrip(")") if "(" in str(e) else str(e)
        raise DatasetError(path, f"not a readable HDF5 file ({reason})", REGENERATE) from None


def trajectory_keys(f: h5py.File) -> list[str]:
    return list(f.keys())


def _read_arrays(f: h5py.File, key: str, path: str) -> tuple[np.ndarray, np.ndarray]:
    group = f.get(key)
    if not isinstance(group, h5py.Group):
        raise DatasetError(path, "is not a trajectory group", "a split file holds one group per trajectory")
    for name in ("position", "particle_type"):
        if not isinstance(group.get(name), h5py.Dataset):
            raise DatasetError(
                path, f"has no '{name}' dataset", "every trajectory group needs position and particle_type"
            )
    return np.asarray(group["position"][()]), np.asarray(group["particle_type"][()])


def read_trajectory(f: h5py.File, key: str) -> Trajectory:
    """One trajectory group, checked: float positions (T, N, dim), finite for every real particle,
    and one known integer tag per particle; anything else raises DatasetError naming the group."""
    path = f"{f.filename}[{key}]"
    try:
        position, particle_type = _read_arrays(f, key, path)
    except (OSError, KeyError, TypeError, ValueError, RuntimeError) as e:  # h5py on a damaged file
        raise DatasetError(path, f"cannot be read ({' '.join(str(e).split())})", REGENERATE) from None
    if not np.issubdtype(position.dtype, np.floating) or position.ndim != 3:
        raise DatasetError(
            path, f"position must be floating point (T, N, dim), got {position.dtype} {position.shape}", REGENERATE
        )
    if not np.issubdtype(particle_type.dtype, np.integer) or particle_type.shape != (position.shape[1],):
        raise DatasetError(
            path,
            f"particle_type {particle_type.dtype} {particle_type.shape} does not match position "
            f"{position.shape} (one integer tag per particle)",
            REGENERATE,
        )
    unknown = sorted(set(np.unique(particle_type).tolist()) - set(PARTICLE_TYPES))
    if unknown:
        raise DatasetError(
            path, f"particle_type holds unknown tags {unknown[:5]}; allowed {list(PARTICLE_TYPES)}", REGENERATE
        )
    bad = ~np.isfinite(position[:, particle_type != -1])  # padding (-1) may hold anything
    if bad.any():
        t, i, _ = np.argwhere(bad)[0]
        raise DatasetError(path, f"position has NaN/inf values (first at frame {t}, particle {i})", REGENERATE)
    return Trajectory(position=position, particle_type=particle_type)


def iter_split(folder: str | Path, split: str) -> Iterator[Trajectory]:
    with open_split(folder, split) as f:
        try:
            keys = trajectory_keys(f)
        except (OSError, KeyError, RuntimeError) as e:
            raise DatasetError(
                f.filename, f"cannot list its trajectories ({' '.join(str(e).split())})", REGENERATE
            ) from None
        for key in keys:
            yield read_trajectory(f, key)


def read_split(folder: str | Path, split: str) -> list[Trajectory]:
    return list(iter_split(folder, split))


def first_frames(folder: str | Path, split: str, n_frames: int) -> Trajectory:
    """The first n_frames frames of a split's first trajectory (read alone, not the whole split),
    checked as `read_trajectory` checks a whole one."""
    with open_split(folder, split) as f:
        keys = trajectory_keys(f)
        if not keys:
            raise DatasetError(f.filename, "holds no trajectory", REGENERATE)
        group = f.get(keys[0])
        if not isinstance(group, h5py.Group) or not all(
            isinstance(group.get(k), h5py.Dataset) for k in ("position", "particle_type")
        ):
            raise DatasetError(
                f"{f.filename}[{keys[0]}]", "is not a trajectory group with position and particle_type", REGENERATE
            )
        position = np.asarray(group["position"][:n_frames])
        particle_type = np.asarray(group["particle_type"][()])
    if position.ndim != 3 or particle_type.shape != (position.shape[1],) or len(position) < n_frames:
        raise DatasetError(
            f"{folder}/{split}.h5[{keys[0]}]",
            f"position {position.shape} / particle_type {particle_type.shape}: need (>= {n_frames}, N, dim) and (N,)",
            REGENERATE,
        )
    if not np.isfinite(position[:, particle_type != -1]).all():
        raise DatasetError(f"{folder}/{split}.h5[{keys[0]}]", "position has NaN/inf values", REGENERATE)
    return Trajectory(position=position, particle_type=particle_type)


def split_particle_types(folder: str | Path, split: str) -> list[np.ndarray]:
    """The particle_type array of every trajectory of a split, without reading any position."""
    with open_split(folder, split) as f:
        out = []
        for key in trajectory_keys(f):
            group = f.get(key)
            if not isinstance(group, h5py.Group) or not isinstance(group.get("particle_type"), h5py.Dataset):
                raise DatasetError(
                    f"{f.filename}[{key}]",
                    "has no 'particle_type' dataset",
                    "every trajectory group needs position and particle_type",
                )
            out.append(np.asarray(group["particle_type"][()]))
        return out
