"""`bench export vtk`: every .vtu of a series read back with meshio against the stored positions
(rollout.npz, the dataset's HDF5), velocities against finite differences, the .pvd's files and
times; bad inputs, unsafe outputs and interrupted exports."""

import json
import xml.etree.ElementTree as ET

import h5py
import meshio
import numpy as np
import pytest
from conftest import cli_fails, tree

import bench.export_vtk
from bench.cli import main
from bench.frame_kinematics import frame_velocities
from bench.render import particle_density


def _series(pvd):
    """[(time, file)] of a .pvd, checked to be a ParaView Collection."""
    root = ET.parse(pvd).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.find("Collection").iter("DataSet")]


def _meta(ds):
    m = json.loads((ds / "metadata.json").read_text())
    return m, m["dt"] * m["write_every"]


def test_rollout_series_hold_the_rollout_and_the_truth(make_dataset, make_rollout, capsys):
    ds, _, _ = make_dataset("ldc2d", n_frames=30)  # test: one run of 30 frames, chunks of 6 + 8 frames
    ro, _ = make_rollout("ldc2d", n_steps=8, n_trajs=2, dataset=ds)
    assert main(["export", "vtk", str(ro), "--trajectory", "1", "--no-progress"]) == 0
    out = ro / "vtk_traj1"
    assert f"wrote {out}: 16 .vtu files" in capsys.readouterr().out
    meta, ft = _meta(ds)
    pred = np.load(ro / "rollout.npz")["positions"][1]
    with h5py.File(ds / "test.h5") as f:
        stored, ptype = f["00000/position"][()], f["00000/particle_type"][()]
    chunk = stored[14:28]  # the second chunk: inputs 14..19, steps at 20..27
    listed = set()
    for name, frames in (("rollout_traj1", pred), ("truth_traj1", chunk[6:])):
        series = _series(out / f"{name}.pvd")
        times = [t for t, _ in series]
        assert len(series) == 8 and np.all(np.diff(times) > 0)
        # a step's time is its frame in the dataset trajectory times dt * write_every: step 1 is frame 20
        np.testing.assert_allclose(times, (20 + np.arange(8)) * ft, rtol=1e-12)
        assert [file for _, file in series] == [f"{name}_step{s:04d}_frame{20 + s - 1:05d}.vtu" for s in range(1, 9)]
        previous = np.concatenate([chunk[5:6], frames[:-1]])
        for s, (_, file) in enumerate(series):
            listed.add(file)
            mesh = meshio.read(out / file)
            assert mesh.points.dtype == np.float32
            np.testing.assert_array_equal(mesh.points[:, :2], frames[s])
            np.testing.assert_array_equal(mesh.points[:, 2], 0.0)
            assert [c.type for c in mesh.cells] == ["vertex"] and len(mesh.cells[0].data) == len(ptype)
            np.testing.assert_array_equal(mesh.point_data["particle_type"], ptype)
            v = (frames[s].astype(np.float64) - previous[s]) / ft  # ldc2d has walls on every axis: no wrap
            np.testing.assert_allclose(mesh.point_data["velocity"][:, :2], v, rtol=1e-6, atol=1e-9)
            np.testing.assert_array_equal(mesh.point_data["velocity"][:, 2], 0.0)
            np.testing.assert_allclose(mesh.point_data["density"], particle_density(frames[s], meta), rtol=1e-6)
    assert listed == {p.name for p in out.glob("*.vtu")}  # every file in a series, no stray one
    assert not pred.tolist() == chunk[6:].tolist()  # the two series differ (the rollout is noisy)


def test_every_n_frames_of_a_dataset_trajectory(make_dataset, capsys):
    ds, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=30)
    assert (
        main(["export", "vtk", str(ds), "--split", "train", "--trajectory", "1", "--every", "4", "--no-progress"]) == 0
    )
    out = ds / "vtk_train_traj1"
    meta, ft = _meta(ds)
    with h5py.File(ds / "train.h5") as f:
        stored, ptype = f["00001/position"][()], f["00001/particle_type"][()]
    series = _series(out / "train_traj1.pvd")
    frames = list(range(0, 30, 4))
    assert [t for t, _ in series] == pytest.approx([i * ft for i in frames], rel=1e-12)
    assert sorted(f for _, f in series) == sorted(p.name for p in out.glob("*.vtu"))
    box = np.diff(np.asarray(meta["bounds"]), axis=1)[:, 0]
    for i, (_, file) in zip(frames, series):
        mesh = meshio.read(out / file)
        np.testing.assert_array_equal(mesh.points[:, :2], stored[i])
        np.testing.assert_array_equal(mesh.point_data["particle_type"], ptype)
        j = max(i, 1)  # frame 0 has no frame before it: it takes frame 1's difference
        d = stored[j].astype(np.float64) - stored[j - 1]
        d = (d + box / 2) % box - box / 2  # TGV is periodic: minimum image
        np.testing.assert_allclose(mesh.point_data["velocity"][:, :2], d / ft, rtol=1e-6, atol=1e-9)


