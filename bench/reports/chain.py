"""`bench run all`: the chain (bench.harness.pipeline) and then its reports: the tables, the
figures and the HTML report, written from the results the chain returns."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

from bench.harness.pipeline import Pipeline
from bench.harness.spec import load_benchmark_spec
from bench.results import write_results


def write_chain_reports(pipe: Pipeline, results: dict[str, Any], animations: bool = True) -> list[Path]:
    """Tables, figures and the HTML report of `results` (Pipeline.run's) under the pipeline's
    reports folder; the report's time joins the stage times in results.json."""
    from bench.reports.common_window import common_window_ratios
    from bench.reports.html_report import write_report
    from bench.reports.plots import write_all_plots
    from bench.reports.tables import write_all_tables

    t0 = time.perf_counter()
    # what the metrics did before a divergence, beside paper_vs_ours's stability verdicts
    results["common_windows"] = common_window_ratios(results, pipe.runs_dir)
    written = write_all_tables(results, pipe.reports_dir)
    written += write_all_plots(results, pipe.store, pipe.reports_dir)
    written += write_report(
        results, pipe.store, pipe.reports_dir, progress=lambda m: pipe.echo(f"[report] {m}"), animations=animations
    )
    pipe.stage_times["report"] = time.perf_counter() - t0
    results["stage_s"] = dict(pipe.stage_times)
    results["total_s"] = time.perf_counter() - pipe.t_start
    write_results(results, pipe.reports_dir / "results.json")
    results["written"] = [str(p) for p in written]
    return written


def run_all(
    preset: str,
    runs_dir="runs",
    data_dir="datasets",
    reports_dir="reports",
    executor=None,
    scenes: list[str] | None = None,
    spec_path=None,
    echo: Callable[[str], None] = print,
    pretrained=None,
    animations: bool = True,
    on_run: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The whole chain on a preset, then its reports; the results (as results.json holds them, plus
    `written`: the report files). `on_run(task, outcome)` is told of each run as it finishes
    (bench.harness.pipeline.Pipeline)."""
    spec = load_benchmark_spec(preset, spec_path, scenes, pretrained=pretrained)
    pipe = Pipeline(spec, runs_dir, data_dir, reports_dir, executor, echo, on_run)
    results = pipe.run()
    write_chain_reports(pipe, results, animations)
    return results
