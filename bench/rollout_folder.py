"""Reading a stored rollout folder: predicted positions, its summary, its dataset and ground truth.

A rollout folder is what `bench rollout CHECKPOINT` writes (runs/rollout/RUN/SPLIT_RELAX_STEPS/)
or what `bench run all` keeps in its run store (runs/store/KEY/), see bench/evaluate.py:

    summary.json   "dataset", "split", "n_steps", "input_seq_length", "relax_label", ...
    rollout.npz    positions (n_traj, n_steps, N, dim): the predictions of steps 1..n_steps (and,
                   written by this version, their truth, numbering and particle types)
    metrics.csv    per-step metrics; a diverged trajectory's series stop at its divergence step

The ground truth of trajectory k is the evaluation chunk `split_chunks(dataset, split,
input_seq_length, n_steps)[k]`: its frames isl..isl+n_steps-1 are the rollout's steps. Every
problem with a folder raises RolloutFolderError, one line naming the file and the fix.
"""

from __future__ import annotations

import csv
import json
import zipfile
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from bench.data.errors import DatasetError
from bench.data.metadata import load_metadata
from bench.frame_kinematics import frame_time
from bench.metrics.aggregate import trajectory_diverged_step

MOVED = "restore the dataset at that path, or set 'dataset' in summary.json to where it is now"
RERUN = "re-run the rollout (`bench rollout CHECKPOINT`, or `bench run all` for the run store) to rewrite the folder"


class RolloutFolderError(ValueError):
    """A rollout folder is missing, incomplete or inconsistent: `<path>: <problem>[; <fix>]`."""

    def __init__(self, path: str | Path, problem: str, fix: str | None = None):
        self.path, self.problem, self.fix = str(path), problem, fix
        super().__init__(f"{path}: {problem}" + (f"; {fix}" if fix else ""))


