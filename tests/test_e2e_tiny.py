"""End to end: `bench run all --preset tiny` (the whole chain), a kill -9 in the middle of training
and a resume, and the Dask path on a LocalCluster giving the same tables as the in-process run.

The chain runs on four of the seven scenes, one of each kind (periodic TGV 2D, forced RPF 2D with
`_g` and Table 4, walled LDC 2D with its lid, 3D TGV), to keep the suite well inside CI's time: all
seven take ~15 minutes here, these four about half (the other three differ only in their data).
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from bench.harness.store import RunStore

BENCH = [sys.executable, "-m", "bench.cli"]
PAPER_ROWS = {"tgv2d": {"GNS", "GNS_p"}, "rpf2d": {"GNS", "GNS_g", "GNS_g,p"}, "ldc2d": {"GNS", "GNS_p"},
              "tgv3d": {"GNS", "GNS_p"}}  # fmt: skip
SCENES = ",".join(PAPER_ROWS)


def run_bench(args, timeout=1500):
    return subprocess.run(BENCH + args, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    t0 = time.time()
    out = run_bench(["run", "all", "--preset", "tiny", "--scenes", SCENES, "--data-dir", str(root / "datasets"),
                     "--runs-dir", str(root / "runs"), "--reports", str(root / "reports")])  # fmt: skip
    wall = time.time() - t0
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    print(f"bench run all --preset tiny: {wall:.0f} s\n" + out.stdout[-1500:])
    return root, out.stdout


def read_csv(path):
    with open(path) as f:
        return list(csv.reader(f))


def test_tiny_chain_writes_every_table_with_the_right_rows(tiny):
    root, stdout = tiny
    reports = root / "reports" / "tiny"
    for name in ("table1", "table1_extended", "table3", "table4", "paper_vs_ours", "error_vs_time"):
        for ext in ("md", "csv", "tex"):
            assert (reports / f"{name}.{ext}").is_file(), f"{name}.{ext}"
    rows = read_csv(reports / "table1.csv")
    assert rows[0] == ["Scene", "Model", "n", "MSE_n", "Sinkhorn", "MSE_Ekin"]
    by_scene = {}
    for scene_label, label, *values in rows[1:]:
        by_scene.setdefault(scene_label, set()).add(label)
        for v in values:  # a number, or a number flagged as diverged; never NaN, never "failed"
            assert "nan" not in v.lower() and v != "failed"
            float(v.split()[0])
    from bench.reports.tables import SCENE_LABEL

    assert set(by_scene) == {SCENE_LABEL[s] for s in PAPER_ROWS}
    for scene, must in PAPER_ROWS.items():
        got = by_scene[SCENE_LABEL[scene]]
        assert must <= got and got - must <= {"GNS_p,ν", "GNS_g,p,ν"}, (scene, got)
    t3 = read_csv(reports / "table3.csv")
    assert len(t3) == 1 + 4  # tuning chains: TGV 2D, RPF 2D (_g only, as the paper), LDC 2D, TGV 3D
    tr = read_csv(reports / "training.csv")
    results_json = json.loads((reports / "results.json").read_text())
    assert len(tr) == 1 + len(results_json["trainings"]) and all(r[-1].endswith(" over " + r[-1].split()[-1]) for r in tr[1:])
    assert all(t["eval_history"] and t["valid_trajectories"] for t in results_json["trainings"])
    assert (reports / "figures" / "learning_curves.png").is_file()
    t4 = read_csv(reports / "table4.csv")
    assert {r[0] for r in t4[1:]} == {"2D RPF"}
    assert any(p.suffix == ".png" for p in (reports / "figures").iterdir())
    results = json.loads((reports / "results.json").read_text())
    assert not results["failures"]
    assert "done in" in stdout


def test_plan_after_the_chain_lists_every_run_it_did_as_done(tiny):
    """`bench plan` replays the tuning recipe on the store: after a finished chain no step is left
    as a placeholder ("after alpha", "after tuning") and every listed run is one the chain did."""
    from bench.harness.pipeline import plan
    from bench.harness.spec import load_spec

    root, _ = tiny
    entries = plan(load_spec("tiny", scenes=SCENES.split(",")), root / "runs", root / "datasets")
    assert [e for e in entries if e["status"] != "done"] == []
    stages = {e["stage"] for e in entries}
    assert {"tune baseline", "tune alpha", "tune loops", "tune beta", "evaluate", "timing"} <= stages
    done = {r.key for r in RunStore(root / "runs").records() if r.status == "done"}
    assert {e["key"] for e in entries} <= done
    relaxed = [e for e in entries if e["stage"] == "evaluate" and ("_p" in e["run"] or ",p" in e["run"])]
    assert relaxed and all(e["key"] for e in relaxed)


def _records(runs):
    return {r.key: r for r in RunStore(runs).records()}


def test_kill_during_training_then_resume_recomputes_nothing_finished(tiny, tmp_path):
    root, _ = tiny
    runs = tmp_path / "runs"
    args = ["run", "all", "--preset", "tiny", "--scenes", "tgv2d", "--data-dir", str(root / "datasets"),
            "--runs-dir", str(runs), "--reports", str(tmp_path / "reports")]  # fmt: skip
    proc = subprocess.Popen(BENCH + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    running = runs / "store" / ".running"
    deadline = time.time() + 300
    killed_in_training = False
    while time.time() < deadline and proc.poll() is None:
        markers = [json.loads(p.read_text()) for p in running.glob("*") if not p.name.startswith(".")] if running.is_dir() else []
        if any(m["kind"] == "train" for m in markers):
            time.sleep(3)  # well inside the training
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            killed_in_training = True
            break
        time.sleep(0.2)
    assert killed_in_training, "the run finished or never reached training before the deadline"
    before = _records(runs)
    assert before and all(r.status in ("done", "running") for r in before.values())
    done_before = {k: r.finished for k, r in before.items() if r.status == "done"}
    assert done_before  # the dataset stage had finished
    out = run_bench(args)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    after = _records(runs)
    for key, finished in done_before.items():
        assert after[key].finished == finished, f"run {key} was recomputed"
    assert all(r.status == "done" for r in after.values())
    for folder in (runs / "store").iterdir():  # no corrupt or half-written record
        if folder.name.startswith("."):
            assert folder.name == ".running" and not [p for p in folder.iterdir() if not p.name.startswith(".")]
            continue
        json.loads((folder / "record.json").read_text())
    assert (tmp_path / "reports" / "tiny" / "table1.csv").is_file()
    # the in-process reference for the Dask test
    (tmp_path.parent / "inprocess_tables").mkdir(exist_ok=True)
    for name in ("table1.csv", "table3.csv"):
        (tmp_path.parent / "inprocess_tables" / name).write_text((tmp_path / "reports" / "tiny" / name).read_text())


def test_dask_local_cluster_gives_the_same_tables(tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    from bench.harness.executors import DaskExecutor
    from bench.harness.pipeline import run_all

    root, _ = tiny
    reference = tmp_path.parent / "inprocess_tables"
    if not (reference / "table1.csv").is_file():
        pytest.fail("needs the in-process tables of test_kill_during_training_then_resume_recomputes_nothing_finished")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        executor = DaskExecutor(distributed.Client(cluster))
        try:
            run_all("tiny", tmp_path / "runs", root / "datasets", tmp_path / "reports", executor, scenes=["tgv2d"], echo=lambda _: None)
        finally:
            executor.client.close()
    for name in ("table1.csv", "table3.csv"):
        assert (tmp_path / "reports" / "tiny" / name).read_text() == (reference / name).read_text(), name
