"""`bench animate`: a video of the ground truth beside one or more stored rollouts of it.

Panels, left to right: the ground truth, then each rollout folder (titled `model variant ·
relax_label`, e.g. the unrelaxed and the relaxed rollout of one model). Fluid particles are
coloured by

  density  rho/rho_ref (bench.render.particle_density), TwoSlopeNorm around 1 on 0.94-1.06 with
           the 0.98-1.02 band marked on the colour bar, as bench/render.py draws it;
  speed    |v| from backward differences over one stored frame (dt * write_every, minimum image
           on periodic axes; step 1 differences against the last input frame), on 0..the truth's
           largest fluid speed over the shown frames, the same range for every frame and panel.

Walls (and other non-fluid particles) are grey, padding (-1) is hidden. 3D scenes show the slab
|z - z_mid| < dx, as bench/render.py. A rollout's panel says "diverged" from its divergence step on
(bench.rollout_folder.RolloutFolder.diverged_at); its finite particles are still drawn, in black
where the colour is undefined (no density for a frame with non-finite positions, no speed for a
particle whose position or previous position is not finite). The title names the rollout step
(1-based), its dataset frame f and its time t = f * dt * write_every, as every output of a rollout.

Frames are drawn with matplotlib's Agg canvas into memory and streamed to imageio's ffmpeg writer
(libx264, yuv420p; imageio-ffmpeg ships its ffmpeg binary); no frame touches the disk. Where
ffmpeg cannot start, or for an `.gif` output, the frames go to a GIF (imageio, pillow) instead.
The file is written atomically (bench.atomic.atomic_file).
"""

from __future__ import annotations

import contextlib
import warnings
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from bench.atomic import atomic_file
from bench.frame_kinematics import frame_velocities
from bench.particle_types import FLUID
from bench.render import BAND, particle_density
from bench.rollout_folder import RolloutFolder, RolloutFolderError

COLORS = ("density", "speed")
DENSITY_RANGE = (0.94, 1.06)  # as bench/render.py
PANEL_IN = 3.6  # panel width in inches
DPI = 100


@dataclass(frozen=True)
class Animation:
    """What was written: `path` (an .mp4, or a .gif with the reason in `note`)."""

    path: Path
    format: str  # "mp4" or "gif"
    n_frames: int
    fps: float
    size_bytes: int
    note: str = ""

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps


@dataclass
class _Panel:
    title: str
    frames: np.ndarray  # (n_steps, N, dim)
    diverged_at: int | None  # 0-based step, None for the truth and a sane rollout


class _FfmpegUnavailable(Exception):
    pass


def check_same_rollout(folders: Sequence[RolloutFolder]) -> None:
    """Refuse folders that are not rollouts of one dataset, split, horizon and input window."""
    first = folders[0]

    def key(f: RolloutFolder):
        return (str(f.dataset.resolve()), f.split, f.n_steps, f.input_seq_length)

    for f in folders[1:]:
        if key(f) != key(first):
            names = ("dataset", "split", "n_steps", "input_seq_length")
            diff = "; ".join(f"{n} {a} vs {b}" for n, a, b in zip(names, key(first), key(f)) if a != b)
            raise RolloutFolderError(
                f.path,
                f"is not a rollout of the same ground truth as {first.path} ({diff})",
                "animate rollouts of one dataset, split and number of steps together",
            )


def animate(
    folders: Sequence[RolloutFolder],
    trajectory: int,
    out: str | Path,
    color: str = "density",
    fps: float = 20.0,
    every: int = 1,
    progress: bool = True,
) -> Animation:
    """Write the animation of `trajectory` to `out` (.mp4, or .gif); every `every`-th step is a frame."""
    if color not in COLORS:
        raise ValueError(f"--color {color!r}: choose one of {', '.join(COLORS)}")
    if not fps > 0:
        raise ValueError(f"--fps {fps}: must be > 0")
    if every < 1:
        raise ValueError(f"--every {every}: must be >= 1")
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"{out}: the output must end in .mp4 or .gif")
    check_same_rollout(folders)
    for f in folders:
        f.check_trajectory(trajectory)
    first = folders[0]
    panels = [_Panel("ground truth", first.truth(trajectory), None)]
    panels += [_Panel(f.label, f.trajectory(trajectory), f.diverged_at(trajectory)) for f in folders]
    steps = list(range(0, first.n_steps, every))
    frames = _render(first, trajectory, panels, steps, color, progress)
    image = next(frames)  # draw one frame before any file exists: a drawing error leaves nothing behind
    if out.suffix.lower() == ".mp4":
        try:
            with atomic_file(out) as tmp:
                _write_mp4(tmp, chain([image], frames), fps)
            return Animation(out, "mp4", len(steps), fps, out.stat().st_size)
        except _FfmpegUnavailable as e:
            note, out = f"MP4 not possible ({e}), wrote a GIF instead", out.with_suffix(".gif")
    else:
        note = ""
    with atomic_file(out) as tmp:
        _write_gif(tmp, chain([image], frames), fps)
    return Animation(out, "gif", len(steps), fps, out.stat().st_size, note)


def _write_mp4(path: Path, images: Iterator[np.ndarray], fps: float) -> None:
    """Stream images to ffmpeg; _FfmpegUnavailable if it cannot take the first one (nothing of
    `images` beyond the first has been consumed then)."""
    writer = None
    try:
        import imageio.v2 as iio

        writer = iio.get_writer(
            path, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=2
        )
        # the ffmpeg process starts with the first frame; jax warns at every fork, but this one
        # execs ffmpeg at once (no Python runs in the child), so there is nothing to deadlock
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
            writer.append_data(next(images))
    except (ImportError, OSError, RuntimeError) as e:
        if writer is not None:
            with contextlib.suppress(Exception):  # a writer whose ffmpeg never started
                writer.close()
        raise _FfmpegUnavailable(" ".join(str(e).split()) or type(e).__name__) from None
    try:
        for image in images:
            writer.append_data(image)
    finally:
        writer.close()


