"""`bench export mlflow` and `bench run all --mlflow`: the runs of a `bench run all` in MLflow.

One MLflow experiment per preset (`bench-<preset>`), one MLflow run per stored run of the chain:

  train  a training (or a LagrangeBench import). Params: scene, preset, every TrainConfig field
         that is set, checkpoint (and imported_from). Metrics by training step: loss and steps_per_s (the
         training log), val_loss, valid_held (validation rollouts that held the horizon) and
         valid_horizon_mse (their mean MSE) at each validation; once: steps, best_step,
         best_val_loss, train_wall_s, final_train_loss. Artifacts: config.json, train_log.jsonl.
  tune   an evaluation of the tuning recipe on the validation split: the unrelaxed baseline of
         every training, each step's candidates and their stability probes.
  test   a row of Tables 1-2 on the test split, one per training seed; two rows that share a run
         (the paper's setting equal to the tuned one) are two MLflow runs with their own labels.

An evaluation's params: scene, model, variant, label, loops, alpha, beta, momentum, split, seed,
n_steps, n_trajs, train_key. Its metrics, all from bench.results: per metric of the tables,
`<metric>` (the table value: the mean over trajectories of the time means, at step 0) and
`<metric>_std`; `curve/<metric>` by rollout step (the mean over the trajectories that reached the
step, bench.results.per_step) and `traj<K>/<metric>` (trajectory K's per-step values,
bench.results.load); n_diverged, n_trajectories, first_diverged, score (the tuning score) and
step_s (median time per step). Non-finite values are not logged. Tags: bench.kind, bench.run_key,
bench.version (the code that computed the run), diverged (true|false), bench.tuning_steps (tune:
the recipe's steps that ran it); bench.error for a failed run. Artifacts of a test run: its page of
the HTML report and that page's folder (curves, density snapshots, animation), where they exist.

A run is identified by its tag bench.export_id (kind:run key, plus :label for a test row). An
export creates what the experiment lacks, replaces a run whose params, metrics or status changed
(a failed run that a resumed chain finished), and sets tags and artifacts in place, so exporting
twice adds nothing. mlflow is imported only here, and only when a run is logged.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, Iterable

import numpy as np
import pandas as pd

from bench import results as bench_results
from bench.harness.store import Record, RunStore, canonical_json
from bench.harness.tuning import score
from bench.relax import RelaxParams

NOT_INSTALLED = "mlflow is not installed; pip install 'bench[mlflow]'"
DB_FILE = "mlflow.db"  # the default store: REPORTS/PRESET/mlflow.db, artifacts beside it
ARTIFACTS_FOLDER = "mlflow_artifacts"
ID_TAG, DIGEST_TAG, ARTIFACTS_TAG = "bench.export_id", "bench.export_digest", "bench.artifacts"
KINDS = ("train", "tune", "test")
TRAIN_LOG = "train_log.jsonl"  # bench.train.loop.TRAIN_LOG (not imported: it would load the trainer)
MAX_PARAMS, MAX_METRICS = 100, 1000  # MLflow's limits per log_batch
# MLflow 3's UI opens an experiment of this kind on its runs (model training), not on GenAI traces
EXPERIMENT_KIND = {"mlflow.experimentKind": "custom_model_development"}


class ExportError(ValueError):
    """What keeps an export from running; the message names the input and the fix."""


def require_mlflow() -> ModuleType:
    """The mlflow module, or ExportError with the one line that says how to install it."""
    try:
        import mlflow
    except ImportError:
        raise ExportError(NOT_INSTALLED) from None
    return mlflow


def experiment_name(preset: str) -> str:
    return f"bench-{preset}"


def default_tracking_uri(reports_dir: str | Path, preset: str) -> str:
    """sqlite:///<absolute REPORTS/PRESET/mlflow.db>."""
    return "sqlite:///" + str((Path(reports_dir) / preset / DB_FILE).resolve())


