"""A run of `bench run all` as tidy data (pandas), for notebooks and for the tables.

    from bench import results
    per_step = results.load("cpu")        # one row per (run, trajectory, metric, step)
    cells = results.summary("cpu")        # one row per (table row, seed, metric): mean, quantiles, divergence

`source` is a preset name (read from REPORTS/<preset>/results.json), a reports folder of one
preset, or a results.json file. The per-step frame reads each evaluated run's metrics.csv from the
run store that produced the results (recorded in results.json; `runs_dir` overrides it).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench.metrics.aggregate import first_diverged_step, metrics_csv_steps, trajectory_diverged_step

# the metrics of the paper's Tables 1-2 and of the extended table, in table order
METRICS = ("mse", "sinkhorn", "ekin", "mse_fluid", "rho_mae", "dirichlet", "chamfer")
ROW_COLUMNS = ["scene", "model", "variant", "label", "relax_kind", "loops", "alpha", "beta", "split", "seed", "key"]
SUMMARY_COLUMNS = [
    *ROW_COLUMNS,
    "n_steps",
    "status",
    "metric",
    "mean",
    "std",
    "q25",
    "q75",
    "n",
    "n_diverged",
    "n_trajectories",
    "first_diverged",
]
LONG_COLUMNS = [*ROW_COLUMNS, "trajectory", "metric", "step", "frame", "value", "diverged_step"]


class ResultsError(ValueError):
    """A results.json or run store that cannot be read; the message names the file and the fix."""


def results_file(source: str | Path = "cpu", reports_dir: str | Path = "reports") -> Path:
    """The results.json of a preset name, a reports folder or the file itself."""
    from bench.scenes import PRESETS

    p = Path(source)
    if str(source) in PRESETS:
        return Path(reports_dir) / str(source) / "results.json"
    if p.suffix == ".json":
        return p
    if p.is_dir():
        return p / "results.json"
    return Path(reports_dir) / str(source) / "results.json"


def load_results(source: str | Path = "cpu", reports_dir: str | Path = "reports") -> dict[str, Any]:
    """results.json as a dict; a missing or corrupt file is a ResultsError naming it."""
    f = results_file(source, reports_dir)
    preset = f.parent.name
    if not f.is_file():
        raise ResultsError(f"{f}: no results; run `bench run all --preset {preset}` first")
    try:
        results = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsError(
            f"{f}: not valid JSON ({e}); rerun `bench run all --preset {preset}` "
            "(finished runs are kept, only the tables are rewritten)"
        ) from None
    missing = (
        [k for k in ("preset", "rows", "models", "scenes") if k not in results]
        if isinstance(results, dict)
        else ["a JSON object"]
    )
    if missing:
        raise ResultsError(
            f"{f}: not a results file of `bench run all` (no {', '.join(missing)}); "
            f"rerun `bench run all --preset {preset}`"
        )
    return results


def write_results(results: dict[str, Any], path: str | Path) -> Path:
    """results.json, atomically (a temporary sibling, then a rename): a reader never sees half a file.
    NaN and inf are written as null, so the file stays strict JSON."""
    from bench.atomic import atomic_file
    from bench.evaluate import finite_or_none

    path = Path(path)
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(finite_or_none(results), indent=2, default=str, allow_nan=False) + "\n")
    return path


def _as_results(source, reports_dir) -> dict[str, Any]:
    return source if isinstance(source, dict) else load_results(source, reports_dir)


def replicate_runs(row: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs of one table row, one per training seed (seed 0 first): the row itself with each
    replicate's seed, key, status and summary. A row of a one-seed chain is its own one run."""
    reps = row.get("replicates")
    if not reps:
        return [{**row, "seed": row.get("seed", 0)}]
    return [{**row, **{k: rep.get(k) for k in ("seed", "key", "status", "summary")}} for rep in reps]


def _row_fields(r: dict[str, Any]) -> dict[str, Any]:
    relax = r.get("relax") or {}
    return {
        "scene": r["scene"],
        "model": r["model"],
        "variant": r["variant"],
        "label": r["label"],
        "relax_kind": r.get("relax_kind"),
        "loops": relax.get("loops", 0),
        "alpha": relax.get("alpha", 0.0),
        "beta": relax.get("beta", 0.0),
        "split": (r.get("summary") or {}).get("split", "test"),
        "seed": r.get("seed", 0),
        "key": r.get("key"),
    }


def _nan(v) -> float:
    return float("nan") if v is None else float(v)


