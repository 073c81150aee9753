"""metadata.json: the keys LagrangeBench writes and reads, validation, and the folder name."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.data.errors import DatasetError
from bench.scenes import Scene, scene_from_metadata

# Every key LagrangeBench's gen_dataset.py writes, in its order.
LAGRANGEBENCH_KEYS = (
    "case",
    "solver",
    "density_evolution",
    "dim",
    "dx",
    "dt",
    "t_end",
    "viscosity",
    "p_bg_factor",
    "g_ext_magnitude",
    "artificial_alpha",
    "free_slip",
    "write_every",
    "is_bc_trick",
    "sequence_length_train",
    "num_trajs_train",
    "sequence_length_test",
    "num_trajs_test",
    "num_particles_max",
    "periodic_boundary_conditions",
    "bounds",
    "default_connectivity_radius",
    "vel_mean",
    "vel_std",
    "acc_mean",
    "acc_std",
)

# The keys LagrangeBench's loader and case setup actually read; a dataset without them is unusable.
REQUIRED_KEYS = (
    "dim",
    "dx",
    "dt",
    "write_every",
    "num_particles_max",
    "periodic_boundary_conditions",
    "bounds",
    "default_connectivity_radius",
    "vel_mean",
    "vel_std",
    "acc_mean",
    "acc_std",
)

STAT_KEYS = ("vel_mean", "vel_std", "acc_mean", "acc_std")


def load_metadata(folder: str | Path) -> dict[str, Any]:
    """Read and validate `<folder>/metadata.json`; raise DatasetError naming the problem."""
    path = Path(folder) / "metadata.json"
    if not Path(folder).is_dir():
        raise DatasetError(
            folder, "dataset folder does not exist", "pass a folder holding metadata.json and {train,valid,test}.h5"
        )
    if not path.is_file():
        raise DatasetError(
            path, "missing", "a LagrangeBench dataset folder needs metadata.json; regenerate or re-download it"
        )
    try:
        metadata = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(path, f"not valid JSON ({e})", "regenerate or re-download the dataset") from None
    if not isinstance(metadata, dict):
        raise DatasetError(path, "must hold a JSON object", "regenerate or re-download the dataset")
    validate_metadata(metadata, path)
    return metadata


def validate_metadata(metadata: dict[str, Any], path: str | Path = "metadata.json") -> None:
    """Raise DatasetError naming the first bad key of `metadata`, with the fix."""
    try:
        _validate_metadata(metadata, path)
    except DatasetError as e:
        if e.fix is None:
            raise DatasetError(
                e.path, e.problem, "correct metadata.json, or regenerate or re-download the dataset"
            ) from None
        raise


def _validate_metadata(metadata: dict[str, Any], path: str | Path) -> None:
    missing = [k for k in REQUIRED_KEYS if k not in metadata]
    if missing:
        raise DatasetError(
            path, f"missing key(s) {', '.join(missing)}", "regenerate the dataset with `bench datasets generate`"
        )
    dim = metadata["dim"]
    if dim not in (2, 3) or isinstance(dim, bool):
        raise DatasetError(path, f"dim must be 2 or 3, got {dim!r}")
    for key in ("dx", "dt", "default_connectivity_radius"):
        if not _positive_number(metadata[key]):
            raise DatasetError(path, f"{key} must be a positive number, got {metadata[key]!r}")
    for key in ("write_every", "num_particles_max"):
        value = metadata[key]
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise DatasetError(path, f"{key} must be a positive integer, got {value!r}")
    bounds = metadata["bounds"]
    try:
        b = np.asarray(bounds, dtype=np.float64)
    except (TypeError, ValueError):
        b = None
    if b is None or b.shape != (dim, 2) or not np.all(np.isfinite(b)) or not np.all(b[:, 1] > b[:, 0]):
        raise DatasetError(path, f"bounds must be {dim} pairs [lo, hi] with hi > lo, got {bounds!r}")
    pbc = metadata["periodic_boundary_conditions"]
    if not isinstance(pbc, list) or len(pbc) < dim or not all(isinstance(p, bool) for p in pbc):
        raise DatasetError(path, f"periodic_boundary_conditions must be a list of at least {dim} booleans, got {pbc!r}")
    for key in STAT_KEYS:
        value = metadata[key]
        if not isinstance(value, list) or len(value) != dim or not all(_finite_number(v) for v in value):
            raise DatasetError(path, f"{key} must be a list of {dim} finite numbers, got {value!r}")
        if key.endswith("_std") and not all(v > 0 for v in value):
            raise DatasetError(path, f"{key} must be positive, got {value!r}")


def _finite_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive_number(v: Any) -> bool:
    return _finite_number(v) and v > 0


def box_size(metadata: dict[str, Any]) -> np.ndarray:
    b = np.asarray(metadata["bounds"], dtype=np.float64)
    return b[:, 1] - b[:, 0]


def periodic_axes(metadata: dict[str, Any]) -> tuple[bool, ...]:
    """Which axes are really periodic.

    jax-sph writes [True, True, True] for every dataset, walls included. For a known scene we
    trust the scene (LDC and DAM are bounded by walls); for a foreign dataset, the metadata.
    """
    dim = metadata["dim"]
    scene = scene_from_metadata(metadata)
    if scene is not None:
        return scene.periodic
    return tuple(bool(p) for p in metadata["periodic_boundary_conditions"][:dim])


FEATURE_PERIODICITY = ("scene", "lagrangebench")


def model_periodicity(metadata: dict[str, Any], mode: str = "scene") -> tuple[bool, ...]:
    """The axes a learned model's graph and features wrap.

    "scene": `periodic_axes` (the walls of a known scene are walls). "lagrangebench": as
    LagrangeBench 0.2.0 reads the metadata (case_setup: `jnp.any(periodic_boundary_conditions)`
    makes the space periodic on every axis, and the `bound` feature exists only when no axis is
    periodic); its published LDC and DAM datasets say periodic everywhere, so its models of them
    saw wrapped walls and no `bound`.
    """
    dim = metadata["dim"]
    if mode == "scene":
        return periodic_axes(metadata)[:dim]
    if mode == "lagrangebench":
        return (any(bool(p) for p in metadata["periodic_boundary_conditions"][:dim]),) * dim
    raise ValueError(f"feature periodicity {mode!r}: choose one of {', '.join(FEATURE_PERIODICITY)}")


def build_metadata(
    scene: Scene,
    preset: str,
    *,
    num_particles: int,
    sequence_length_train: int,
    num_trajs_train: int,
    sequence_length_test: int,
    num_trajs_test: int,
    t_end: float,
    statistics: dict[str, list[float]],
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The metadata.json of a generated dataset: every LagrangeBench key, in its order, plus `bench`."""
    metadata = {
        "case": scene.case,
        "solver": "SPH",
        "density_evolution": scene.density_evolution,
        "dim": scene.dim,
        "dx": scene.dx(preset),
        "dt": scene.dt(preset),
        "t_end": float(t_end),
        "viscosity": scene.viscosity,
        "p_bg_factor": scene.p_bg_factor,
        "g_ext_magnitude": scene.g_ext_magnitude,
        "artificial_alpha": scene.artificial_alpha,
        "free_slip": False,
        "write_every": scene.preset(preset).write_every,
        "is_bc_trick": scene.has_walls,
        "sequence_length_train": int(sequence_length_train),
        "num_trajs_train": int(num_trajs_train),
        "sequence_length_test": int(sequence_length_test),
        "num_trajs_test": int(num_trajs_test),
        "num_particles_max": int(num_particles),
        # the true per-axis periodicity (jax-sph writes [True]*3 even for walled scenes);
        # LagrangeBench only asks any(), which gives the same space for every scene
        "periodic_boundary_conditions": list(scene.periodic),
        "bounds": scene.bounds(preset),
        "default_connectivity_radius": scene.connectivity_radius(preset),
        **{k: [float(v) for v in statistics[k]] for k in STAT_KEYS},
    }
    metadata["bench"] = {"scene": scene.name, "preset": preset, **(extra or {})}
    if not scene.is_builtin:  # a scene from a file: any process reads the dataset's scene from it
        metadata["bench"]["scene_definition"] = scene.definition
    return metadata


def dataset_folder_name(dim: int, case: str, num_particles: int, num_train_frames: int, write_every: int) -> str:
    """LagrangeBench's folder name `{dim}D_{CASE}_{N}_{k}kevery{M}`, k = training frames in thousands.

    k is floored to one significant digit as in the real sets (12 600 TGV2D frames -> "10k").
    """
    return f"{dim}D_{case}_{num_particles}_{_one_digit_thousands(num_train_frames)}kevery{write_every}"


def _one_digit_thousands(frames: int) -> str:
    if frames <= 0:
        return "0"
    k = frames / 1000.0
    magnitude = 10 ** math.floor(math.log10(k))
    floored = math.floor(k / magnitude + 1e-9) * magnitude
    return f"{floored:g}"