class RolloutFolder:
    """One rollout folder, read once; the ground truth is read from the dataset when first asked."""

    def __init__(self, path: Path, summary: dict[str, Any], positions: np.ndarray, metadata: dict[str, Any]):
        self.path = path
        self.summary = summary
        self.positions = positions  # (n_traj, n_steps, N, dim) float32
        self.metadata = metadata

    @classmethod
    def open(cls, path: str | Path) -> "RolloutFolder":
        path = Path(path)
        if not path.is_dir():
            raise RolloutFolderError(
                path,
                "no such folder",
                "pass a folder written by `bench rollout` (runs/rollout/RUN/"
                "SPLIT_RELAX_STEPS) or by `bench run all` (runs/store/KEY)",
            )
        summary = _read_summary(path / "summary.json")
        for key in ("dataset", "split"):
            if key not in summary:
                raise RolloutFolderError(
                    path / "summary.json",
                    f"no {key!r} (written by an older bench, which did not record where the rollout's ground truth is)",
                    RERUN,
                )
        positions = _read_positions(path / "rollout.npz")
        try:
            metadata = load_metadata(summary["dataset"])
        except DatasetError as e:
            raise RolloutFolderError(
                path / "summary.json", f"its dataset cannot be read ({e.path}: {e.problem})", MOVED
            ) from None
        if positions.shape[-1] != int(metadata["dim"]):
            raise RolloutFolderError(
                path / "rollout.npz",
                f"positions are {positions.shape[-1]}D but the dataset {summary['dataset']} is {metadata['dim']}D",
                RERUN,
            )
        return cls(path, summary, positions, metadata)

    # -- what the folder holds
    @property
    def n_trajectories(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.positions.shape[1])

    @property
    def dim(self) -> int:
        return int(self.positions.shape[-1])

    @property
    def split(self) -> str:
        return str(self.summary["split"])

    @property
    def dataset(self) -> Path:
        return Path(self.summary["dataset"]).absolute()

    @property
    def frame_time(self) -> float:
        return frame_time(self.metadata)

    @property
    def input_seq_length(self) -> int:
        isl = self.summary.get("input_seq_length")
        if not isinstance(isl, int) or isinstance(isl, bool) or isl < 1:
            raise RolloutFolderError(
                self.path / "summary.json",
                "no 'input_seq_length' (written by an older bench), so the ground truth of its steps cannot be found",
                RERUN,
            )
        return isl

    @property
    def label(self) -> str:
        """`model variant · relax_label`, e.g. "gns baseline · l3_a0.1", for titles."""
        s = self.summary
        model, variant = s.get("model"), s.get("variant")
        if model is None:  # the run store keeps them in the run's record, not in the summary
            config = _read_json_or_none(self.path / "record.json")
            config = config.get("config", {}) if isinstance(config, dict) else {}
            model, variant = config.get("model"), config.get("variant")
        if model is not None:
            name = f"{model} {variant}" if variant else str(model)
        elif s.get("checkpoint"):
            name = Path(s["checkpoint"]).parent.name
        else:
            name = self.path.name
        return f"{name} · {s.get('relax_label', 'relaxation ?')}"

    # -- one trajectory
    def check_trajectory(self, k: int) -> int:
        if not 0 <= k < self.n_trajectories:
            last = self.n_trajectories - 1
            raise RolloutFolderError(
                self.path,
                f"trajectory {k} is out of range: rollout.npz holds trajectories 0..{last}",
                f"pass --trajectory 0..{last}",
            )
        return k

    def trajectory(self, k: int) -> np.ndarray:
        """The predicted positions of trajectory k, (n_steps, N, dim)."""
        return self.positions[self.check_trajectory(k)]

    def truth(self, k: int) -> np.ndarray:
        """The ground truth of the rollout's steps of trajectory k, (n_steps, N, dim)."""
        chunk, _ = self._chunks[self.check_trajectory(k)]
        isl = self.input_seq_length
        return np.swapaxes(chunk[:, isl : isl + self.n_steps], 0, 1)

    def last_input(self, k: int) -> np.ndarray:
        """The last input frame of trajectory k (the frame before step 1), (N, dim)."""
        chunk, _ = self._chunks[self.check_trajectory(k)]
        return chunk[:, self.input_seq_length - 1]

    def particle_type(self, k: int) -> np.ndarray:
        return self._chunks[self.check_trajectory(k)][1]

    def diverged_at(self, k: int) -> int | None:
        """The first diverged step (0-based index into the steps) of trajectory k, or None: the
        earlier of its first non-finite frame and the evaluation's verdict (bench/metrics/
        divergence.py also counts fluid that left the domain and an energy blow-up, with finite
        positions). The verdict is the summary's "trajectories" entry; a folder written before
        the summary had one gives it through metrics.csv, whose series of a diverged trajectory
        stop at its divergence step (a missing or unreadable metrics.csv leaves the non-finite test)."""
        bad = ~np.isfinite(self.trajectory(k)).all(axis=(1, 2))
        steps = [int(np.argmax(bad))] if bad.any() else []
        entry = self._entry(k)
        if entry is not None:
            step = trajectory_diverged_step(entry)
            if step is not None:
                steps.append(step - 1)
        else:
            scored = self._mse_steps_scored
            if scored is not None and scored.get(k, 0) < self.n_steps:
                steps.append(scored.get(k, 0))
        return min(steps) if steps else None

    def frame(self, k: int, index: int) -> int:
        """The dataset frame of rollout step index + 1 of trajectory k (its index in the dataset
        trajectory the chunk was cut from)."""
        entry = self._entry(self.check_trajectory(k))
        if entry is not None and isinstance(entry.get("first_frame"), int):
            return entry["first_frame"] + index
        return self._windows[k].start + self.input_seq_length + index  # a folder written before "first_frame"

    def step_label(self, k: int, index: int) -> str:
        """'step 11 · frame 16': the rollout step (1-based) and its dataset frame ('step 11' for a
        folder too old to say where its chunks lie)."""
        try:
            return f"step {index + 1} · frame {self.frame(k, index)}"
        except RolloutFolderError:
            return f"step {index + 1}"

    def _entry(self, k: int) -> dict | None:
        entries = self.summary.get("trajectories")
        entries = entries if isinstance(entries, list) else []
        return next((e for e in entries if isinstance(e, dict) and e.get("trajectory") == k), None)

    @cached_property
    def _split(self) -> list:
        from bench.data.h5format import read_split

        try:
            return read_split(self.dataset, self.split)
        except DatasetError as e:
            raise RolloutFolderError(
                self.path / "summary.json", f"its ground truth cannot be read ({e.path}: {e.problem})", MOVED
            ) from None

    @cached_property
    def _windows(self) -> list:
        from bench.evaluate import chunk_windows

        self._chunks  # noqa: B018 (checks that the dataset holds the rollout's chunks)
        lengths = [t.position.shape[0] for t in self._split]
        return chunk_windows(lengths, self.input_seq_length, self.n_steps, self.n_trajectories)

    @cached_property
    def _chunks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        from bench.evaluate import chunks_of

        isl = self.input_seq_length
        trajs = self._split
        try:
            chunks = chunks_of(trajs, isl, self.n_steps, self.n_trajectories)
        except ValueError as e:  # the split's trajectories are too short for the rollout's chunks
            raise RolloutFolderError(
                self.path, f"its dataset {self.dataset} does not hold the rollout's chunks ({e})", RERUN
            ) from None
        want = self.positions.shape[2:]
        if len(chunks) < self.n_trajectories or any((c.shape[0], c.shape[2]) != want for c, _ in chunks):
            got = sorted({(c.shape[0], c.shape[2]) for c, _ in chunks})
            raise RolloutFolderError(
                self.path / "rollout.npz",
                f"{self.n_trajectories} trajectories of (N, dim) {want}, but "
                f"the {self.split} split of {self.dataset} has {len(chunks)} chunks of {got}: the "
                "dataset changed since the rollout",
                RERUN,
            )
        return chunks

    @cached_property
    def _mse_steps_scored(self) -> dict[int, int] | None:
        """trajectory -> number of steps with an MSE in metrics.csv; None when there are none."""
        counts: dict[int, int] = {}
        try:
            with open(self.path / "metrics.csv", newline="") as f:
                for row in csv.DictReader(f):
                    if row["metric"] == "mse":
                        k = int(row["trajectory"])
                        counts[k] = counts.get(k, 0) + 1
        except (OSError, KeyError, ValueError, TypeError, csv.Error):
            return None
        return counts or None