# ---- what one MLflow run holds ------------------------------------------------------------------
@dataclass
class ExportRun:
    """One MLflow run as bench sees it: identity, params, metrics (key, value, step), status; the
    tags and artifacts, which a later export may change in place."""

    export_id: str
    kind: str
    name: str
    status: str  # FINISHED | FAILED
    start_ms: int | None
    end_ms: int | None
    params: dict[str, str]
    metrics: list[tuple[str, float, int]]
    tags: dict[str, str]
    artifacts: list[tuple[Path, str]] = field(default_factory=list)  # (local file, artifact folder)

    def digest(self) -> str:
        """A hash of what cannot change in an MLflow run once logged: params, metrics, status."""
        text = canonical_json([self.status, sorted(self.params.items()), self.metrics])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def artifact_listing(self) -> str:
        return canonical_json(sorted(f"{folder}/{p.name}:{p.stat().st_size}" for p, folder in self.artifacts))


def _param(v: Any) -> str:
    """A param's text: floats as Python writes them (numpy's too), lists and dicts as JSON."""
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (list, dict)):
        return canonical_json(v)
    return str(v)


def _metric(key: str, value: Any, step: int = 0) -> list[tuple[str, float, int]]:
    """[(key, value, step)] for a finite number, [] for None, NaN, inf or <NA>."""
    if value is None or value is pd.NA:
        return []
    v = float(value)
    return [(key, v, int(step))] if math.isfinite(v) else []


def _ms(t: float | None) -> int | None:
    return None if t is None else int(t * 1000)


def _base_tags(kind: str, record: Record) -> dict[str, str]:
    tags = {"bench.kind": kind, "bench.run_key": record.key, "bench.version": str((record.env or {}).get("bench", ""))}
    if record.status != "done" and record.error:
        tags["bench.error"] = record.error.strip().splitlines()[-1][:500]
    return tags


def _status(record: Record) -> str:
    return "FINISHED" if record.status == "done" else "FAILED"


def training_run(record: Record) -> ExportRun:
    """A training (or import) record as an MLflow run, its learning curve from its result (the
    validations the kept checkpoint knows) and from train_log.jsonl beside the checkpoints."""
    c, r = record.config, record.result
    config = r.get("train_config") or c.get("train_config") or {}
    params = {"scene": c.get("scene"), "preset": c.get("preset"), "model": c.get("model"), "variant": c.get("variant")}
    params.update(config)
    params["seed"] = config.get("seed", 0)
    for k in ("checkpoint", "imported_from"):
        if r.get(k):
            params[k] = r[k]
    metrics = []
    for k in ("steps", "best_step", "best_val_loss", "train_wall_s", "final_train_loss"):
        metrics += _metric(k, r.get(k))
    folder = Path(r["checkpoint"]).parent if r.get("checkpoint") else None
    for entry in _train_log(folder / TRAIN_LOG, r.get("steps")) if folder else []:
        for k in ("loss", "steps_per_s"):
            metrics += _metric(k, entry.get(k), entry["step"])
    for e in r.get("eval_history") or []:
        metrics += _metric("val_loss", e.get("val_loss"), e["step"])
        if e.get("diverged_step") is not None:
            metrics += _metric("valid_held", sum(d is None for d in e["diverged_step"]), e["step"])
        if e.get("horizon_mse"):
            metrics += _metric("valid_horizon_mse", sum(e["horizon_mse"]) / len(e["horizon_mse"]), e["step"])
    artifacts = [(folder / f, "training") for f in ("config.json", TRAIN_LOG) if folder and (folder / f).is_file()]
    seed = params["seed"]
    return ExportRun(
        f"train:{record.key}",
        "train",
        f"train {params['scene']} {params['model']} {params['variant']} s{seed}",
        _status(record),
        _ms(record.started),
        _ms(record.finished),
        {k: _param(v) for k, v in params.items() if v is not None},
        metrics,
        _base_tags("train", record),
        artifacts,
    )


