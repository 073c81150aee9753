"""The wheel holds the package and its experiment specs, and nothing else at its top level: a
non-editable install finds experiments/train.yaml and benchmark.yaml inside bench/."""

import glob
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import bench
from bench.harness.spec import load_benchmark_spec
from bench.train.recipes import train_config
print(bench.__file__)
print(train_config("tiny", "gns", "tgv2d").step_max, len(load_benchmark_spec("tiny").scenes))
"""


def test_the_wheel_ships_the_specs_and_only_bench(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "wheel"), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = glob.glob(str(tmp_path / "wheel" / "bench-*.whl"))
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
