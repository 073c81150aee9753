"""bench.rollout_folder: reading a stored rollout, its ground truth, its divergence; the bad
folders `bench render`, `bench animate` and `bench export vtk` refuse in one line."""

import csv
import json
import re

import h5py
import numpy as np
import pytest
from conftest import cli_fails, tree

from bench.cli import main
from bench.relax import RelaxParams
from bench.rollout_folder import RolloutFolder, RolloutFolderError


def test_truth_is_the_evaluation_chunk_of_the_test_split(make_rollout):
    ro, ds = make_rollout("ldc2d", n_steps=8, isl=6, n_trajs=2)
    folder = RolloutFolder.open(ro)
    assert folder.n_trajectories == 2 and folder.n_steps == 8 and folder.split == "test"
    # 30 frames cut into chunks of 6 + 8 = 14 frames: chunk 1 starts at frame 14
    with h5py.File(ds / "test.h5") as f:
        stored = f["00000/position"][()]
        ptype = f["00000/particle_type"][()]
    np.testing.assert_array_equal(folder.truth(1), stored[14 + 6 : 14 + 6 + 8])
    np.testing.assert_array_equal(folder.last_input(1), stored[14 + 5])
    np.testing.assert_array_equal(folder.truth(0), stored[6:14])
    np.testing.assert_array_equal(folder.particle_type(1), ptype)
    np.testing.assert_array_equal(folder.trajectory(1), np.load(ro / "rollout.npz")["positions"][1])
    assert folder.label == "gns baseline · none"
    meta = json.loads((ds / "metadata.json").read_text())
    assert folder.frame_time == pytest.approx(meta["dt"] * meta["write_every"])


def test_label_of_a_run_store_folder_comes_from_its_record(make_rollout):
    ro, _ = make_rollout("ldc2d", n_steps=8, relax=RelaxParams(loops=3, alpha=0.1))
    summary = json.loads((ro / "summary.json").read_text())
    del summary["model"], summary["variant"]  # the harness keeps them in record.json
    (ro / "summary.json").write_text(json.dumps(summary))
    assert RolloutFolder.open(ro).label == "ldc2d_gns_baseline · l3_a0.1"  # without a record: the checkpoint's run
    (ro / "record.json").write_text(json.dumps({"config": {"model": "segnn", "variant": "g"}}))
    assert RolloutFolder.open(ro).label == "segnn g · l3_a0.1"


def test_divergence_from_non_finite_frames_the_summary_and_where_the_metrics_stop(make_rollout):
    ro, _ = make_rollout("ldc2d", n_steps=8, n_trajs=2, diverge_at={0: 5})
    assert RolloutFolder.open(ro).diverged_at(0) == 5
    assert RolloutFolder.open(ro).diverged_at(1) is None
    # a rollout that left the domain has finite positions: the summary's verdict says so
    summary = json.loads((ro / "summary.json").read_text())
    assert summary["trajectories"][1] == {
        "trajectory": 1,
        "dataset_trajectory": 0,  # 30 frames hold two chunks of 6 + 8: the second starts at frame 14
        "first_frame": 20,
        "diverged_step": None,
    }
    summary["trajectories"][1]["diverged_step"] = 7  # rollout step 7: index 6
    (ro / "summary.json").write_text(json.dumps(summary))
    assert RolloutFolder.open(ro).diverged_at(1) == 6
    # a summary written before "diverged_step" holds the index as "diverged_at"
    summary["trajectories"][1] = {"trajectory": 1, "diverged_at": 4}
    (ro / "summary.json").write_text(json.dumps(summary))
    assert RolloutFolder.open(ro).diverged_at(1) == 4
    # an older summary has no per-trajectory verdict: the metrics stop at the divergence step
    del summary["trajectories"]
    (ro / "summary.json").write_text(json.dumps(summary))
    assert RolloutFolder.open(ro).diverged_at(1) is None
    rows = list(csv.reader((ro / "metrics.csv").open()))
    kept = [r for r in rows if not (r[0] == "1" and r[1] == "mse" and int(r[2]) >= 4)]  # steps 1..3 scored
    with (ro / "metrics.csv").open("w", newline="") as f:
        csv.writer(f).writerows(kept)
    assert RolloutFolder.open(ro).diverged_at(1) == 3