def _train_log(path: Path, last_step: int | None) -> list[dict[str, Any]]:
    """The training-loss lines of a train_log.jsonl, one per step (a resumed training logs the steps
    after its checkpoint again: the last line of a step is kept), up to the training's last step."""
    if not path.is_file():
        return []
    by_step: dict[int, dict[str, Any]] = {}
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut short by a kill
        if "loss" in entry and isinstance(entry.get("step"), int):
            by_step[entry["step"]] = entry
    return [by_step[s] for s in sorted(by_step) if last_step is None or s <= last_step]


def evaluation_row(record: Record, label: str | None = None, seed: int = 0) -> dict[str, Any]:
    """A store record of an evaluation as a row of results.json (what bench.results reads)."""
    c = record.config
    relax = c.get("relax") or {}
    return {
        "scene": c["scene"],
        "model": c["model"],
        "variant": c["variant"],
        "label": label if label is not None else RelaxParams(**relax).label(),
        "relax": relax,
        "key": record.key,
        "status": record.status,
        "summary": record.result if record.status == "done" else None,
        "seed": seed,
    }


def evaluation_run(
    kind: str, row: dict[str, Any], record: Record, runs_dir: str | Path, page_folder: Path | None = None
) -> ExportRun:
    """A tune or test run: `row` as results.json holds it (or `evaluation_row`), its numbers from
    bench.results; `page_folder` (REPORTS/PRESET/runs) where the run pages of the report are."""
    one = {"rows": [row], "runs_dir": str(runs_dir)}
    cells = bench_results.summary(one)
    first = cells.iloc[0]
    params: dict[str, Any] = {c: first[c] for c in ("scene", "model", "variant", "label", "loops", "alpha", "beta")}
    params.update(split=first["split"], seed=int(first["seed"]), train_key=record.config.get("train_key"))
    params["momentum"] = (row.get("relax") or {}).get("momentum", True)
    params["n_steps"] = record.config.get("n_steps")
    params["n_trajs"] = record.config.get("n_trajs")
    metrics: list[tuple[str, float, int]] = []
    tags = _base_tags(kind, record)
    if record.status == "done":
        for c in cells.itertuples():
            metrics += _metric(c.metric, c.mean) + _metric(f"{c.metric}_std", c.std)
        for k in ("n_diverged", "n_trajectories", "first_diverged"):
            metrics += _metric(k, first[k])
        metrics += _metric("score", score(record.result.get("metrics", {})))
        metrics += _metric("step_s", (record.result.get("timing") or {}).get("step_s_median"))
        steps = bench_results.load(one)
        for m, step, v in bench_results.per_step(steps)[["metric", "step", "mean"]].itertuples(index=False):
            metrics += _metric(f"curve/{m}", v, step)
        for k, m, step, v in steps[["trajectory", "metric", "step", "value"]].itertuples(index=False):
            metrics += _metric(f"traj{k}/{m}", v, step)
        tags["diverged"] = "true" if (first["n_diverged"] or 0) > 0 else "false"
    artifacts = []
    if page_folder is not None and (page_folder / f"{record.key}.html").is_file():
        artifacts.append((page_folder / f"{record.key}.html", "run_page"))
        figures = page_folder / record.key
        if figures.is_dir():
            artifacts += [(p, f"run_page/{record.key}") for p in sorted(figures.iterdir()) if p.is_file()]
    label, what = params["label"], f"{params['scene']} {params['model']} {params['variant']}"
    return ExportRun(
        f"{kind}:{record.key}" + (f":{label}" if kind == "test" else ""),
        kind,
        f"{kind} {params['scene'] + ' ' + label if kind == 'test' else what + ' ' + label} s{params['seed']}",
        _status(record),
        _ms(record.started),
        _ms(record.finished),
        {k: _param(v) for k, v in params.items() if v is not None},
        metrics,
        tags,
        artifacts,
    )


