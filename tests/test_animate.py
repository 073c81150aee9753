"""`bench animate`: MP4 (and GIF) frame counts and durations read back from the files, colouring,
divergence, 3D, the GIF fallback without ffmpeg, bad inputs and interrupted runs."""

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest
from conftest import cli_fails, tree

import bench.animate
from bench.cli import main
from bench.relax import RelaxParams

RELAXED = RelaxParams(loops=3, alpha=0.1)


def _ink(frame: np.ndarray, x0: float, x1: float) -> float:
    """Fraction of clearly non-white pixels in the columns x0..x1 (fractions of the width), rows
    25-85% of the height (inside the panels, below the titles)."""
    h, w = frame.shape[:2]
    region = frame[int(0.25 * h) : int(0.85 * h), int(x0 * w) : int(x1 * w)].astype(int)
    return float((region.min(axis=-1) < 200).mean())


def test_mp4_has_the_frames_and_duration_asked_for(make_dataset, make_rollout, capsys):
    ds, _, _ = make_dataset("ldc2d", n_frames=40)  # two evaluation chunks of 6 + 12 frames
    plain, _ = make_rollout("ldc2d", n_steps=12, n_trajs=2, diverge_at={1: 6}, dataset=ds)
    relaxed, _ = make_rollout("ldc2d", n_steps=12, n_trajs=2, relax=RELAXED, dataset=ds, noise=0.1)
    assert (
        main(["animate", str(plain), str(relaxed), "--trajectory", "1", "--every", "2", "--fps", "8", "--no-progress"])
        == 0
    )
    out = plain / "animation_traj1.mp4"
    n_frames, secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert (n_frames, secs) == (6, pytest.approx(6 / 8, abs=0.01))
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith(f"wrote {out}: 6 frames, 0.75 s at 8 fps, ") and line.endswith("MB (MP4)"), line
    assert f"{out.stat().st_size / 1e6:.2f} MB" in line
    assert not [p for p in plain.iterdir() if p.name.startswith(".")]  # no temporary file left
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 6 and frames.shape[1] % 2 == 0 and frames.shape[2] % 2 == 0
    # three panels (truth | plain | relaxed) and a colour bar: the middle panel is the plain rollout,
    # which diverged (NaN) from step 7 on, i.e. from frame 3 (steps 1, 3, 5, 7, ...): drawn before, empty after
    middle = (0.36, 0.56)
    assert _ink(frames[2], *middle) > 0.15
    assert _ink(frames[3], *middle) < 0.03 and _ink(frames[5], *middle) < 0.03
    assert _ink(frames[5], 0.05, 0.27) > 0.15 and _ink(frames[5], 0.66, 0.86) > 0.15  # truth and relaxed still drawn


def _has_viridis_yellow(frame: np.ndarray) -> bool:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return bool(((r > 200) & (g > 200) & (b < 80)).any())


def test_speed_colouring_as_a_gif(make_rollout, capsys):
    ro, _ = make_rollout("ldc2d", n_steps=9)
    out = ro / "speed.gif"
    assert (
        main(
            ["animate", str(ro), "--color", "speed", "--every", "3", "--fps", "10", "--out", str(out), "--no-progress"]
        )
        == 0
    )
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 3
    assert iio.immeta(out)["duration"] == 100  # ms per frame at 10 fps
    assert "3 frames, 0.3 s at 10 fps" in capsys.readouterr().out
    # speed uses viridis (its top is yellow), density RdBu (no yellow anywhere)
    assert _has_viridis_yellow(frames[0][..., :3])
    assert main(["animate", str(ro), "--every", "3", "--out", str(ro / "density.gif"), "--no-progress"]) == 0
    assert not _has_viridis_yellow(iio.imread(ro / "density.gif", index=0)[..., :3])


def test_gif_fallback_without_ffmpeg(make_rollout, capsys, monkeypatch, tmp_path):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    monkeypatch.setenv("IMAGEIO_FFMPEG_EXE", str(tmp_path / "no-ffmpeg-here"))
    assert main(["animate", str(ro), "--every", "2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "MP4 not possible" in out and "wrote a GIF instead" in out and "(GIF)" in out
    assert not (ro / "animation_traj0.mp4").exists()
    assert iio.imread(ro / "animation_traj0.gif", index=None).shape[0] == 4
    assert not [p for p in ro.iterdir() if p.name.startswith(".")]


def test_3d_scene_shows_a_slab(make_dataset, make_rollout):
    ds, _, _ = make_dataset("tgv3d", n_runs=4, n_frames=20)
    ro, _ = make_rollout("tgv3d", n_steps=6, n_trajs=1, dataset=ds)
    assert main(["animate", str(ro), "--no-progress"]) == 0
    n_frames, secs = imageio_ffmpeg.count_frames_and_secs(str(ro / "animation_traj0.mp4"))
    assert (n_frames, secs) == (6, pytest.approx(0.3, abs=0.01))


def test_rollouts_of_different_horizons_are_refused(make_rollout, capsys, tmp_path):
    short, ds = make_rollout("ldc2d", n_steps=8)
    long, _ = make_rollout("ldc2d", n_steps=12, dataset=ds, name="long")
    before = tree(tmp_path)
    line = cli_fails(capsys, ["animate", short, long, "--no-progress"], [long, short])
    assert "n_steps 8 vs 12" in line
    assert tree(tmp_path) == before


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--out", "{file}/x.mp4"], "is not a folder"),  # a file stands where the folder should be
        (["--out", "{ro}/x.avi"], ".mp4 or .gif"),
        (["--fps", "0"], "--fps"),
        (["--every", "0"], "--every"),
    ],
)
def test_bad_output_or_options_are_one_line_and_leave_nothing(make_rollout, capsys, tmp_path, argv, match):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    (tmp_path / "file").write_text("not a folder")
    argv = [a.format(file=tmp_path / "file", ro=ro) for a in argv]
    before = tree(tmp_path)
    line = cli_fails(capsys, ["animate", ro, *argv, "--no-progress"], [])
    assert match in line, line
    if argv[0] == "--out":
        assert argv[1] in line
    assert tree(tmp_path) == before


def test_an_interrupted_animation_leaves_nothing(make_rollout, capsys, interrupt_after, tmp_path):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    calls = interrupt_after(bench.animate, "particle_density", 6)  # a few frames in
    before = tree(tmp_path)
    assert main(["animate", str(ro), "--out", str(tmp_path / "new" / "a.mp4"), "--no-progress"]) == 130
    assert len(calls) > 6
    assert tree(tmp_path) == before  # neither the file, nor its temporary, nor the folder made for it
