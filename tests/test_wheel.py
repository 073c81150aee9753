"""The wheel holds the package and its experiment specs, and nothing else at its top level: a
non-editable install finds experiments/train.yaml and benchmark.yaml inside bench/."""

import glob
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import bench
from bench.harness.spec import load_benchmark_spec
from bench.train.recipes import train_config
print(bench.__file__)
print(train_config("tiny", "gns", "tgv2d").step_max, len(load_benchmark_spec("tiny").scenes))
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("wheel")
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(folder), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    (built,) = glob.glob(str(folder / "bench-*.whl"))
    return built


def test_the_wheel_ships_the_specs_and_only_bench(tmp_path, wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")} == {"bench"}
    assert {"bench/experiments/train.yaml", "bench/experiments/benchmark.yaml"} <= set(names)
    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    # from a folder that is not the clone: the specs must come from the unpacked package
    probe = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=tmp_path,
        env={"PYTHONPATH": str(unpacked), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert probe.returncode == 0, probe.stderr[-2000:]
    where, numbers = probe.stdout.split("\n")[:2]
    assert where.startswith(str(unpacked)), where
    assert numbers == "40 7"


def test_bench_train_runs_from_the_unpacked_wheel_outside_the_clone(tmp_path, make_dataset, wheel):
    import os

    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    dataset, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=30)
    work = tmp_path / "elsewhere"
    work.mkdir()
    # the package comes from the wheel (PYTHONPATH is searched before the site-packages that hold
    # the clone's editable install); its dependencies from this interpreter's environment
    env = {**os.environ, "PYTHONPATH": str(unpacked)}
    argv = ["train", "tgv2d", "--preset", "tiny", "--path", str(dataset), "--steps", "4", "--no-progress"]
    where = "import bench, sys; from bench.cli import main; print(bench.__file__); sys.exit(main(sys.argv[1:]))"
    run = subprocess.run(
        [sys.executable, "-c", where, *argv], cwd=work, env=env, capture_output=True, text=True, timeout=600
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert run.stdout.startswith(str(unpacked)), run.stdout[:300]
    (latest,) = (work / "runs" / "train" / "tiny").glob("tgv2d_gns_baseline*/latest")
    assert (latest / "checkpoint.msgpack").is_file()