# ---- the runs of a chain ---------------------------------------------------------------------------
def chain_runs(results: dict[str, Any], store: RunStore, reports_folder: Path | None = None) -> list[ExportRun]:
    """Every training, tuning and test run of `results` (results.json's), from the run store:
    the test rows (each seed), the trainings they evaluate, and the tuning evaluations (each
    chain's trace and every seed-0 training's baseline on the validation split)."""
    page_folder = reports_folder / "runs" if reports_folder is not None else None
    records = {r.key: r for r in store.records() if r.status in ("done", "failed")}
    tests = [
        (row, records[row["key"]])
        for entry in results["rows"]
        for row in bench_results.replicate_runs(entry)
        if row.get("key") in records
    ]
    train_keys = list(dict.fromkeys(rec.config["train_key"] for _, rec in tests))
    trainings = [records[k] for k in train_keys if k in records]
    runs = [training_run(r) for r in trainings]
    runs += _tuning_runs(results, records, trainings, [rec for _, rec in tests], store.root)
    runs += [evaluation_run("test", row, rec, store.root, page_folder) for row, rec in tests]
    return runs


def _seed(training: Record | None) -> int:
    if training is None:
        return 0
    return int((training.result.get("train_config") or training.config.get("train_config") or {}).get("seed", 0))


def _tuning_runs(
    results: dict[str, Any], records: dict[str, Record], trainings: list[Record], tests: list[Record], runs_dir: Path
) -> list[ExportRun]:
    """The validation runs of the tuning recipe: found in the store by training and relaxation,
    with the same horizon, metric stride, metrics version and dataset as the chain's test runs."""
    seed0 = {(t.config["scene"], t.config["model"], t.config["variant"]): t.key for t in trainings if _seed(t) == 0}
    wanted: dict[tuple[str, str], list[str]] = {}
    for key in seed0.values():
        wanted.setdefault((key, canonical_json(RelaxParams().as_dict())), []).append("baseline")
    for chain in results.get("tuning", []):
        key = seed0.get((chain["scene"], chain["model"], chain["variant"]))
        for entry in chain.get("trace", []) if key else []:
            steps = wanted.setdefault((key, canonical_json(entry["relax"])), [])
            if entry["step"] not in steps:
                steps.append(entry["step"])
    same = ("n_steps", "stride", "metrics", "dataset")
    reference = {t.config["train_key"]: {k: t.config.get(k) for k in same} for t in tests}
    found: dict[tuple[str, str], Record] = {}
    for rec in records.values():
        c = rec.config
        if rec.kind != "evaluate" or c.get("split") != "valid":
            continue
        at = (c.get("train_key"), canonical_json(c.get("relax")))
        ref = reference.get(at[0])
        if at in wanted and ref is not None and all(c.get(k) == ref[k] for k in same):
            if at not in found or (rec.finished or 0) > (found[at].finished or 0):
                found[at] = rec  # several matching runs (other validation counts): the latest
    out = []
    for at, rec in found.items():
        run = evaluation_run("tune", evaluation_row(rec, seed=_seed(records.get(at[0]))), rec, runs_dir)
        run.tags["bench.tuning_steps"] = ", ".join(wanted[at])
        out.append(run)
    return out


