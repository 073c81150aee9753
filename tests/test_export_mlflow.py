"""`bench export mlflow` without a chain: how a run already in the experiment is kept, updated or
replaced, and the errors a user meets first. The export of a whole chain, read back through the
MLflow client, is tested on the tiny chain in tests/test_e2e_tiny.py."""

import subprocess
import sys

from bench.cli import main
from bench.export_mlflow import ID_TAG, ExportRun, Tracking, experiment_name


def a_run(**change) -> ExportRun:
    run = ExportRun(
        export_id="test:0123456789abcdef:GNS_p",
        kind="test",
        name="test tgv2d GNS_p s0",
        status="FINISHED",
        start_ms=1_000,
        end_ms=2_000,
        params={"scene": "tgv2d", "alpha": "0.03"},
        metrics=[("mse", 0.5, 0), ("curve/mse", 0.25, 1), ("curve/mse", 0.75, 2)],
        tags={"bench.kind": "test", "diverged": "false"},
    )
    for k, v in change.items():
        setattr(run, k, v)
    return run


def active_runs(uri: str):
    from mlflow import MlflowClient

    client = MlflowClient(uri)
    experiment = client.get_experiment_by_name(experiment_name("tiny"))
    return client, client.search_runs([experiment.experiment_id])


def test_a_run_is_created_once_updated_in_place_and_replaced_when_its_numbers_change(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    assert Tracking(uri, "tiny").log(a_run()) == "created"
    assert Tracking(uri, "tiny").log(a_run()) == "unchanged"  # a new connection finds it by its id tag
    assert Tracking(uri, "tiny").log(a_run(tags={"bench.kind": "test", "diverged": "true"})) == "updated"
    client, runs = active_runs(uri)
    assert len(runs) == 1 and runs[0].data.tags["diverged"] == "true"
    first_id = runs[0].info.run_id

    page = tmp_path / "runs" / "0123456789abcdef.html"
    page.parent.mkdir()
    page.write_text("<html></html>")
    with_page = a_run(tags={"bench.kind": "test", "diverged": "true"}, artifacts=[(page, "run_page")])
    assert Tracking(uri, "tiny").log(with_page) == "updated"
    assert Tracking(uri, "tiny").log(with_page) == "unchanged"
    assert [f.path for f in client.list_artifacts(first_id, "run_page")] == ["run_page/0123456789abcdef.html"]

    # a metric that changed (a failed run that a resumed chain finished) cannot be edited: replaced
    changed = a_run(metrics=[("mse", 0.4, 0)], status="FAILED")
    assert Tracking(uri, "tiny").log(changed) == "replaced"
    client, runs = active_runs(uri)
    assert len(runs) == 1 and runs[0].info.run_id != first_id
    assert runs[0].info.status == "FAILED" and runs[0].data.metrics == {"mse": 0.4}
    assert runs[0].data.tags[ID_TAG] == changed.export_id
    assert [(m.step, m.value) for m in client.get_metric_history(runs[0].info.run_id, "mse")] == [(0, 0.4)]


def test_two_active_runs_of_one_id_are_made_one(tmp_path):
    """Two exports at once may both create a run; the next export keeps the complete one."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking = Tracking(uri, "tiny")
    tracking.log(a_run())
    client = tracking.client
    half = client.create_run(tracking.experiment_id, tags={ID_TAG: a_run().export_id})  # no digest: cut short
    assert len(active_runs(uri)[1]) == 2
    assert Tracking(uri, "tiny").log(a_run()) == "unchanged"
    (kept,) = active_runs(uri)[1]
    assert kept.info.run_id != half.info.run_id


def test_without_mlflow_the_command_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "mlflow", None)  # `import mlflow` raises ImportError
    assert main(["export", "mlflow", "--preset", "tiny", "--reports", str(tmp_path)]) == 1
    assert capsys.readouterr().err.strip() == "bench: error: mlflow is not installed; pip install 'bench[mlflow]'"
    runs = tmp_path / "runs"
    assert (
        main(["run", "all", "--preset", "tiny", "--mlflow", "--runs-dir", str(runs), "--reports", str(tmp_path)]) == 1
    )
    assert "pip install 'bench[mlflow]'" in capsys.readouterr().err
    assert not runs.exists()  # refused before any work


def test_run_all_refuses_a_tracking_uri_mlflow_cannot_use_before_any_work(capsys, tmp_path):
    runs = tmp_path / "runs"
    args = ["run", "all", "--preset", "tiny", "--runs-dir", str(runs), "--reports", str(tmp_path)]
    assert main([*args, "--mlflow", "nosuchscheme://host/x"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("bench: error: MLflow tracking URI nosuchscheme://host/x: ") and len(err.splitlines()) == 1
    assert not runs.exists()


def test_no_results_names_the_file_and_the_command_that_makes_it(capsys, tmp_path):
    assert main(["export", "mlflow", "--preset", "tiny", "--reports", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert str(tmp_path / "tiny" / "results.json") in err and "bench run all --preset tiny" in err
    assert not (tmp_path / "tiny").exists()  # no database made for nothing


def test_mlflow_is_imported_only_when_a_run_is_logged():
    code = "import sys, bench.cli, bench.export_mlflow; bench.cli.build_parser(); print('mlflow' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_new_sqlite_store_keeps_its_artifacts_beside_it(tmp_path):
    tracking = Tracking(f"sqlite:///{tmp_path / 'a' / 'b' / 'mlflow.db'}", "tiny")  # its folder made too
    location = tracking.client.get_experiment(tracking.experiment_id).artifact_location
    assert location == (tmp_path / "a" / "b" / "mlflow_artifacts").as_uri()
