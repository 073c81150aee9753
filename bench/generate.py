"""`bench datasets generate`: SPH ground truth for a scene at a preset, as a LagrangeBench dataset.

Each run (one seed) is simulated in segments of frames; every finished segment is saved
atomically in a work folder beside the dataset (`.<name>.work/`), so an interrupted generation
continues from its last segment and finished runs are never recomputed. When every run is done,
the dataset folder is assembled atomically and the work folder removed.
"""

from __future__ import annotations

import logging
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.data.assemble import assemble_dataset, dataset_path, is_long_run
from bench.scenes import FLUID, Scene

log = logging.getLogger(__name__)

SEGMENT_FRAMES = 100  # frames per checkpointed segment
LONG_RUN_SEED = 123  # jax-sph's default seed, used by LagrangeBench for RPF and LDC


@dataclass(frozen=True)
class GenerateOptions:
    preset: str = "cpu"
    out: Path = Path("datasets")
    seed: int = 0  # first seed of multi-run scenes (TGV, DAM); seeds are seed, seed+1, ...
    float64: bool = True
    neighbor_skin: float = 0.5  # in dx: rebuild only when a particle moved 0.25 dx (same pairs, fewer rebuilds)
    progress: bool = True


def run_seeds(scene: Scene, options: GenerateOptions) -> list[int]:
    if is_long_run(scene, options.preset):
        return [LONG_RUN_SEED + options.seed]
    return [options.seed + k for k in range(scene.preset(options.preset).n_trajectories)]


def work_folder(folder: Path) -> Path:
    return folder.parent / f".{folder.name}.work"


def _save_atomic(path: Path, **arrays) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def check_made_as_asked(folder: Path, scene: Scene, options: GenerateOptions) -> None:
    """An existing dataset is reused only if its metadata records the seeds, float width and
    neighbour skin asked for (a dataset made before the skin was recorded is taken as made with
    any), and the solver regularisation the scene asks for at this preset (none recorded: the
    authors' scheme); otherwise the request is refused, naming the difference (reusing it would hand back
    another ground truth under the asked-for settings)."""
    import json

    try:
        made = json.loads((folder / "metadata.json").read_text()).get("bench") or {}
    except (OSError, ValueError):
        return  # not a bench dataset folder: `bench datasets verify` says what is wrong with it
    asked = {"seeds": run_seeds(scene, options), "float64": options.float64, "neighbor_skin": options.neighbor_skin}
    differ = {k: (made[k], v) for k, v in asked.items() if k in made and made[k] != v}
    scheme = scene.regularisation(options.preset)
    if (made.get("solver_scheme") or {}) != scheme:
        differ["solver_scheme"] = (made.get("solver_scheme") or "the authors'", scheme or "the authors'")
    if differ:
        what = ", ".join(f"{k} {old} (asked: {new})" for k, (old, new) in differ.items())
        raise ValueError(
            f"{folder}: exists, made with {what}; remove it to regenerate, or pass --out another folder to keep both"
        )


def generate_scene(scene: Scene, options: GenerateOptions) -> Path:
    """Generate (or finish generating) one scene's dataset; return its folder."""
    import jax

    folder = dataset_path(options.out, scene, options.preset)
    if folder.exists():
        check_made_as_asked(folder, scene, options)
        log.info("%s exists; nothing to do", folder)
        return folder
    jax.config.update("jax_enable_x64", options.float64)
    work = work_folder(folder)
    work.mkdir(parents=True, exist_ok=True)
    seeds = run_seeds(scene, options)
    preset = scene.preset(options.preset)
    total_frames = preset.skip_first_n_frames + preset.n_frames
    bar = _progress(scene, options, len(seeds) * (total_frames - 1) * preset.write_every)
    solvers = _Solvers(scene, options)
    runs = []
    try:
        for k, seed in enumerate(seeds):
            runs.append(_run(scene, options, solvers, seed, work / f"run_{seed:05d}", bar, f"{k + 1}/{len(seeds)}"))
    finally:
        if bar is not None:
            bar.close()
    _, tags = scene.initial_lattice(options.preset)
    mask = scene.dataset_particle_mask(options.preset)
    extra = {
        "seeds": seeds,
        "float64": options.float64,
        "neighbor_skin": options.neighbor_skin,
        "relax_steps": preset.relax_steps,
        "skip_first_n_frames": preset.skip_first_n_frames,
    }
    scheme = scene.regularisation(options.preset)
    if scheme:  # the authors' scheme is not recorded: its metadata stays as it was
        extra["solver_scheme"] = scheme
    assemble_dataset(scene, options.preset, runs, tags[mask], folder, extra=extra)
    shutil.rmtree(work, ignore_errors=True)
    return folder