# ---- MLflow -------------------------------------------------------------------------------------
class Tracking:
    """The preset's experiment at a tracking URI, and the bench runs it already holds."""

    def __init__(self, tracking_uri: str, preset: str):
        mlflow = require_mlflow()
        for name in ("mlflow", "alembic"):  # the store's migrations log at INFO on a new database
            logging.getLogger(name).setLevel(logging.WARNING)
        self.uri = tracking_uri
        artifacts = None
        if tracking_uri.startswith("sqlite:///"):
            db = Path(tracking_uri.removeprefix("sqlite:///"))
            db.parent.mkdir(parents=True, exist_ok=True)
            artifacts = (db.parent / ARTIFACTS_FOLDER).resolve().as_uri()
        self.client = mlflow.MlflowClient(tracking_uri)
        self.name = experiment_name(preset)
        experiment = self.client.get_experiment_by_name(self.name)
        if experiment is None:
            self.experiment_id = self.client.create_experiment(
                self.name, artifact_location=artifacts, tags={"bench.preset": preset, **EXPERIMENT_KIND}
            )
        elif experiment.lifecycle_stage != "active":
            raise ExportError(
                f"{tracking_uri}: the experiment {self.name} is deleted; restore it (`mlflow experiments restore "
                f"--experiment-id {experiment.experiment_id}`) or remove it for good (`mlflow gc`), then export again"
            )
        else:
            self.experiment_id = experiment.experiment_id
            for k, v in EXPERIMENT_KIND.items():
                if k not in experiment.tags:
                    self.client.set_experiment_tag(self.experiment_id, k, v)
        self.existing = self._index()

    def _index(self) -> dict[str, Any]:
        """export id -> the MLflow run; a second active run of one id (two exports at once) is deleted."""
        found: dict[str, Any] = {}
        token = None
        while True:
            page = self.client.search_runs([self.experiment_id], max_results=1000, page_token=token)
            for run in page:
                ident = run.data.tags.get(ID_TAG)
                if ident is None:
                    continue
                kept = found.setdefault(ident, run)
                if kept is run:
                    continue
                if DIGEST_TAG in run.data.tags and DIGEST_TAG not in kept.data.tags:  # keep the complete one
                    found[ident], run = run, kept
                self.client.delete_run(run.info.run_id)
            token = page.token
            if not token:
                return found

    def log(self, run: ExportRun) -> str:
        """created | replaced | updated | unchanged."""
        old = self.existing.get(run.export_id)
        digest = run.digest()
        if old is not None and old.data.tags.get(DIGEST_TAG) == digest:
            return self._update(old, run)
        if old is not None:
            self.client.delete_run(old.info.run_id)
        from mlflow.entities import Metric, Param, RunTag

        created = self.client.create_run(
            self.experiment_id, start_time=run.start_ms, tags={**run.tags, ID_TAG: run.export_id}, run_name=run.name
        )
        run_id = created.info.run_id
        params = [Param(k, v) for k, v in run.params.items()]
        for i in range(0, len(params), MAX_PARAMS):
            self.client.log_batch(run_id, params=params[i : i + MAX_PARAMS])
        t = run.end_ms or run.start_ms or 0
        metrics = [Metric(k, v, t, s) for k, v, s in run.metrics]
        for i in range(0, len(metrics), MAX_METRICS):
            self.client.log_batch(run_id, metrics=metrics[i : i + MAX_METRICS])
        self._log_artifacts(run_id, run)
        # the digest last: a run cut short before it is replaced by the next export
        self.client.log_batch(run_id, tags=[RunTag(DIGEST_TAG, digest)])
        self.client.set_terminated(run_id, run.status, end_time=run.end_ms)
        self.existing[run.export_id] = self.client.get_run(run_id)
        return "created" if old is None else "replaced"

    def _update(self, old, run: ExportRun) -> str:
        tags = old.data.tags
        changed = False
        for k, v in run.tags.items():
            if tags.get(k) != v:
                self.client.set_tag(old.info.run_id, k, v)
                changed = True
        if tags.get(ARTIFACTS_TAG, "[]") != run.artifact_listing():
            self._log_artifacts(old.info.run_id, run)
            changed = True
        return "updated" if changed else "unchanged"

    def _log_artifacts(self, run_id: str, run: ExportRun) -> None:
        for path, folder in run.artifacts:
            self.client.log_artifact(run_id, str(path), folder)
        self.client.set_tag(run_id, ARTIFACTS_TAG, run.artifact_listing())


def connect(tracking_uri: str, preset: str) -> Tracking:
    """The preset's experiment at `tracking_uri`; a URI MLflow cannot use is an ExportError naming it."""
    require_mlflow()
    from mlflow.exceptions import MlflowException

    try:
        return Tracking(tracking_uri, preset)
    except MlflowException as e:
        message = " ".join(str(e.message).split())
        raise ExportError(f"MLflow tracking URI {tracking_uri}: {message[:400]}") from None