def _write_gif(path: Path, images: Iterator[np.ndarray], fps: float) -> None:
    import imageio.v2 as iio

    # pillow's GIF writer takes the frame duration in ms (GIF stores centiseconds)
    with iio.get_writer(path, format="GIF", mode="I", duration=1000.0 / fps, loop=0) as writer:
        for image in images:
            writer.append_data(image)


def _render(
    folder: RolloutFolder, k: int, panels: list[_Panel], steps: list[int], color: str, progress: bool
) -> Iterator[np.ndarray]:
    """RGB frames (H, W, 3) uint8, even H and W (yuv420p needs them), one per step."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from bench.progress import Progress

    meta = folder.metadata
    dim, dx = folder.dim, float(meta["dx"])
    bounds = np.asarray(meta["bounds"], float)[:dim]
    ptype = folder.particle_type(k)
    fluid, wall = ptype == FLUID, ptype > FLUID
    before = folder.last_input(k)

    speeds = None
    if color == "speed":
        speeds = [np.linalg.norm(frame_velocities(p.frames, before, meta), axis=-1) for p in panels]
        truth_max = speeds[0][steps][:, fluid]
        truth_max = float(np.nanmax(truth_max)) if np.isfinite(truth_max).any() else 0.0
        norm = matplotlib.colors.Normalize(0.0, truth_max if truth_max > 0 else 1.0)
        cmap, extend, label = matplotlib.colormaps["viridis"].with_extremes(bad="k"), "max", r"$|v|$"
    else:
        norm = matplotlib.colors.TwoSlopeNorm(vcenter=1.0, vmin=DENSITY_RANGE[0], vmax=DENSITY_RANGE[1])
        cmap, extend, label = matplotlib.colormaps["RdBu_r"].with_extremes(bad="k"), "both", r"$\rho/\rho_{ref}$"

    aspect = float(np.clip((bounds[1, 1] - bounds[1, 0]) / (bounds[0, 1] - bounds[0, 0]), 0.25, 3.0))
    n = len(panels)
    fig = Figure(figsize=(PANEL_IN * n + 1.1, PANEL_IN * aspect + 1.0), dpi=DPI, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    empty = np.empty(0)
    fluid_dots, wall_dots = [], []
    for ax in axes:
        wall_dots.append(ax.scatter(empty, empty, color="0.6", linewidths=0))
        fluid_dots.append(ax.scatter(empty, empty, c=empty, cmap=cmap, norm=norm, linewidths=0))
        ax.set_xlim(*bounds[0])
        ax.set_ylim(*bounds[1])
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    cb = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=list(axes), extend=extend, shrink=0.85)
    cb.set_label(label)
    if color == "density":
        cb.ax.axhspan(*BAND, color="k", alpha=0.15)
        cb.ax.axhline(BAND[0], color="k", lw=0.8)
        cb.ax.axhline(BAND[1], color="k", lw=0.8)
    slab = "slab |z - z_mid| < dx" if dim == 3 else ""
    head = f"{folder.dataset.name} · {folder.split} trajectory {k}"

    def titles(s: int) -> None:
        for ax, p in zip(axes, panels):
            status = [slab] if slab else []
            if p.diverged_at is not None and s >= p.diverged_at:
                status.append(f"diverged at step {p.diverged_at + 1}")
            ax.set_title(f"{p.title}\n{', '.join(status) or ' '}", fontsize=9)
        f = folder.frame(k, s)
        fig.suptitle(
            f"{head} · step {s + 1}/{folder.n_steps} · frame {f} · t = {f * folder.frame_time:.4g}", fontsize=10
        )

    # layout once, with the first frame's titles, then frozen: a frame must not shift its panels
    titles(steps[0])
    canvas.draw()
    fig.set_layout_engine("none")
    width_pt = axes[0].get_window_extent().width * 72.0 / DPI
    size = max(0.5, (dx / (bounds[0, 1] - bounds[0, 0]) * width_pt) ** 2)  # a marker one dx across

    bar = Progress(len(steps), "animation", "frames", enabled=progress)
    try:
        for s in steps:
            for i, p in enumerate(panels):
                frame = p.frames[s]
                shown = np.isfinite(frame).all(axis=1)
                if dim == 3:
                    with np.errstate(invalid="ignore"):
                        shown &= np.abs(frame[:, 2] - bounds[2].mean()) < dx
                if speeds is not None:
                    values = speeds[i][s]
                elif np.isfinite(frame).all():
                    values = particle_density(frame, meta)
                else:  # the summation density needs every neighbour
                    values = np.full(len(frame), np.nan)
                f_idx, w_idx = shown & fluid, shown & wall
                fluid_dots[i].set_offsets(frame[f_idx][:, :2])
                fluid_dots[i].set_array(values[f_idx])
                fluid_dots[i].set_sizes([size])
                wall_dots[i].set_offsets(frame[w_idx][:, :2])
                wall_dots[i].set_sizes([size])
            titles(s)
            canvas.draw()
            rgb = np.asarray(canvas.buffer_rgba())[..., :3]
            bar.update(1)
            yield _even(rgb)
    finally:
        bar.close()


def _even(rgb: np.ndarray) -> np.ndarray:
    """Pad with white to even height and width."""
    h, w = rgb.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return np.ascontiguousarray(rgb)
    return np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), constant_values=255)