class _Solvers:
    """The relaxation and production solvers of a scene, built (and compiled) once for all its runs."""

    def __init__(self, scene: Scene, options: GenerateOptions):
        from bench.scene_setup import prescribed_wall_velocity, production_config, relaxation_solver
        from bench.sph.solver import SPHSolver

        self._relax = None
        self._make_relax = lambda: relaxation_solver(scene, options.preset, neighbor_skin=options.neighbor_skin)
        _, tags = scene.initial_lattice(options.preset)
        self.production = SPHSolver(
            production_config(scene, options.preset, neighbor_skin=options.neighbor_skin),
            tags,
            prescribed_wall_velocity(scene, tags),
        )

    @property
    def relaxation(self):
        if self._relax is None:
            self._relax = self._make_relax()
        return self._relax


def _run(
    scene: Scene, options: GenerateOptions, solvers: _Solvers, seed: int, run_dir: Path, bar, label: str
) -> np.ndarray:
    """One run's stored frames (n_frames, N_dataset, dim), resuming from its segments."""
    from bench.scene_setup import initial_velocity, production_particles, relax_lattice
    from bench.sph.solver import SPHState

    preset = scene.preset(options.preset)
    total_frames = preset.skip_first_n_frames + preset.n_frames
    run_dir.mkdir(parents=True, exist_ok=True)
    mask = scene.dataset_particle_mask(options.preset)

    done_file = run_dir / "frames.npz"
    if done_file.exists():
        if bar is not None:
            bar.skip((total_frames - 1) * preset.write_every)
        return np.load(done_file)["position"]

    relaxed_file = run_dir / "relaxed.npz"
    if relaxed_file.exists():
        relaxed = np.load(relaxed_file)["r"]
    else:
        if bar is not None:
            bar.set_postfix_str(f"run {label} seed {seed}: relaxing {preset.relax_steps} steps")
        relaxed = relax_lattice(scene, options.preset, seed, solver=solvers.relaxation)
        _save_atomic(relaxed_file, r=relaxed)

    r, tags = production_particles(scene, options.preset, relaxed)
    solver = solvers.production
    segments = sorted(run_dir.glob("segment_*.npz"))
    if segments:
        last = np.load(segments[-1])
        state = SPHState(*(last[k] for k in SPHState._fields))
        frame = int(last["frame"])
        nbrs = solver.neighbors(state.r)
        if bar is not None:
            bar.skip(frame * preset.write_every)
    else:
        u0 = initial_velocity(scene, r[tags == FLUID])
        u_full = np.zeros_like(r)
        u_full[tags == FLUID] = u0
        state, nbrs = solver.initial_state(r, u_full)
        frame = 0
        _save_segment(run_dir, 0, state, [np.asarray(state.r)[mask]] if preset.skip_first_n_frames == 0 else [])

    import jax.numpy as jnp

    state = type(state)(*(jnp.asarray(x) for x in state))
    stored = []
    while frame < total_frames - 1:
        n_seg = min(SEGMENT_FRAMES, total_frames - 1 - frame)
        for _ in range(n_seg):
            state, nbrs = solver.advance(
                state, nbrs, preset.write_every, where=f"{scene.name} seed {seed} frame {frame + 1}"
            )
            frame += 1
            if frame >= preset.skip_first_n_frames:
                stored.append(np.asarray(state.r)[mask].astype(np.float32))
            if bar is not None:
                bar.update(preset.write_every)
                bar.set_postfix_str(f"run {label} seed {seed}: t={frame * scene.frame_dt:.3g}")
        _save_segment(run_dir, frame, state, stored)
        stored = []
    frames = _collect_segments(run_dir, mask)
    expected = preset.n_frames
    if len(frames) != expected:
        raise RuntimeError(
            f"{run_dir}: collected {len(frames)} frames, expected {expected}; delete the folder to regenerate"
        )
    _save_atomic(done_file, position=frames)
    for seg in run_dir.glob("segment_*.npz"):
        seg.unlink()
    return frames


def _save_segment(run_dir: Path, frame: int, state, stored: list[np.ndarray]) -> None:
    arrays = {k: np.asarray(v) for k, v in zip(state._fields, state)}
    frames = np.stack(stored) if stored else np.zeros((0,), np.float32)
    _save_atomic(run_dir / f"segment_{frame:08d}.npz", frame=np.int64(frame), frames=frames, **arrays)


def _collect_segments(run_dir: Path, mask: np.ndarray) -> np.ndarray:
    parts = [np.load(p)["frames"] for p in sorted(run_dir.glob("segment_*.npz"))]
    parts = [p for p in parts if p.ndim == 3]
    return np.concatenate(parts).astype(np.float32)


def _progress(scene: Scene, options: GenerateOptions, total: int):
    if not options.progress:
        return None
    from bench.progress import Progress

    return Progress(total, f"{scene.name} [{options.preset}]", "steps", unit_scale=True)
