import json
import subprocess
import sys

import h5py
import numpy as np

from bench.cli import main
from bench.data.verify import verify_dataset


def run_verify(capsys, folder):
    rc = main(["datasets", "verify", str(folder)])
    return rc, capsys.readouterr().out


def error_lines(out):
    return [line for line in out.splitlines() if line.startswith("ERROR ")]


def test_clean_dataset_verifies(make_dataset, capsys):
    folder, _, _ = make_dataset("ldc2d", n_runs=1, n_frames=24)
    rc, out = run_verify(capsys, folder)
    assert rc == 0, out
    assert out.strip().endswith("OK")
    assert verify_dataset(folder, check_statistics=True).ok


def test_truncated_hdf5(make_dataset, capsys):
    folder, _, _ = make_dataset()
    path = folder / "train.h5"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    rc, out = run_verify(capsys, folder)
    errors = error_lines(out)
    assert rc == 1 and len(errors) == 1
    assert "train.h5" in errors[0] and "truncated" in errors[0]
    assert "Traceback" not in out


def test_garbage_hdf5(make_dataset, capsys):
    folder, _, _ = make_dataset()
    (folder / "valid.h5").write_bytes(b"not an hdf5 file at all" * 10)
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "valid.h5" in error and "not a readable HDF5 file" in error


def test_nan_positions(make_dataset, capsys):
    folder, _, _ = make_dataset()
    with h5py.File(folder / "test.h5", "r+") as f:
        pos = f["00000/position"][()]
        pos[7, 3, 1] = np.nan
        f["00000/position"][...] = pos
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "test.h5[00000]" in error and "NaN" in error and "frame 7, particle 3" in error


def test_missing_metadata_key(make_dataset, capsys):
    folder, _, _ = make_dataset()
    m = json.loads((folder / "metadata.json").read_text())
    del m["default_connectivity_radius"]
    (folder / "metadata.json").write_text(json.dumps(m))
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "metadata.json" in error and "default_connectivity_radius" in error


def test_wrong_dim(make_dataset, capsys):
    folder, _, _ = make_dataset("tgv2d")
    m = json.loads((folder / "metadata.json").read_text())
    m.update(
        dim=3,
        bounds=[[0, 1]] * 3,
        periodic_boundary_conditions=[True] * 3,
        vel_mean=[0.0] * 3,
        vel_std=[1.0] * 3,
        acc_mean=[0.0] * 3,
        acc_std=[1.0] * 3,
    )
    (folder / "metadata.json").write_text(json.dumps(m))
    rc, out = run_verify(capsys, folder)
    errors = error_lines(out)
    assert rc == 1 and errors
    assert all("expected (T, N, 3) for a 3D dataset" in e for e in errors)


def test_particle_outside_bounds(make_dataset, capsys):
    folder, _, _ = make_dataset("ldc2d", n_runs=1, n_frames=24)
    with h5py.File(folder / "train.h5", "r+") as f:
        pos = f["00000/position"][()]
        pos[2, 5, 0] = -0.5
        f["00000/position"][...] = pos
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "particle 5 at frame 2 is outside the bounds on axis 0" in error


def test_missing_force_file(make_dataset, capsys):
    folder, _, _ = make_dataset("rpf2d", n_runs=1, n_frames=24)
    (folder / "force.py").unlink()
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "force.py" in error and "bench datasets generate rpf2d" in error


def test_missing_split_and_folder(make_dataset, capsys, tmp_path):
    folder, _, _ = make_dataset()
    (folder / "valid.h5").unlink()
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "valid.h5: missing" in error
    rc, out = run_verify(capsys, tmp_path / "nope")
    (error,) = error_lines(out)
    assert rc == 1 and "dataset folder does not exist" in error


def test_stats_mismatch_detected(make_dataset):
    folder, _, _ = make_dataset()
    m = json.loads((folder / "metadata.json").read_text())
    m["vel_std"] = [v * 2 for v in m["vel_std"]]
    (folder / "metadata.json").write_text(json.dumps(m))
    assert verify_dataset(folder).ok  # cheap check does not recompute
    report = verify_dataset(folder, check_statistics=True)
    assert not report.ok and "vel_std" in report.problems[0]


def test_trajectory_count_mismatch(make_dataset, capsys):
    folder, _, _ = make_dataset()
    m = json.loads((folder / "metadata.json").read_text())
    m["num_trajs_train"] = 7
    (folder / "metadata.json").write_text(json.dumps(m))
    rc, out = run_verify(capsys, folder)
    (error,) = error_lines(out)
    assert rc == 1 and "num_trajs_train is 7 but train.h5 holds 2" in error


def test_lagrangebench_style_all_true_pbc_is_a_note(make_dataset, capsys):
    folder, _, _ = make_dataset("ldc2d", n_runs=1, n_frames=24)
    m = json.loads((folder / "metadata.json").read_text())
    m["periodic_boundary_conditions"] = [True, True, True]  # what jax-sph writes
    (folder / "metadata.json").write_text(json.dumps(m))
    rc, out = run_verify(capsys, folder)
    assert rc == 0 and "note: metadata periodic_boundary_conditions" in out


def test_console_script_exit_code(make_dataset):
    folder, _, _ = make_dataset()
    (folder / "metadata.json").write_text("{broken")
    proc = subprocess.run(
        [sys.executable, "-m", "bench.cli", "datasets", "verify", str(folder)], capture_output=True, text=True
    )
    assert proc.returncode == 1
    assert "metadata.json: not valid JSON" in proc.stdout
