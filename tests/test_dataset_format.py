import json
import os

import h5py
import numpy as np
import pytest
from conftest import synthetic_runs

from bench.data import read_split
from bench.data.assemble import assemble_dataset, dataset_path
from bench.data.h5format import Trajectory, write_dataset
from bench.data.metadata import LAGRANGEBENCH_KEYS, dataset_folder_name, load_metadata
from bench.data.splits import split_counts
from bench.data.statistics import normalization_statistics
from bench.data.windows import eval_chunks, train_windows
from bench.scenes import get_scene


def test_round_trip_arrays_and_metadata(make_dataset):
    folder, runs, tags = make_dataset("tgv2d", n_runs=4, n_frames=30)
    metadata = load_metadata(folder)
    assert json.loads((folder / "metadata.json").read_text()) == metadata
    # 4 runs -> 2 train, 1 valid, 1 test, in seed order
    expected = {"train": runs[0:2], "valid": runs[2:3], "test": runs[3:4]}
    for split, want in expected.items():
        got = read_split(folder, split)
        assert len(got) == len(want)
        for traj, run in zip(got, want):
            np.testing.assert_array_equal(traj.position, run.astype(np.float32))
            np.testing.assert_array_equal(traj.particle_type, tags)
    assert metadata["num_trajs_train"] == 2 and metadata["num_trajs_test"] == 1
    assert metadata["num_particles_max"] == len(tags)


def test_long_run_is_cut_chronologically(make_dataset):
    folder, (run,), _ = make_dataset("rpf2d", n_runs=1, n_frames=40)
    train, valid, test = (read_split(folder, s)[0].position for s in ("train", "valid", "test"))
    # ceil(40/4) = 10 frames each for valid and test, 20 for train (gen_dataset.py)
    assert (len(train), len(valid), len(test)) == (20, 10, 10)
    np.testing.assert_array_equal(np.concatenate([train, valid, test]), run.astype(np.float32))
    m = load_metadata(folder)
    assert (m["sequence_length_train"], m["sequence_length_test"]) == (19, 9)


def test_layout_is_what_lagrangebench_reads(make_dataset):
    folder, runs, tags = make_dataset("dam2d", n_runs=4, n_frames=12)
    assert sorted(p.name for p in folder.iterdir()) == ["force.py", "metadata.json", "test.h5", "train.h5", "valid.h5"]
    with h5py.File(folder / "train.h5", "r") as f:
        assert list(f.keys()) == ["00000", "00001"]
        g = f["00000"]
        assert set(g.keys()) == {"position", "particle_type"}
        assert g["position"].dtype == np.float32 and g["position"].shape == (12, len(tags), 2)
        assert g["position"].compression == "gzip"
        assert np.issubdtype(g["particle_type"].dtype, np.integer) and g["particle_type"].shape == (len(tags),)
    m = json.loads((folder / "metadata.json").read_text())
    assert list(m)[: len(LAGRANGEBENCH_KEYS)] == list(LAGRANGEBENCH_KEYS)
    assert set(m) - set(LAGRANGEBENCH_KEYS) == {"bench"}
    assert m["case"] == "DAM" and m["dim"] == 2 and m["write_every"] == 20
    assert m["bounds"] == [[0.0, 5.966], [0.0, 2.6]]
    assert m["default_connectivity_radius"] == 0.14
    # LagrangeBench imports force_fn from force.py and vmaps it over single positions
    namespace = {}
    exec((folder / "force.py").read_text(), namespace)
    assert np.allclose(namespace["force_fn"](np.array([1.0, 0.5])), [0.0, -1.0])


def test_rpf_force_py_matches_scene_force(make_dataset):
    folder, _, _ = make_dataset("rpf3d", n_runs=1, n_frames=12)
    namespace = {}
    exec((folder / "force.py").read_text(), namespace)
    scene_force = get_scene("rpf3d").force_fn()
    for y in (0.1, 0.99, 1.01, 1.9):
        r = np.array([0.5, y, 0.25])
        np.testing.assert_allclose(namespace["force_fn"](r), scene_force(r[None])[0])


def test_no_force_file_without_force(make_dataset):
    folder, _, _ = make_dataset("ldc2d", n_runs=1, n_frames=12)
    assert not (folder / "force.py").exists()


def lagrangebench_two_pass_statistics(trajectories, box):
    """gen_dataset.py compute_statistics_h5, transcribed: periodic in all axes, fluid only."""

    def disp(a, b):
        return np.mod(a - b + box / 2, box) - box / 2

    vels, accs, vels_sq, accs_sq = [], [], [], []
    for r, tag in trajectories:
        r = r[:, tag == 0].astype(np.float64)
        vel = disp(r[1:], r[:-1])
        vels.append(vel.mean((0, 1)))
        accs.append((vel[1:] - vel[:-1]).mean((0, 1)))
    vel_mean, acc_mean = np.stack(vels).mean(0), np.stack(accs).mean(0)
    for r, tag in trajectories:
        r = r[:, tag == 0].astype(np.float64)
        vel = disp(r[1:], r[:-1])
        vels_sq.append(np.square(vel - vel_mean).mean((0, 1)))
        accs_sq.append(np.square(vel[1:] - vel[:-1] - acc_mean).mean((0, 1)))
    return vel_mean, np.stack(vels_sq).mean(0) ** 0.5, acc_mean, np.stack(accs_sq).mean(0) ** 0.5