def _read_summary(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise RolloutFolderError(
            path.parent,
            "no summary.json, so not a rollout folder",
            "pass a folder written by `bench rollout` or by `bench run all` (runs/store/KEY)",
        )
    try:
        summary = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RolloutFolderError(path, f"not valid JSON ({e})", RERUN) from None
    if not isinstance(summary, dict):
        raise RolloutFolderError(path, f"must hold a JSON object, got {type(summary).__name__}", RERUN)
    return summary


def _read_positions(path: Path) -> np.ndarray:
    if not path.is_file():
        raise RolloutFolderError(
            path,
            "missing, so the folder holds no predicted positions",
            "re-run `bench rollout CHECKPOINT` without --no-positions, which writes them",
        )
    try:
        with np.load(path) as npz:
            positions = np.asarray(npz["positions"]) if "positions" in npz.files else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise RolloutFolderError(path, f"cannot be read ({' '.join(str(e).split())})", RERUN) from None
    if positions is None:
        raise RolloutFolderError(path, "holds no 'positions' array", RERUN)
    if positions.ndim != 4 or positions.shape[0] == 0 or positions.shape[1] == 0 or positions.shape[-1] not in (2, 3):
        raise RolloutFolderError(
            path, f"positions must be (n_traj >= 1, n_steps >= 1, N, 2|3), got {positions.shape}", RERUN
        )
    return positions


def _read_json_or_none(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
