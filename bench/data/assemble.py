"""From simulated runs to a dataset folder: split, statistics, metadata, force.py, atomic write."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bench.data.force_file import force_py_text
from bench.data.h5format import SPLITS, Trajectory, write_dataset
from bench.data.metadata import build_metadata, dataset_folder_name
from bench.data.splits import frame_ranges, run_ranges, sequence_lengths
from bench.data.statistics import normalization_statistics
from bench.scenes import Scene


def is_long_run(scene: Scene, preset: str) -> bool:
    """RPF and LDC are one long run cut into splits; TGV and DAM are independent seeds."""
    return scene.preset(preset).n_trajectories == 1


def dataset_name(scene: Scene, preset: str, num_particles: int) -> str:
    p = scene.preset(preset)
    if is_long_run(scene, preset):
        n_train_frames = frame_ranges(p.n_frames)["train"][1]
    else:
        n_train_frames = run_ranges(p.n_trajectories)["train"][1] * p.n_frames
    return dataset_folder_name(scene.dim, scene.case, num_particles, n_train_frames, p.write_every)


def dataset_path(root: str | Path, scene: Scene, preset: str) -> Path:
    """`<root>/<preset>/<LagrangeBench name>`: the preset is in the path, the name is LagrangeBench's
    (a scene from a file: `<scene name>_<LagrangeBench name>`, never a built-in scene's folder)."""
    n = scene.num_particles(preset)["dataset"]
    name = dataset_name(scene, preset, n)
    return Path(root) / preset / (name if scene.is_builtin else f"{scene.name}_{name}")


def assemble_dataset(
    scene: Scene,
    preset: str,
    runs: list[np.ndarray],
    particle_type: np.ndarray,
    folder: str | Path,
    extra: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write runs (each (T, N, dim), sorted by seed) as a LagrangeBench dataset folder.

    One run is cut chronologically into train/valid/test; several runs are split by count.
    """
    p = scene.preset(preset)
    particle_type = np.asarray(particle_type, dtype=np.int32)
    long_run = len(runs) == 1
    if long_run:
        (traj,) = runs
        splits = {
            s: [Trajectory(traj[a:b].astype(np.float32), particle_type)]
            for s, (a, b) in frame_ranges(len(traj)).items()
        }
        seq_train, seq_test = sequence_lengths(len(traj), len(traj), long_run=True)
        t_end = (p.skip_first_n_frames + len(traj) - 1) * scene.frame_dt
    else:
        splits = {
            s: [Trajectory(r.astype(np.float32), particle_type) for r in runs[a:b]]
            for s, (a, b) in run_ranges(len(runs)).items()
        }
        seq_train, seq_test = sequence_lengths(len(runs), runs[0].shape[0], long_run=False)
        t_end = (runs[0].shape[0] - 1) * scene.frame_dt
    box = np.asarray(scene.box(preset))
    stats = normalization_statistics(
        ((t.position, t.particle_type) for s in SPLITS for t in splits[s]), box, np.asarray(scene.periodic)
    )
    metadata = build_metadata(
        scene,
        preset,
        num_particles=len(particle_type),
        sequence_length_train=seq_train,
        num_trajs_train=len(splits["train"]),
        sequence_length_test=seq_test,
        num_trajs_test=len(splits["test"]),
        t_end=t_end,
        statistics=stats,
        extra=extra,
    )
    return write_dataset(folder, splits, metadata, force_source=force_py_text(scene), overwrite=overwrite)
