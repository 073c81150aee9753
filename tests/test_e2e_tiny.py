"""End to end: `bench run all --preset tiny` (the whole chain), a kill -9 in the middle of training
and a resume, and the Dask path on a LocalCluster giving the same tables as the in-process run.

The chain runs on four of the seven scenes, one of each kind (periodic TGV 2D, forced RPF 2D with
`_g` and Table 4, walled LDC 2D with its lid, 3D TGV), to keep the suite well inside CI's time: all
seven take ~15 minutes here, these four about half (the other three differ only in their data).
"""

import csv
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.harness.store import RunStore

BENCH = [sys.executable, "-m", "bench.cli"]
PAPER_ROWS = {  # the paper's rows, and each tuned variant at the paper's own Table 3 setting
    "tgv2d": {"GNS", "GNS_p", "GNS_p (paper's setting)"},
    "rpf2d": {"GNS", "GNS_g", "GNS_g,p", "GNS_g,p,ν (paper's setting)"},
    "ldc2d": {"GNS", "GNS_p", "GNS_p (paper's setting)"},
    "tgv3d": {"GNS", "GNS_p", "GNS_p (paper's setting)"},
}
SCENES = ",".join(PAPER_ROWS)


def run_bench(args, timeout=1500):
    return subprocess.run(BENCH + args, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    reuse = os.environ.get("BENCH_TINY_ROOT")  # reuse a finished tiny chain (a developer's shortcut)
    root = Path(reuse) if reuse else tmp_path_factory.mktemp("tiny")
    t0 = time.time()
    out = run_bench(
        [
            "run",
            "all",
            "--preset",
            "tiny",
            "--scenes",
            SCENES,
            "--data-dir",
            str(root / "datasets"),
            "--runs-dir",
            str(root / "runs"),
            "--reports",
            str(root / "reports"),
            "--mlflow",  # each run logged as it finishes, to reports/tiny/mlflow.db
        ]
    )
    wall = time.time() - t0
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    if not reuse:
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
    assert rows[0] == [
        "Scene",
        "Model",
        "n",
        "MSE_n",
        "Sinkhorn",
        "MSE_Ekin",
        "MSE_n / still",
        "status",
        "diverged",
        "trajectories",
        "first diverged step",
    ]
    by_scene = {}
    for scene_label, label, n, *values, still, status, diverged, n_trajs, first in rows[1:]:
        by_scene.setdefault(scene_label, set()).add(label)
        assert status == "done" and int(n) > 0 and 0 <= int(diverged) <= int(n_trajs)
        assert (first == "") == (int(diverged) == 0)  # the flag in its own column, a step where one diverged
        for v in values:  # numbers in the CSV: never NaN, never a flag or "failed" inside a cell
            assert "nan" not in v.lower() and math.isfinite(float(v))
        # against standing still: a positive number where no trajectory diverged, empty where one did
        assert (still == "") == (int(diverged) > 0)
        assert still == "" or float(still) > 0
    md = (reports / "table1.md").read_text()
    assert "| Scene" in md and "nan" not in md.lower()
    from bench.reports.tables import SCENE_LABEL

    assert set(by_scene) == {SCENE_LABEL[s] for s in PAPER_ROWS}
    for scene, must in PAPER_ROWS.items():
        got = by_scene[SCENE_LABEL[scene]]
        assert must <= got and got - must <= {"GNS_p,ν", "GNS_g,p,ν"}, (scene, got)
    t3 = read_csv(reports / "table3.csv")
    assert len(t3) == 1 + 4  # tuning chains: TGV 2D, RPF 2D (_g only, as the paper), LDC 2D, TGV 3D
    tr = read_csv(reports / "training.csv")
    results_json = json.loads((reports / "results.json").read_text())
    assert len(tr) == 1 + len(results_json["trainings"])
    head = tr[0]
    for r in tr[1:]:  # alive <= rolled out, over the scene's horizon
        row = dict(zip(head, r))
        assert 0 <= int(row["validation rollouts alive"]) <= int(row["validation rollouts"]) and int(row["horizon"]) > 0
        assert float(row["best validation MSE_10"]) > 0 and int(row["steps"]) == 40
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
    from bench.harness.plan import plan
    from bench.harness.spec import load_benchmark_spec

    root, _ = tiny
    entries = plan(load_benchmark_spec("tiny", scenes=SCENES.split(",")), root / "runs", root / "datasets")
    assert [e for e in entries if e["status"] != "done"] == []
    stages = {e["stage"] for e in entries}
    assert {"tune baseline", "tune alpha", "tune loops", "tune beta", "evaluate", "timing"} <= stages
    done = {r.key for r in RunStore(root / "runs").records() if r.status == "done"}
    assert {e["key"] for e in entries} <= done
    relaxed = [e for e in entries if e["stage"] == "evaluate" and ("_p" in e["run"] or ",p" in e["run"])]
    assert relaxed and all(e["key"] for e in relaxed)


def _records(runs):
    return {r.key: r for r in RunStore(runs).records()}


def _tuned_store(src_runs: Path, dst_runs: Path, scene: str) -> None:
    """A run store holding the fixture chain's dataset and tuning runs of `scene`, not its training
    or test evaluations: a chain on it trains and evaluates anew (the runs these tests are about)
    and reuses the tuning, whose keys follow from the training's configuration, not its result."""
    import shutil

    src, dst = RunStore(src_runs), RunStore(dst_runs)
    for r in src.records():
        tuning = r.kind == "evaluate" and r.config.get("split") == "valid"
        if r.status == "done" and r.config.get("scene") == scene and (r.kind == "generate" or tuning):
            shutil.copytree(src.folder(r.key), dst.folder(r.key))


def test_kill_during_training_then_resume_recomputes_nothing_finished(tiny, tmp_path):
    root, _ = tiny
    runs = tmp_path / "runs"
    args = [
        "run",
        "all",
        "--preset",
        "tiny",
        "--scenes",
        "tgv2d",
        "--data-dir",
        str(root / "datasets"),
        "--runs-dir",
        str(runs),
        "--reports",
        str(tmp_path / "reports"),
        "--no-animations",  # the tiny fixture's report checks the animations
    ]
    _tuned_store(root / "runs", runs, "tgv2d")
    proc = subprocess.Popen(BENCH + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    running = runs / "store" / ".running"
    deadline = time.time() + 300
    killed_in_training = False
    while time.time() < deadline and proc.poll() is None:
        markers = (
            [json.loads(p.read_text()) for p in running.glob("*") if not p.name.startswith(".")]
            if running.is_dir()
            else []
        )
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
    # the resumed chain's stage times say which runs it reused, and what they cost when computed
    res = json.loads((tmp_path / "reports" / "tiny" / "results.json").read_text())
    generated = [r for r in before.values() if r.kind == "generate" and r.status == "done"]
    assert res["stage_runs"]["datasets"]["reused"] == res["stage_runs"]["datasets"]["runs"] == len(generated) == 1
    assert res["stage_runs"]["datasets"]["reused_wall_s"] == pytest.approx(generated[0].wall_s)
    assert res["stage_runs"]["train"]["reused"] < res["stage_runs"]["train"]["runs"]  # killed inside it
    tune = res["stage_runs"]["tune alpha (loops=1)"]
    assert tune["runs"] == tune["reused"] > 0  # the fixture's tuning, reused
    assert re.search(r"datasets \d+\.\d min \(1 of 1 runs reused", out.stdout), out.stdout[-2000:]
    assert "(1 of 1 runs reused" in (tmp_path / "reports" / "tiny" / "index.html").read_text()
    # the in-process reference for the Dask test
    (tmp_path.parent / "inprocess_tables").mkdir(exist_ok=True)
    for name in ("table1.csv", "table3.csv"):
        (tmp_path.parent / "inprocess_tables" / name).write_text((tmp_path / "reports" / "tiny" / name).read_text())


def test_dask_local_cluster_gives_the_same_tables(tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    from bench.harness.executors import DaskExecutor
    from bench.reports.chain import run_all

    root, _ = tiny
    reference = tmp_path.parent / "inprocess_tables"
    if not (reference / "table1.csv").is_file():
        pytest.fail("needs the in-process tables of test_kill_during_training_then_resume_recomputes_nothing_finished")
    _tuned_store(root / "runs", tmp_path / "runs", "tgv2d")  # the training and test evaluations run on Dask
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        executor = DaskExecutor(distributed.Client(cluster))
        try:
            run_all(
                "tiny",
                tmp_path / "runs",
                root / "datasets",
                tmp_path / "reports",
                executor,
                scenes=["tgv2d"],
                echo=lambda _: None,
                animations=False,
            )
        finally:
            executor.client.close()
    for name in ("table1.csv", "table3.csv"):
        assert (tmp_path / "reports" / "tiny" / name).read_text() == (reference / name).read_text(), name


def test_tidy_results_hold_every_evaluated_number(tiny):
    """bench.results: the per-step frame of every test run and the summary frame agree with the
    run store's files and with results.json (the table cells)."""
    from bench import results

    root, _ = tiny
    res = results.load_results("tiny", root / "reports")
    cells = results.summary(res)
    done = [r for r in res["rows"] if r["status"] == "done"]
    assert len(cells[cells.metric == "mse"]) == len(res["rows"])
    for r in done:
        c = cells[(cells.key == r["key"]) & (cells.metric == "sinkhorn")].iloc[0]
        assert c["mean"] == r["summary"]["metrics"]["sinkhorn"]["mean"] and c["n_trajectories"] >= 1
    steps = results.load(res)  # the store named in results.json
    assert set(steps["key"]) == {r["key"] for r in done}
    r = done[0]
    with open(root / "runs" / "store" / r["key"] / "metrics.csv") as f:
        raw = list(csv.DictReader(f))
    mine = steps[steps.key == r["key"]]
    assert len(mine) == len(raw)
    # the time mean of a trajectory's MSE series is the summary's value (one test trajectory at tiny)
    mse = mine[(mine.metric == "mse") & (mine.trajectory == 0)]["value"]
    assert r["summary"]["metrics"]["mse"]["n"] == 1 and math.isclose(
        mse.mean(), r["summary"]["metrics"]["mse"]["mean"], rel_tol=1e-12
    )
    curves = results.per_step(steps[steps.metric == "mse"])
    assert (curves["q25"] <= curves["mean"] + 1e-15).all() and (curves["count"] >= 1).all()
    with pytest.raises(results.ResultsError, match="not valid JSON"):
        bad = root / "bad_reports" / "tiny"
        bad.mkdir(parents=True, exist_ok=True)
        (bad / "results.json").write_text('{"rows": [')
        results.load_results("tiny", root / "bad_reports")


def test_readme_pandas_example_runs_on_the_tiny_store(tiny):
    import contextlib
    import io
    import re
    from pathlib import Path

    root, _ = tiny
    readme = (Path(__file__).parent.parent / "README.md").read_text()
    block = re.search(r"<!-- pandas example -->\s*```python\n(.*?)```", readme, re.S)
    assert block, "README.md: the pandas example block is missing"
    code = block.group(1)
    assert len(code.strip().splitlines()) <= 6 and code.count('"cpu", reports_dir="reports"') == 2
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(code.replace('"cpu", reports_dir="reports"', f'"tiny", reports_dir="{root / "reports"}"'), {})
    text = out.getvalue()
    print(text)
    assert "GNS_p" in text and "tgv2d" in text


def _chromium():
    from browser import find_chromium

    exe = find_chromium()
    if exe is None:
        pytest.skip("no chromium on this machine (.ci/run installs Debian's package); the report was not opened")
    return exe


def _table_column(b, table_id, col):
    return b.evaluate(
        f"Array.from(document.querySelectorAll('#{table_id} tbody tr')).map(r => r.cells[{col}].textContent)"
    )


def _check_page(b, folder, page):
    """No console error or failed load, every image decoded, every link to a file that exists."""
    assert b.errors() == [], b.errors()
    broken = b.evaluate(
        "Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => i.getAttribute('src'))"
    )
    assert broken == []
    assert b.evaluate("document.images.length") > 0
    for src in b.evaluate("Array.from(document.querySelectorAll('video')).map(v => v.getAttribute('src'))"):
        assert (page.parent / src).resolve().is_file(), f"{page.name}: missing video {src}"
    for href in b.evaluate("Array.from(document.querySelectorAll('a[href]')).map(a => a.getAttribute('href'))"):
        if href.startswith("#"):
            assert b.evaluate(f"!!document.getElementById({json.dumps(href[1:])})"), href
        else:
            assert (page.parent / href).resolve().is_file(), f"{page.name}: broken link {href}"


def href_scene(res, href):
    """The scene of the run page runs/<key>.html."""
    key = Path(href).stem
    return next(r["scene"] for r in res["rows"] if r["key"] == key)


# ---- MLflow: the chain's runs read back through the MLflow client ------------------------------
def _mlflow_runs(uri: str) -> tuple:
    """(client, {kind: [run]}) of the tiny experiment at `uri`."""
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name("bench-tiny")
    by_kind = {}
    for run in client.search_runs([experiment.experiment_id], max_results=10_000):
        by_kind.setdefault(run.data.tags["bench.kind"], []).append(run)
    return client, by_kind


def _history(client, run, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in client.get_metric_history(run.info.run_id, key))


def _chain_uri(root: Path) -> str:
    from bench.export_mlflow import default_tracking_uri

    return default_tracking_uri(root / "reports", "tiny")


def test_run_all_mlflow_holds_every_training_tuning_and_test_run_with_the_numbers_of_bench_results(tiny):
    import numpy as np

    from bench import results

    root, stdout = tiny
    (line,) = [line for line in stdout.splitlines() if line.startswith("mlflow: ")]
    # the chain's closing export found every run logged as it finished as it would log it itself
    assert re.search(r"\b0 replaced\b", line), line
    client, runs = _mlflow_runs(_chain_uri(root))
    res = results.load_results("tiny", root / "reports")
    store = RunStore(root / "runs")

    # one run per training: its config as params, its learning curve by training step
    assert len(runs["train"]) == len(res["trainings"])
    trains = {tuple(r.data.params[k] for k in ("scene", "model", "variant", "seed")): r for r in runs["train"]}
    for t in res["trainings"]:
        run = trains[(t["scene"], t["model"], t["variant"], str(t["seed"]))]
        assert _history(client, run, "val_loss") == [(e["step"], e["val_loss"]) for e in t["eval_history"]]
        assert run.data.metrics["steps"] == t["steps"]
        folder = Path(run.data.params["checkpoint"]).parent
        config = json.loads((folder / "config.json").read_text())
        assert float(run.data.params["lr_start"]) == config["lr_start"]
        assert json.loads(run.data.params["pushforward_steps"]) == config["pushforward_steps"]
        logged = [json.loads(x) for x in (folder / "train_log.jsonl").read_text().splitlines()]
        assert _history(client, run, "loss") == sorted({e["step"]: e["loss"] for e in logged if "loss" in e}.items())

    # one run per test row and seed: its params, table values and per-step curves are bench.results'
    cells, steps = results.summary(res), results.load(res)
    tests = {(r.data.tags["bench.run_key"], r.data.params["label"]): r for r in runs["test"]}
    assert len(tests) == len(runs["test"]) == len(cells[["key", "label"]].drop_duplicates())
    pages = 0
    for (key, label), run in tests.items():
        mine = cells[(cells.key == key) & (cells.label == label)]
        first, p = mine.iloc[0], run.data.params
        assert [p[k] for k in ("scene", "model", "variant", "split")] == [
            first[k] for k in ("scene", "model", "variant", "split")
        ]
        assert (int(p["seed"]), int(p["loops"]), float(p["alpha"]), float(p["beta"])) == (
            first["seed"],
            first["loops"],
            first["alpha"],
            first["beta"],
        )
        for c in mine.itertuples():
            assert run.data.metrics[c.metric] == c.mean
        assert run.data.tags["diverged"] == ("true" if first["n_diverged"] > 0 else "false")
        assert (
            run.data.tags["bench.version"]
            == json.loads((store.folder(key) / "record.json").read_text())["env"]["bench"]
        )
        series = steps[(steps.key == key) & (steps.label == label) & np.isfinite(steps.value)]
        assert len(series) > 0
        for (k, m), s in series.groupby(["trajectory", "metric"]):
            assert _history(client, run, f"traj{k}/{m}") == list(zip(s.step, s.value))
        for m, s in series.groupby("metric"):
            mean = s.groupby("step").value.mean()
            got = _history(client, run, f"curve/{m}")
            assert [x for x, _ in got] == list(mean.index) and [v for _, v in got] == pytest.approx(
                list(mean), rel=1e-12
            )
        page = root / "reports" / "tiny" / "runs" / f"{key}.html"
        if page.is_file():
            pages += 1
            listed = {f.path for f in client.list_artifacts(run.info.run_id, "run_page")}
            assert f"run_page/{key}.html" in listed
            figures = {f.path for f in client.list_artifacts(run.info.run_id, f"run_page/{key}")}
            assert figures == {f"run_page/{key}/{f.name}" for f in (page.parent / key).iterdir()}
    assert pages > 0

    # one run per tuning evaluation (every validation-split run of the store), with the trace's numbers
    valid = {r.key for r in store.records() if r.kind == "evaluate" and r.config["split"] == "valid"}
    assert sorted(r.data.tags["bench.run_key"] for r in runs["tune"]) == sorted(valid)
    at = {
        tuple(r.data.params[k] for k in ("scene", "model", "variant"))
        + tuple(float(r.data.params[k]) for k in ("loops", "alpha", "beta")): r
        for r in runs["tune"]
    }
    for chain in res["tuning"]:
        for e in chain["trace"]:
            relax = e["relax"]
            run = at[(chain["scene"], chain["model"], chain["variant"], relax["loops"], relax["alpha"], relax["beta"])]
            assert e["step"] in run.data.tags["bench.tuning_steps"].split(", ")
            for m in ("mse", "sinkhorn", "ekin", "score"):
                assert run.data.metrics.get(m) == e[m]  # None where results.json has no finite value


def test_export_mlflow_twice_adds_no_run_and_a_new_store_gets_the_same_runs(tiny, tmp_path):
    root, _ = tiny
    uri = _chain_uri(root)

    def ids(uri):
        _, runs = _mlflow_runs(uri)
        return {r.data.tags["bench.export_id"]: r for kind in runs.values() for r in kind}

    before = ids(uri)
    out = run_bench(["export", "mlflow", "--preset", "tiny", "--reports", str(root / "reports")])
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"{uri}: experiment bench-tiny:" in out.stdout and "(0 created, 0 replaced," in out.stdout, out.stdout
    after = ids(uri)
    assert {k: r.info.run_id for k, r in after.items()} == {k: r.info.run_id for k, r in before.items()}
    # a full export into a new store logs what the chain logged run by run: the same params and metrics
    fresh = f"sqlite:///{tmp_path / 'fresh' / 'mlflow.db'}"
    out = run_bench(
        ["export", "mlflow", "--preset", "tiny", "--reports", str(root / "reports"), "--tracking-uri", fresh]
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"({len(before)} created, 0 replaced, 0 updated, 0 unchanged)" in out.stdout, out.stdout
    digest = "bench.export_digest"
    assert {k: r.data.tags[digest] for k, r in ids(fresh).items()} == {k: r.data.tags[digest] for k, r in after.items()}


def test_html_report_in_a_real_browser(tiny, tmp_path):
    """The tiny chain's reports/tiny/index.html in headless Chromium: the tables with their row
    counts, links that resolve, images that load, a table sorted by a click, a run page reached by
    its link; screenshots of both pages (BENCH_SCREENSHOTS=DIR keeps them)."""
    from browser import Browser

    root, _ = tiny
    reports = root / "reports" / "tiny"
    res = json.loads((reports / "results.json").read_text())
    index = reports / "index.html"
    shots = Path(os.environ.get("BENCH_SCREENSHOTS", tmp_path))
    with Browser(_chromium()) as b:
        b.open(index.as_uri())
        _check_page(b, reports, index)
        counts = b.evaluate(
            "Object.fromEntries(Array.from(document.querySelectorAll('table.sortable')).map(t => [t.id, "
            "t.tBodies[0].rows.length]))"
        )
        expected = {
            "training": len(res["trainings"]),
            "table1": len([r for r in res["rows"] if r["model"] == "gns"]),
            "table3": len(res["tuning"]),
            "table4": len({(t["scene"], t["model"]) for t in res["timing"]}),
            "paper_vs_ours": len(read_csv(reports / "paper_vs_ours.csv")) - 1,
        }
        assert {k: counts.get(k) for k in expected} == expected and expected["paper_vs_ours"] > 0
        # a click on "MSE_n" sorts Table 1 by its numbers, a second click the other way
        before = _table_column(b, "table1", 3)
        b.evaluate("document.querySelector('#table1 thead th:nth-child(4)').click()")
        asc = [float(v.split()[0]) for v in _table_column(b, "table1", 3)]
        assert asc == sorted(asc) and sorted(asc) == sorted(float(v.split()[0]) for v in before)
        b.evaluate("document.querySelector('#table1 thead th:nth-child(4)').click()")
        desc = [float(v.split()[0]) for v in _table_column(b, "table1", 3)]
        assert desc == sorted(asc, reverse=True)
        b.screenshot(shots / "report_index.png")
        # follow the link of a relaxed row to its run page
        href = b.evaluate(
            "Array.from(document.querySelectorAll('#table1 tbody a')).find(a => "
            "a.textContent.endsWith('_p')).getAttribute('href')"
        )
        b.events.clear()
        b.evaluate(f"document.querySelector('#table1 a[href=\"{href}\"]').click()")
        b.wait_for("Page.loadEventFired")
        assert b.evaluate("location.href") == (reports / href).resolve().as_uri()
        _check_page(b, reports, reports / href)
        assert b.evaluate("document.querySelector('h1').textContent").endswith("_p")
        assert b.evaluate("document.querySelectorAll('#metrics tbody tr').length") >= 6
        # the relaxed run's animation (truth | unrelaxed | relaxed) plays: the browser reads its
        # duration, one frame per rollout step at 10 fps (the tiny horizon is under 40 steps)
        duration = b.evaluate("""new Promise(done => { const v = document.querySelector('video');
            if (!v) return done(null); if (v.readyState >= 1) return done(v.duration);
            v.onloadedmetadata = () => done(v.duration); v.onerror = () => done(-1);
            setTimeout(() => done(-2), 10000); })""")
        assert duration is not None and math.isclose(
            duration, res["n_steps"][href_scene(res, href)] / 10.0, rel_tol=0.06
        ), duration
        b.screenshot(shots / "report_run.png")
    assert (shots / "report_index.png").stat().st_size > 10_000


def test_the_browser_check_sees_a_missing_image(tiny, tmp_path):
    """The checks above can fail: a report with one figure removed gives a failed load."""
    import shutil

    from browser import Browser

    root, _ = tiny
    copy = tmp_path / "tiny"
    shutil.copytree(root / "reports" / "tiny", copy)
    (copy / "figures" / "learning_curves.png").unlink()
    with Browser(_chromium()) as b:
        b.open((copy / "index.html").as_uri())
        assert any("load failed" in e for e in b.errors())
        broken = b.evaluate(
            "Array.from(document.images).filter(i => !i.complete || i.naturalWidth === 0).map(i => "
            "i.getAttribute('src'))"
        )
        assert broken == ["figures/learning_curves.png"]


def test_pretrained_lagrangebench_models_replace_their_trainings(tiny, tmp_path):
    """`--pretrained DIR`: the LagrangeBench GNS of tgv2d among the fixtures is imported instead
    of trained, and the chain tunes, evaluates and tabulates it; the other fixtures (a SEGNN, an
    ldc2d GNS) belong to pairs this run does not have and are left alone."""
    root, _ = tiny
    pre = Path(__file__).parent / "data" / "lagrangebench"
    where = [
        "--preset",
        "tiny",
        "--scenes",
        "tgv2d",
        "--data-dir",
        str(root / "datasets"),
        "--runs-dir",
        str(tmp_path / "runs"),
    ]
    planned = run_bench(["plan", *where, "--pretrained", str(pre)])
    assert planned.returncode == 0, planned.stderr[-2000:]
    assert "import tgv2d GNS baseline from" in planned.stdout and "train tgv2d" not in planned.stdout
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    out = run_bench(
        [
            "run",
            "all",
            *where,
            "--reports",
            str(tmp_path / "reports"),
            "--pretrained",
            str(pre),
            "--no-animations",
            "--mlflow",
            uri,
        ]
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    kinds = [r.kind for r in RunStore(tmp_path / "runs").records()]
    assert kinds.count("import") == 1 and "train" not in kinds
    res = json.loads((tmp_path / "reports" / "tiny" / "results.json").read_text())
    (t,) = res["trainings"]
    assert t["architecture"] == "GNS-2-16 (LagrangeBench)" and t["imported_from"].endswith("best")
    assert t["steps"] == 20  # the step LagrangeBench saved
    rows = {r["label"]: r for r in res["rows"]}
    assert {"GNS", "GNS_p"} <= set(rows) and all(r["status"] == "done" for r in rows.values())
    assert not res["failures"]
    (imported,) = _mlflow_runs(uri)[1]["train"]  # the import is the training of its MLflow run
    assert imported.data.params["imported_from"] == t["imported_from"] and imported.data.metrics["steps"] == 20