def summary(source: str | Path | dict = "cpu", reports_dir: str | Path = "reports") -> pd.DataFrame:
    """One row per (table row, training seed, metric) of the test evaluations: the mean over trajectories of the
    time means over the horizon, std, 0.25/0.75 quantiles, n trajectories with a value, and the
    divergence (n_diverged of n_trajectories, first_diverged: the earliest diverged step). A run
    that did not finish gives one row per metric with status != "done" and NaN values."""
    results = _as_results(source, reports_dir)
    n_steps = results.get("n_steps", {})
    records = []
    for r in (run for row in results["rows"] for run in replicate_runs(row)):
        base = _row_fields(r)
        s = r.get("summary") if r.get("status") == "done" else None
        base["n_steps"] = (s or {}).get("n_steps", n_steps.get(r["scene"]))
        base["status"] = r.get("status", "missing")
        metrics = (s or {}).get("metrics", {})
        div = metrics.get("diverged", {})
        names = [m for m in METRICS if m in metrics] + sorted(set(metrics) - set(METRICS) - {"diverged"})
        for m in names or METRICS[:3]:
            v = metrics.get(m, {})
            records.append(
                {
                    **base,
                    "metric": m,
                    "mean": _nan(v.get("mean")),
                    "std": _nan(v.get("std")),
                    "q25": _nan(v.get("q25")),
                    "q75": _nan(v.get("q75")),
                    "n": v.get("n", 0),
                    "n_diverged": div.get("count", 0) if s else np.nan,
                    "n_trajectories": div.get("n_trajectories", np.nan) if s else np.nan,
                    "first_diverged": _nan(first_diverged_step(div)),
                }
            )
    frame = pd.DataFrame.from_records(records, columns=SUMMARY_COLUMNS)
    for c in ("n_diverged", "n_trajectories", "first_diverged", "n_steps"):
        frame[c] = frame[c].astype("float64").astype("Int64")  # integers with <NA> where unknown
    return frame


def runs_folder(results: dict[str, Any], runs_dir: str | Path | None) -> Path:
    if runs_dir is not None:
        return Path(runs_dir)
    if results.get("runs_dir"):
        return Path(results["runs_dir"])
    return Path("runs")


def load(
    source: str | Path | dict = "cpu",
    reports_dir: str | Path = "reports",
    runs_dir: str | Path | None = None,
    metrics: tuple[str, ...] | None = None,
) -> pd.DataFrame:
    """Every per-step value of the test evaluations in long form: the row's scene, model, variant,
    label, relaxation (loops, alpha, beta) and split, then trajectory, metric, step (the rollout
    step, 1-based), frame (its dataset frame), value and the trajectory's diverged_step (its first
    diverged rollout step, <NA> for a rollout that held). A diverged
    trajectory's series ends at its divergence. Runs that did not finish are left out; a finished
    run whose folder is missing from the store is a ResultsError."""
    results = _as_results(source, reports_dir)
    root = runs_folder(results, runs_dir) / "store"
    frames = []
    for r in (run for row in results["rows"] for run in replicate_runs(row)):
        if r.get("status") != "done" or not r.get("key"):
            continue
        f = root / r["key"] / "metrics.csv"
        if not f.is_file():
            raise ResultsError(
                f"{f}: missing; the run store of these results is elsewhere (pass runs_dir=) "
                "or was removed (rerun `bench run all`)"
            )
        df = pd.read_csv(f, dtype={"trajectory": "int64", "metric": "string", "step": "int64", "value": "float64"})
        df["step"] += metrics_csv_steps(df.columns)
        df["frame"] = df["frame"].astype("Int64") if "frame" in df.columns else pd.array([pd.NA] * len(df), "Int64")
        if metrics is not None:
            df = df[df["metric"].isin(metrics)]
        for k, v in _row_fields(r).items():
            df[k] = v
        entries = (r.get("summary") or {}).get("trajectories", [])
        diverged = {t["trajectory"]: trajectory_diverged_step(t) for t in entries}
        df["diverged_step"] = pd.array([diverged.get(k) for k in df["trajectory"]], dtype="Int64")
        frames.append(df)
    if not frames:
        return pd.DataFrame(columns=LONG_COLUMNS)
    return pd.concat(frames, ignore_index=True)[LONG_COLUMNS]


def per_step(frame: pd.DataFrame, quantiles: tuple[float, float] = (0.25, 0.75)) -> pd.DataFrame:
    """Per (row, metric, step): mean and quantiles over the trajectories that reached the step,
    and how many did (the per-step curves of the figures)."""
    keys = [c for c in ROW_COLUMNS if c in frame.columns] + ["metric", "step"]
    g = frame.groupby(keys, dropna=False)["value"]
    out = g.agg(mean="mean", count="count")
    for q in quantiles:
        out[f"q{round(100 * q):02d}"] = g.quantile(q)
    return out.reset_index()