def test_statistics_match_lagrangebench_algorithm():
    scene, runs, tags = synthetic_runs("tgv2d", n_runs=3, n_frames=25, step=0.3)
    box = np.asarray(scene.box("tiny"))
    # drift so that particles cross the periodic seam: a naive difference would blow up the std
    runs = [np.mod(r + np.arange(len(r))[:, None, None] * 0.013, box) for r in runs]
    ours = normalization_statistics(((r, tags) for r in runs), box, np.array([True, True]))
    vm, vs, am, as_ = lagrangebench_two_pass_statistics([(r, tags) for r in runs], box)
    np.testing.assert_allclose(ours["vel_mean"], vm, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(ours["vel_std"], vs, rtol=1e-9)
    np.testing.assert_allclose(ours["acc_mean"], am, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(ours["acc_std"], as_, rtol=1e-9)
    assert max(ours["vel_std"]) < 0.1  # the seam crossings were unwrapped


def test_statistics_exclude_walls_and_floor_zero_std():
    scene, runs, tags = synthetic_runs("ldc2d", n_runs=1, n_frames=10)
    run = runs[0].copy()
    run[:, tags != 0] += np.random.default_rng(1).normal(size=run[:, tags != 0].shape)  # wild walls: must be ignored
    stats = normalization_statistics([(run, tags)], np.asarray(scene.box("tiny")), np.array([False, False]))
    clean = normalization_statistics([(runs[0], tags)], np.asarray(scene.box("tiny")), np.array([False, False]))
    assert stats == clean
    still = np.repeat(runs[0][:1], 5, axis=0)
    assert normalization_statistics([(still, tags)], np.ones(2), np.array([False, False]))["vel_std"] == [1.0, 1.0]


def test_windows_as_lagrangebench():
    # tgv2d: 100 train trajectories of 126 frames, window 10 -> 11 700 samples (reference §1.6)
    assert len(train_windows([126] * 100)) == 11700
    w = train_windows([12], input_seq_length=6, max_pushforward=3)
    assert [(x.start, x.stop) for x in w] == [(0, 10), (1, 11), (2, 12)]
    # test: 126 frames in chunks of 26 -> 4 per trajectory; dam2d 401 frames, 395 steps -> whole trajectory
    assert len(eval_chunks([126] * 50, 6, 20)) == 200
    assert [(c.start, c.stop) for c in eval_chunks([401], 6, 395)] == [(0, 401)]
    assert [(c.start, c.stop) for c in eval_chunks([60], 6, 20)] == [(0, 26), (26, 52)]  # the tail is dropped
    assert [(c.start, c.stop) for c in eval_chunks([51], 6, 20)] == [(0, 51)]  # one chunk fits: whole trajectory
    with pytest.raises(ValueError, match="lower n_rollout_steps to at most 14"):
        eval_chunks([20], 6, 20)
    with pytest.raises(ValueError, match="training windows need 10 frames"):
        train_windows([9])


def test_split_counts():
    assert split_counts(200) == (100, 50, 50)  # tgv2d seeds
    assert split_counts(100) == (50, 25, 25)  # dam2d
    assert split_counts(40003) == (20001, 10001, 10001)  # rpf2d frames
    with pytest.raises(ValueError):
        split_counts(2)


def test_folder_names():
    assert dataset_folder_name(2, "TGV", 2500, 12600, 100) == "2D_TGV_2500_10kevery100"
    assert dataset_folder_name(2, "RPF", 3200, 20001, 100) == "2D_RPF_3200_20kevery100"
    assert dataset_folder_name(2, "DAM", 5740, 50 * 401, 100) == "2D_DAM_5740_20kevery100"
    assert dataset_folder_name(3, "LDC", 8160, 9999, 100) == "3D_LDC_8160_9kevery100"
    # the generated paper-preset names are LagrangeBench's
    for name, expected in [
        ("tgv2d", "2D_TGV_2500_10kevery100"),
        ("rpf2d", "2D_RPF_3200_20kevery100"),
        ("ldc2d", "2D_LDC_2708_10kevery100"),
        ("dam2d", "2D_DAM_5740_20kevery100"),
        ("tgv3d", "3D_TGV_8000_10kevery100"),
        ("rpf3d", "3D_RPF_8000_10kevery100"),
    ]:
        assert dataset_path("datasets", get_scene(name), "paper").name == expected
    assert dataset_path("datasets", get_scene("tgv2d"), "cpu").parent.name == "cpu"


def test_write_is_atomic(tmp_path, monkeypatch):
    scene, runs, tags = synthetic_runs("tgv2d", n_runs=4, n_frames=12)
    folder = tmp_path / "ds"
    import bench.data.h5format as h5format

    calls = {"n": 0}
    real = h5format.write_split

    def failing(path, trajectories):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full (simulated)")
        real(path, trajectories)

    monkeypatch.setattr(h5format, "write_split", failing)
    with pytest.raises(OSError, match="simulated"):
        assemble_dataset(scene, "tiny", runs, tags, folder)
    assert not folder.exists()
    assert os.listdir(tmp_path) == []  # no temporary folder left behind either
    monkeypatch.setattr(h5format, "write_split", real)
    assemble_dataset(scene, "tiny", runs, tags, folder)
    assert load_metadata(folder)["num_trajs_train"] == 2


def test_write_refuses_to_overwrite_and_needs_all_splits(tmp_path):
    t = Trajectory(np.zeros((3, 2, 2), np.float32), np.zeros(2, np.int32))
    write_dataset(tmp_path / "a", {"train": [t], "valid": [t], "test": [t]}, {"dim": 2})
    with pytest.raises(Exception, match="already exists"):
        write_dataset(tmp_path / "a", {"train": [t], "valid": [t], "test": [t]}, {"dim": 2})
    with pytest.raises(ValueError, match="empty: valid"):
        write_dataset(tmp_path / "b", {"train": [t], "valid": [], "test": [t]}, {"dim": 2})