def test_a_3d_rollout(make_dataset, make_rollout):
    ds, _, _ = make_dataset("tgv3d", n_runs=4, n_frames=20)
    ro, _ = make_rollout("tgv3d", n_steps=4, n_trajs=1, dataset=ds)
    assert main(["export", "vtk", str(ro), "--out", str(ro / "vtk"), "--no-progress"]) == 0
    pred = np.load(ro / "rollout.npz")["positions"][0]
    series = _series(ro / "vtk" / "rollout_traj0.pvd")
    assert len(series) == 4
    for s, (_, file) in enumerate(series):
        mesh = meshio.read(ro / "vtk" / file)
        np.testing.assert_array_equal(mesh.points, pred[s])
        assert mesh.point_data["velocity"].shape == pred[s].shape


def test_velocity_takes_the_minimum_image_on_periodic_axes_only(make_dataset):
    ds, _, _ = make_dataset("tgv2d")  # periodic in x and y, box 1 x 1
    meta, ft = _meta(ds)
    before = np.array([[0.99, 0.5]])
    frames = np.array([[[0.01, 0.5]], [[0.03, 0.52]]])  # crosses x = 1 -> 0: moved +0.02, not -0.98
    v = frame_velocities(frames, before, meta)
    np.testing.assert_allclose(v[:, 0], [[0.02 / ft, 0.0], [0.02 / ft, 0.02 / ft]], rtol=1e-9)
    walled, _, _ = make_dataset("ldc2d", name="ldc")
    lmeta, lft = _meta(walled)
    np.testing.assert_allclose(frame_velocities(frames, before, lmeta)[0, 0, 0], -0.98 / lft, rtol=1e-9)


def test_bad_inputs_are_one_line_and_leave_nothing(make_dataset, make_rollout, capsys, tmp_path):
    ds, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=30)
    ro, _ = make_rollout("tgv2d", n_steps=8, dataset=ds)
    (tmp_path / "empty").mkdir()
    (tmp_path / "file").write_text("x")
    before = tree(tmp_path)
    cases = [
        (["export", "vtk", tmp_path / "empty"], [tmp_path / "empty"], "neither a rollout folder"),
        (["export", "vtk", tmp_path / "nope"], [tmp_path / "nope"], "no such folder"),
        (["export", "vtk", ds, "--trajectory", "7"], [ds / "test.h5"], "out of range"),
        (["export", "vtk", ds, "--split", "valid", "--trajectory", "-1"], [ds / "valid.h5"], "out of range"),
        (["export", "vtk", ro, "--trajectory", "2"], [ro], "out of range"),
        (["export", "vtk", ro, "--split", "valid"], [ro], "rollout of the test split"),
        (["export", "vtk", ro, "--out", tmp_path / "file" / "vtk"], [tmp_path / "file"], "not a folder"),
        (["export", "vtk", ds, "--out", tmp_path / "file" / "vtk"], [tmp_path / "file"], "not a folder"),
        (["export", "vtk", ro, "--out", ro], [ro], "holds other files"),  # would replace the rollout itself
        (["export", "vtk", ds, "--out", tmp_path], [tmp_path], "holds other files"),
        (["export", "vtk", ro, "--every", "0"], [], "--every"),
    ]
    for argv, names, match in cases:
        line = cli_fails(capsys, [*argv, "--no-progress"], names)
        assert match in line, (argv, line)
        assert tree(tmp_path) == before, argv


def test_an_earlier_export_is_replaced(make_rollout, capsys):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    assert main(["export", "vtk", str(ro), "--no-progress"]) == 0
    assert main(["export", "vtk", str(ro), "--every", "4", "--no-progress"]) == 0
    assert sorted(p.name for p in (ro / "vtk_traj0").iterdir()) == [
        "rollout_traj0.pvd",
        "rollout_traj0_step0001_frame00006.vtu",
        "rollout_traj0_step0005_frame00010.vtu",
        "truth_traj0.pvd",
        "truth_traj0_step0001_frame00006.vtu",
        "truth_traj0_step0005_frame00010.vtu",
    ]


def test_an_interrupted_export_leaves_nothing(make_rollout, capsys, interrupt_after, tmp_path):
    ro, _ = make_rollout("ldc2d", n_steps=8)
    calls = interrupt_after(bench.export_vtk, "particle_density", 5)  # a few frames in
    before = tree(tmp_path)
    assert main(["export", "vtk", str(ro), "--out", str(tmp_path / "new" / "vtk"), "--no-progress"]) == 130
    assert len(calls) > 5
    assert tree(tmp_path) == before
