"""Figures from results.json and the run store, into reports/<preset>/figures/:

- curves_<scene>_<model>.png: per-step MSE, Sinkhorn, E_kin error, rho-MAE with the 0.25/0.75
  quantile band over the test trajectories, one line per table row (the paper's appendix G);
- tuning_<scene>_<model>_<variant>.png: the tuning trace (score per candidate, per step);
- error_vs_time_<scene>.png: every tuning configuration, time per step against the score, the
  Pareto front drawn;
- velocity_<scene>_<model>.png: velocity-magnitude histograms at the last step (Fig. 4);
- density_<scene>_<model>.png: density snapshots of the first test trajectory, last step (Fig. 1/5);
- learning_curves.png: validation MSE over the trainer's validation rollouts against training
  wall time and steps, one line per training, one panel per scene.
"""

from __future__ import annotations

import csv
import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from bench.harness.store import RunStore
from bench.metrics.aggregate import metrics_csv_steps, per_step_curves
from bench.metrics.rollout_metrics import TrajectoryMetrics
from bench.models.registry import model_label, model_slug
from bench.reports.tables import SCENE_LABEL, pareto_front

CURVE_METRICS = (("mse", "MSE"), ("sinkhorn", "Sinkhorn"), ("ekin", "E_kin sq. error"), ("rho_mae", "ρ-MAE"))


def load_trajectory_metrics(folder: Path) -> list[TrajectoryMetrics]:
    """A metrics.csv as TrajectoryMetrics, whose series hold 0-based indices into the steps."""
    series: dict[int, dict[str, tuple[list, list]]] = {}
    with open(folder / "metrics.csv") as f:
        reader = csv.DictReader(f)
        to_index = metrics_csv_steps(reader.fieldnames or []) - 1
        for row in reader:
            k = int(row["trajectory"])
            s, v = series.setdefault(k, {}).setdefault(row["metric"], ([], []))
            s.append(int(row["step"]) + to_index)
            v.append(float(row["value"]))
    return [
        TrajectoryMetrics({m: (np.asarray(s), np.asarray(v)) for m, (s, v) in series[k].items()})
        for k in sorted(series)
    ]