def test_render_reads_through_the_folder_and_needs_no_input_window(make_rollout, capsys):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    summary = json.loads((ro / "summary.json").read_text())
    assert RolloutFolder.open(ro).step_label(1, 7) == "step 8 · frame 27"  # chunk 1 starts at frame 14
    del summary["input_seq_length"], summary["trajectories"]  # an older folder: render needs only the metadata
    (ro / "summary.json").write_text(json.dumps(summary))
    assert RolloutFolder.open(ro).step_label(1, 7) == "step 8"
    assert main(["render", str(ro), "--trajectory", "1", "--steps", "1,8"]) == 0
    assert (ro / "density_traj1.png").stat().st_size > 1000
    with pytest.raises(RolloutFolderError, match="input_seq_length"):
        RolloutFolder.open(ro).truth(0)


def _drop(key):
    def edit(ro, ds):
        s = json.loads((ro / "summary.json").read_text())
        del s[key]
        (ro / "summary.json").write_text(json.dumps(s))
        return ro / "summary.json"

    return edit


def _write(name, text):
    def edit(ro, ds):
        (ro / name).write_text(text)
        return ro / name

    return edit


def _remove(name):
    def edit(ro, ds):
        (ro / name).unlink()
        return ro / name if name != "summary.json" else ro

    return edit


def _move_dataset(ro, ds):
    ds.rename(ds.parent / "moved")
    return ds


def _truncate_npz(ro, ds):
    data = (ro / "rollout.npz").read_bytes()
    (ro / "rollout.npz").write_bytes(data[: len(data) // 2])
    return ro / "rollout.npz"


BAD = {
    "missing folder": (lambda ro, ds: ro.parent / "nope", "no such folder"),
    "no summary.json": (_remove("summary.json"), "summary.json"),
    "corrupt summary.json": (_write("summary.json", '{"split": "test", '), "not valid JSON"),
    "summary not an object": (_write("summary.json", "[1, 2]"), "JSON object"),
    "no rollout.npz": (_remove("rollout.npz"), "--no-positions"),
    "truncated rollout.npz": (_truncate_npz, "cannot be read"),
    "no dataset in summary": (_drop("dataset"), "re-run the rollout"),
    "no input_seq_length": (_drop("input_seq_length"), "re-run the rollout"),
    "dataset moved away": (_move_dataset, "restore the dataset"),
    "trajectory out of range": (lambda ro, ds: ro, r"0\.\.1"),
}
COMMANDS = {
    "render": lambda ro, k: ["render", ro, "--trajectory", k],
    "animate": lambda ro, k: ["animate", ro, "--trajectory", k, "--no-progress"],
    "export": lambda ro, k: ["export", "vtk", ro, "--trajectory", k, "--no-progress"],
}


# render needs no ground truth, so a folder without input_seq_length is fine for it (test above)
CASES = [
    (case, command) for command in COMMANDS for case in BAD if (command, case) != ("render", "no input_seq_length")
]


@pytest.mark.parametrize("case, command", CASES)
def test_bad_rollout_folders_are_one_line_and_leave_nothing(make_rollout, capsys, tmp_path, case, command):
    ro, ds = make_rollout("ldc2d", n_steps=8, n_trajs=2)
    edit, fix = BAD[case]
    named = edit(ro, ds)
    k = 5 if case == "trajectory out of range" else 0
    before = tree(tmp_path)
    line = cli_fails(capsys, COMMANDS[command](named if case == "missing folder" else ro, k), [named])
    if not (command == "export" and case == "no summary.json"):  # export: "neither a rollout nor a dataset folder"
        assert re.search(fix, line), line
    assert tree(tmp_path) == before


def test_metrics_files_of_both_numberings_load_to_the_same_series(tmp_path):
    """A metrics.csv with a frame column holds rollout steps (1-based); one without (written before
    the one numbering) holds 0-based indices: both load to the same series and the same frame."""
    from bench.reports.plots import load_trajectory_metrics
    from bench.results import metrics_csv_steps

    new, old = tmp_path / "new", tmp_path / "old"
    new.mkdir(), old.mkdir()
    (new / "metrics.csv").write_text("trajectory,metric,step,frame,value\n0,mse,1,6,0.5\n0,mse,2,7,0.7\n")
    (old / "metrics.csv").write_text("trajectory,metric,step,value\n0,mse,0,0.5\n0,mse,1,0.7\n")
    (a,), (b,) = load_trajectory_metrics(new), load_trajectory_metrics(old)
    for t in (a, b):
        np.testing.assert_array_equal(t.series["mse"][0], [0, 1])
        np.testing.assert_array_equal(t.series["mse"][1], [0.5, 0.7])
    assert metrics_csv_steps(["trajectory", "metric", "step", "frame", "value"]) == 0
    assert metrics_csv_steps(["trajectory", "metric", "step", "value"]) == 1