@dataclass
class ExportCounts:
    experiment: str
    tracking_uri: str
    kinds: Counter = field(default_factory=Counter)  # train / tune / test
    outcomes: Counter = field(default_factory=Counter)  # created / replaced / updated / unchanged

    def text(self) -> str:
        kinds = ", ".join(f"{self.kinds[k]} {k}" for k in KINDS)
        outcomes = ", ".join(f"{self.outcomes[k]} {k}" for k in ("created", "replaced", "updated", "unchanged"))
        return f"experiment {self.experiment}: {kinds} runs ({outcomes})"


def log_runs(tracking: Tracking, runs: Iterable[ExportRun]) -> ExportCounts:
    counts = ExportCounts(tracking.name, tracking.uri)
    for run in runs:
        counts.kinds[run.kind] += 1
        counts.outcomes[tracking.log(run)] += 1
    return counts


def export(
    source: str | Path | dict[str, Any] = "cpu",
    tracking_uri: str | None = None,
    reports_dir: str | Path = "reports",
    runs_dir: str | Path | None = None,
) -> ExportCounts:
    """Log the trainings, tunings and test runs of a `bench run all` (a preset name, its reports
    folder or results.json, as bench.results reads them) to `tracking_uri` (default: the preset's
    SQLite store, `default_tracking_uri`)."""
    results = source if isinstance(source, dict) else bench_results.load_results(source, reports_dir)
    preset = results["preset"]
    folder = (
        bench_results.results_file(source, reports_dir).parent
        if not isinstance(source, dict)
        else Path(reports_dir) / preset
    )
    runs = Path(runs_dir) if runs_dir is not None else bench_results.runs_folder(results, None)
    if not (runs / "store").is_dir():
        raise ExportError(
            f"{runs / 'store'}: no run store; pass --runs-dir the folder `bench run all --preset {preset}` wrote"
        )
    tracking = connect(tracking_uri or default_tracking_uri(folder.parent, preset), preset)
    return log_runs(tracking, chain_runs(results, RunStore(runs), folder))


class ChainLogger:
    """`bench run all --mlflow`: each training, tuning and test run logged as it finishes (the
    pipeline's `on_run`). What a finishing run cannot know yet (the report's artifacts, the tuning
    steps that ran it, a second table row sharing it) the export at the end of the chain adds. It
    connects when made, so a URI MLflow cannot use stops `bench run all` before any work; a run that
    cannot be logged later is reported in one line and left to that export, and the chain goes on."""

    def __init__(self, tracking_uri: str, preset: str, runs_dir: str | Path, echo: Callable[[str], None] = print):
        self.uri, self.echo = tracking_uri, echo
        self.tracking = connect(tracking_uri, preset)
        self.store = RunStore(runs_dir)
        self.counts: Counter = Counter()

    def __call__(self, task: dict[str, Any], outcome: dict[str, Any]) -> None:
        try:
            run = self.run_of(task)
            if run is not None:
                self.counts[self.tracking.log(run)] += 1
        except Exception as e:  # noqa: BLE001 (logging must never stop the chain; the final export retries)
            self.echo(
                f"[mlflow] run {task.get('key')}: not logged ({' '.join(str(e).split())[:200]}); logged at the end"
            )

    def run_of(self, task: dict[str, Any]) -> ExportRun | None:
        """The MLflow run of a finished task, or None for a task that has none (datasets, timing)."""
        record = self.store.get(task["key"])
        if record is None or record.status not in ("done", "failed"):
            return None
        if record.kind in ("train", "import"):
            return training_run(record)
        purpose = task.get("purpose", "")
        if record.kind != "evaluate" or not purpose.startswith(("tune:", "test:")):
            return None
        seed = _seed(self.store.get(record.config.get("train_key", "")))
        if purpose.startswith("tune:"):
            return evaluation_run("tune", evaluation_row(record, seed=seed), record, self.store.root)
        label = re.sub(r":s\d+$", "", purpose.removeprefix("test:"))
        return evaluation_run("test", evaluation_row(record, label, seed), record, self.store.root)