def _save(fig, path: Path, tight: bool = True) -> Path:
    """Write the figure; `tight`: lay it out first (a whole extra draw: a figure drawn many times
    per report with a fixed layout of its own passes False)."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _legend(ax, **kwargs) -> None:
    """A legend only where something labelled was drawn (matplotlib warns on an empty one)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _done_rows_by_scene_model(results: dict[str, Any]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    by: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in results["rows"]:
        if r["status"] == "done":
            by.setdefault((r["scene"], r["model"]), []).append(r)
    return by


def seed_keys(row: dict[str, Any]) -> list[str]:
    """The run keys of a row's finished replicate seeds (the row's own key without replicates)."""
    reps = [x["key"] for x in row.get("replicates") or [] if x.get("status") == "done" and x.get("key")]
    return reps or [row["key"]]


def seed_band(curves_by_seed: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """{step, mean, low, high}: the mean over seeds of each seed's per-step mean over its test
    trajectories, and the lowest and highest seed's, on the steps every seed has."""
    steps = curves_by_seed[0]["step"]
    for c in curves_by_seed[1:]:
        steps = np.intersect1d(steps, c["step"])
    means = np.stack([c["mean"][np.searchsorted(c["step"], steps)] for c in curves_by_seed])
    return {"step": steps, "mean": means.mean(axis=0), "low": means.min(axis=0), "high": means.max(axis=0)}


def curves(results: dict[str, Any], store: RunStore, folder: Path) -> list[Path]:
    """Per-step test curves, one figure per (scene, model), a line per row. One seed: the mean
    over the test trajectories and their 0.25-0.75 quantiles; several: the mean over seeds and
    the range of the seeds' means (the spread a reader can trust between two lines)."""
    plt = _plt()
    out = []
    for (scene, model), rows in _done_rows_by_scene_model(results).items():
        fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(4 * len(CURVE_METRICS), 3.2))
        n_seeds = max(len(seed_keys(r)) for r in rows)
        for r in rows:
            by_seed = [load_trajectory_metrics(store.folder(k)) for k in seed_keys(r)]
            for ax, (metric, title) in zip(axes, CURVE_METRICS):
                per_seed = [per_step_curves(trajs, metric) for trajs in by_seed]
                if any(not len(c["step"]) for c in per_seed):
                    continue
                if len(per_seed) > 1:
                    b = seed_band(per_seed)
                    x, mean, low, high = b["step"] + 1, b["mean"], b["low"], b["high"]
                else:
                    c = per_seed[0]
                    x, mean, low, high = c["step"] + 1, c["mean"], c["q25"], c["q75"]
                (line,) = ax.plot(x, mean, label=r["label"])
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
                ax.set_yscale("log")
                ax.set_title(title, fontsize=9)
                ax.set_xlabel("rollout step")
        _legend(axes[0], fontsize=7)
        what = (
            f"mean over {n_seeds} training seeds, band: their lowest to highest"
            if n_seeds > 1
            else "mean and 0.25-0.75 quantiles"
        )
        fig.suptitle(f"{SCENE_LABEL[scene]} {model_label(model)} (test; {what})", fontsize=10)
        out.append(_save(fig, folder / f"curves_{scene}_{model_slug(model)}.png"))
    return out


def tuning_traces(results: dict[str, Any], folder: Path) -> list[Path]:
    plt = _plt()
    out = []
    for t in results["tuning"]:
        trace = [e for e in t["trace"] if e.get("score") is not None and math.isfinite(e["score"])]
        if not trace:
            continue
        fig, ax = plt.subplots(figsize=(6, 3.2))
        steps = list(dict.fromkeys(e["step"] for e in t["trace"]))
        x = 0
        for step in steps:
            es = [e for e in t["trace"] if e["step"] == step]
            xs = list(range(x, x + len(es)))
            ys = [e["score"] if e.get("score") is not None and math.isfinite(e["score"]) else np.nan for e in es]
            ax.plot(xs, ys, "o-", label=step)
            for xi, e in zip(xs, es):
                r = e["relax"]
                ax.annotate(
                    "none"
                    if not r["loops"]
                    else f"{r['loops']}/{r['alpha']:g}" + (f"/{r['beta']:g}" if r["beta"] else ""),
                    (xi, ys[xs.index(xi)]),
                    fontsize=6,
                    rotation=45,
                )
            x += len(es)
        ax.set_ylabel("log10 geo-mean(MSE, Sinkhorn, E_kin)")
        ax.set_xticks([])
        _legend(ax, fontsize=7)
        ax.set_title(
            f"tuning {SCENE_LABEL[t['scene']]} {model_label(t['model'])} {t['variant']} (labels loops/α/β)", fontsize=9
        )
        out.append(_save(fig, folder / f"tuning_{t['scene']}_{model_slug(t['model'])}_{t['variant']}.png"))
    return out


def error_vs_time(results: dict[str, Any], folder: Path) -> list[Path]:
    plt = _plt()
    out = []
    scenes = sorted({t["scene"] for t in results["tuning"]})
    for scene in scenes:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for t in [t for t in results["tuning"] if t["scene"] == scene]:
            pts = [
                (e["step_s"] * 1e3, 10 ** e["score"])
                for e in t["trace"]
                if e.get("step_s") and e.get("score") is not None and math.isfinite(e["score"])
            ]
            if not pts:
                continue
            xs, ys = zip(*pts)
            sc = ax.scatter(xs, ys, s=14, label=f"{model_label(t['model'])} {t['variant']}")
            front = sorted((pts[i] for i in pareto_front(pts)))
            ax.plot(*zip(*front), "-", color=sc.get_facecolor()[0], lw=1)
        if not ax.get_legend_handles_labels()[0]:  # no timed, scored tuning point for this scene
            plt.close(fig)
            continue
        ax.set_xlabel("ms per rollout step")
        ax.set_ylabel("geo-mean(MSE, Sinkhorn, E_kin)")
        ax.set_yscale("log")
        _legend(ax, fontsize=7)
        ax.set_title(f"{SCENE_LABEL[scene]}: error against run time (validation)", fontsize=9)
        out.append(_save(fig, folder / f"error_vs_time_{scene}.png"))
    return out


def _test_positions(store: RunStore, key: str) -> np.ndarray | None:
    f = store.folder(key) / "rollout.npz"
    return np.load(f)["positions"] if f.is_file() else None


def velocity_and_density(results: dict[str, Any], store: RunStore, folder: Path) -> list[Path]:
    from bench.data.metadata import load_metadata
    from bench.evaluate import split_chunks
    from bench.render import render_density

    plt = _plt()
    out = []
    for (scene, model), rows in _done_rows_by_scene_model(results).items():
        ds = rows[0].get("dataset")
        if not ds:
            continue
        meta = load_metadata(ds)
        n_steps = rows[0]["summary"]["n_steps"]
        (traj, _), *_ = split_chunks(ds, "test", 6, n_steps, 1)
        frame_time = float(meta["dt"]) * float(meta["write_every"])
        truth_last = traj[:, -1] - traj[:, -2]
        fig, ax = plt.subplots(figsize=(5, 3.2))
        speed = np.linalg.norm(truth_last, axis=-1) / frame_time
        bins = np.linspace(0, max(speed.max() * 1.5, 1e-9), 40)
        ax.hist(speed, bins=bins, histtype="step", color="k", label="ground truth")
        frames, titles = [traj[:, -1]], ["ground truth"]
        for r in rows:
            pos = _test_positions(store, r["key"])
            if pos is None or not np.isfinite(pos[0, -2:]).all():
                continue
            v = np.linalg.norm(pos[0, -1] - pos[0, -2], axis=-1) / frame_time
            ax.hist(np.clip(v, 0, bins[-1]), bins=bins, histtype="step", label=r["label"])
            frames.append(pos[0, -1])
            titles.append(r["label"])
        ax.set_xlabel("|u| at the last step")
        ax.set_ylabel("particles")
        _legend(ax, fontsize=7)
        ax.set_title(f"{SCENE_LABEL[scene]} {model_label(model)}: velocity magnitudes, step {n_steps}", fontsize=9)
        out.append(_save(fig, folder / f"velocity_{scene}_{model_slug(model)}.png"))
        out.append(
            render_density(
                frames,
                titles,
                meta,
                folder / f"density_{scene}_{model_slug(model)}.png",
                suptitle=f"{SCENE_LABEL[scene]} {model_label(model)}, test trajectory 0, step {n_steps}",
            )
        )
    return out


def learning_curves(results: dict[str, Any], folder: Path) -> list[Path]:
    """Validation MSE_k (k = the trainer's validation rollout length) against wall time, per scene."""
    trainings = [t for t in results.get("trainings", []) if any(isinstance(e, dict) for e in t.get("eval_history", []))]
    if not trainings:
        return []
    plt = _plt()
    scenes = list(dict.fromkeys(t["scene"] for t in trainings))
    cols = min(4, len(scenes))
    rows = math.ceil(len(scenes) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax, scene in zip(axes.flat, scenes):
        for t in [t for t in trainings if t["scene"] == scene]:
            es = [
                e
                for e in t["eval_history"]
                if isinstance(e, dict) and e.get("val_loss") is not None and math.isfinite(e["val_loss"])
            ]
            if not es:
                continue
            alive = (
                ""
                if t.get("valid_diverged") is None
                else (
                    f", {t['valid_trajectories'] - t['valid_diverged']}/{t['valid_trajectories']} hold "
                    f"{t['valid_horizon']}"
                )
            )
            ax.plot(
                [e["wall_s"] for e in es],
                [e["val_loss"] for e in es],
                "o-",
                ms=3,
                label=f"{t['architecture']}{'_g' if t['variant'] == 'g' else ''} "
                f"({t.get('steps') or es[-1]['step']} steps{alive})",
            )
        ax.set_yscale("log")
        ax.set_xlabel("training wall time [s]", fontsize=8)
        ax.set_title(SCENE_LABEL[scene], fontsize=9)
        _legend(ax, fontsize=6)
    for ax in list(axes.flat)[len(scenes) :]:
        ax.axis("off")
    k = trainings[0].get("eval_rollout_steps", 20)
    axes[0][0].set_ylabel(f"validation MSE_{k}", fontsize=8)
    title = (
        f"Learning curves, preset `{results['preset']}`: validation MSE over {k}-step rollouts; the legend "
        "gives the steps and how many validation rollouts hold the test horizon"
    )
    # wrapped to the figure's width (about 45 characters of this size per 3.6-inch panel)
    fig.suptitle(textwrap.fill(title, width=45 * cols), fontsize=9)
    return [_save(fig, folder / "learning_curves.png")]


def write_all_plots(results: dict[str, Any], store: RunStore, folder: str | Path) -> list[Path]:
    folder = Path(folder) / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    return (
        curves(results, store, folder)
        + tuning_traces(results, folder)
        + error_vs_time(results, folder)
        + velocity_and_density(results, store, folder)
        + learning_curves(results, folder)
    )
