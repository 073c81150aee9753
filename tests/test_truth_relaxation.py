"""The ground truth under relaxation (bench.stability.truth_relaxation): without relaxation the
oracle reproduces the truth in both modes; with one, one step's damage (teacher forcing) is smaller
than what accumulates (free running), and the counts see a particle pushed into a wall."""

import subprocess
import sys

import jax
import numpy as np
import pytest

from bench.relax import RelaxParams
from bench.stability import truth_relaxation as tr

jax.config.update("jax_enable_x64", True)


def test_the_oracle_holds_the_truth_and_relaxation_drift_accumulates_only_free_running(make_dataset):
    folder, _, _ = make_dataset("dam2d", n_runs=3, n_frames=24)
    rows = tr.truth_under_relaxation(folder, [RelaxParams(), RelaxParams(3, 0.03)], n_steps=12)
    by = {(r.setting, r.mode): r for r in rows}
    for mode in ("teacher forcing", "free running"):
        plain = by[("none", mode)]
        assert plain.drift_max_dx < 1e-9 and plain.rho_mae == pytest.approx(plain.rho_mae_truth, rel=1e-9)
        assert plain.near_wall == plain.near_wall_truth and plain.leaked == 0 and plain.diverged_at is None
    forced, free = by[("l3_a0.03", "teacher forcing")], by[("l3_a0.03", "free running")]
    assert 0 < forced.drift_rms_dx < free.drift_rms_dx  # one step's displacement, then their sum
    # the relaxation spreads the random walk's clumps: the density error falls below the truth's
    assert forced.rho_mae < forced.rho_mae_truth
    assert "| l3_a0.03 | free running | 12 |" in tr.markdown(rows, folder)
    # the command, with and without --out
    for extra in ([], ["--out", str(folder.parent / "truth.md")]):
        out = subprocess.run(
            [sys.executable, "-m", "bench.cli", "truth-relaxation", str(folder), "--settings=0:0", "--steps=3", *extra],
            capture_output=True,
            text=True,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert "| none | teacher forcing | 3 |" in out.stdout
    assert "| none | free running | 3 |" in (folder.parent / "truth.md").read_text()


def test_near_wall_counts_fluid_inside_half_a_dx_of_a_wall_particle():
    walls = np.array([[0.0, 0.0], [1.0, 0.0]])
    fluid = np.array([[0.0, 0.04], [0.5, 0.5], [1.0, 0.2]])
    frame = np.concatenate([walls, fluid])[None]
    is_wall = np.array([True, True, False, False, False])
    assert tr._near_wall(frame, is_wall, ~is_wall, 0.1) == 1  # only the one 0.04 away
    assert tr._near_wall(frame, is_wall, ~is_wall, 0.5) == 2


@pytest.mark.parametrize("bad", ["3", "3:x", "-1:0.1", "2:0.1:0.2:1", "3:-0.1"])
def test_bad_settings_are_one_line(tmp_path, bad):
    out = subprocess.run(
        [sys.executable, "-m", "bench.cli", "truth-relaxation", str(tmp_path), f"--settings={bad}"],
        capture_output=True,
        text=True,
    )
    assert out.returncode != 0 and "--settings" in out.stderr and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_settings_read_the_momentum_fraction_and_refuse_a_second_or_a_bad_one():
    from bench.cli import CommandError, _relax_settings

    got = _relax_settings("3:0.03,3:0.03:nm,3:0.03:m0.5,3:0.03:cw:m0.25,1:0.01:0.1:m0,0:0")
    assert got == [
        RelaxParams(3, 0.03),
        RelaxParams(3, 0.03, momentum=False),
        RelaxParams(3, 0.03, momentum=0.5),
        RelaxParams(3, 0.03, momentum=0.25, complete_walls=True),
        RelaxParams(1, 0.01, 0.1, momentum=False),
        RelaxParams(),
    ]
    for bad in ("3:0.03:nm:m0.5", "3:0.03:m0.5:m0.2", "3:0.03:m1.5", "3:0.03:mx", "0:0:m0.5", "3:0.03:cw:cw"):
        with pytest.raises(CommandError, match="--settings"):
            _relax_settings(bad)
