"""The figures of one evaluated run's report page: per-step curves with quantile bands, density
snapshots against the truth, and (where the encoder is available) an animation."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench.harness.store import RunStore
from bench.reports.plots import CURVE_METRICS, _plt, _save, load_trajectory_metrics
from bench.reports.tables import SCENE_LABEL

Assets = Callable[[dict[str, Any], Path], list[tuple[str, str]]]


def run_curves(r: dict[str, Any], store: RunStore, out: Path) -> Path | None:
    from bench.metrics.aggregate import per_step_curves

    f = store.folder(r["key"])
    if not (f / "metrics.csv").is_file():
        return None
    trajs = load_trajectory_metrics(f)
    plt = _plt()
    fig, axes = plt.subplots(1, len(CURVE_METRICS), figsize=(3.4 * len(CURVE_METRICS), 2.8))
    for ax, (metric, title) in zip(axes, CURVE_METRICS):
        c = per_step_curves(trajs, metric)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("rollout step", fontsize=8)
        if not len(c["step"]):
            ax.text(0.5, 0.5, "not measured", ha="center", transform=ax.transAxes, fontsize=8)
            continue
        (line,) = ax.plot(c["step"] + 1, c["mean"], lw=1.2)
        ax.fill_between(c["step"] + 1, c["q25"], c["q75"], color=line.get_color(), alpha=0.25)
        if (c["mean"] > 0).all():
            ax.set_yscale("log")
    fig.suptitle(
        f"{SCENE_LABEL[r['scene']]} {r['label']}: mean and 0.25-0.75 quantiles over the test trajectories", fontsize=9
    )
    # one figure per run page: a fixed layout (room for log tick labels) instead of a tight one
    fig.subplots_adjust(left=0.045, right=0.99, bottom=0.17, top=0.82, wspace=0.3)
    return _save(fig, out, tight=False)


def run_density(r: dict[str, Any], store: RunStore, out: Path) -> Path | None:
    from bench.render import render_density
    from bench.rollout_folder import RolloutFolder, RolloutFolderError

    try:
        folder = RolloutFolder.open(store.folder(r["key"]))
        pred, truth = folder.trajectory(0), folder.truth(0)
    except RolloutFolderError:  # no positions kept, or a folder of an older bench without its truth's address
        return None
    last = len(pred) - 1
    finite = [k for k in range(len(pred)) if np.isfinite(pred[k]).all()]
    last_ok = finite[-1] if finite else 0
    steps = sorted({0, last_ok // 2, last_ok})
    frames = [truth[last]] + [pred[k] for k in steps]
    titles = [f"ground truth, {folder.step_label(0, last)}"] + [
        f"{r['label']}, {folder.step_label(0, k)}" for k in steps
    ]
    return render_density(
        frames, titles, folder.metadata, out, suptitle=f"{SCENE_LABEL[r['scene']]} {r['label']}, test trajectory 0"
    )


ANIMATION_FRAMES = 40  # at most, per animation (every k-th rollout step): a few seconds to draw


def _with_positions(store: RunStore, r: dict[str, Any]) -> bool:
    return r.get("status") == "done" and bool(r.get("key")) and (store.folder(r["key"]) / "rollout.npz").is_file()


def animation_pairs(results: dict[str, Any], store: RunStore) -> dict[str, tuple[str, str]]:
    """relaxed row key -> (unrelaxed key, relaxed key): each relaxed test row beside the unrelaxed
    row of the same scene, model and variant."""
    rows = [r for r in results["rows"] if _with_positions(store, r)]
    plain = {(r["scene"], r["model"], r["variant"]): r["key"] for r in rows if r.get("relax_kind") == "none"}
    return {
        r["key"]: (plain[(r["scene"], r["model"], r["variant"])], r["key"])
        for r in rows
        if r.get("relax_kind") != "none" and (r["scene"], r["model"], r["variant"]) in plain
    }


def run_animation(store: RunStore, keys: tuple[str, ...], out: Path) -> Path | None:
    """truth | each run, <= ANIMATION_FRAMES frames; an existing file is kept (run keys hash the
    runs' configurations, so the same key is the same rollout)."""
    from bench.animate import animate
    from bench.rollout_folder import RolloutFolder, RolloutFolderError

    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        folders = [RolloutFolder.open(store.folder(k)) for k in keys]
        every = max(1, -(-folders[0].n_steps // ANIMATION_FRAMES))
        return animate(folders, 0, out, color="density", fps=10.0, every=every, progress=False).path
    except RolloutFolderError:  # a folder of an older bench without the fields to find its truth
        return None


def run_assets(results: dict[str, Any], store: RunStore, animations: bool = True) -> Assets:
    """(row, run folder) -> [(path relative to the run pages' folder, caption)]."""
    pairs = animation_pairs(results, store) if animations else {}
    label = {r["key"]: r["label"] for r in results["rows"] if r.get("key")}

    def assets(r: dict[str, Any], run_folder: Path) -> list[tuple[str, str]]:
        out = []
        key = r["key"]
        # the animations this run is part of: its own (relaxed) one, or its relaxed partners'
        for relaxed, pair in pairs.items():
            if key not in pair:
                continue
            video = run_animation(store, pair, run_folder.parent / relaxed / "animation.mp4")
            if video is not None:
                out.append(
                    (
                        f"{relaxed}/{video.name}",
                        f"Test trajectory 0: ground truth | {label[pair[0]]} | "
                        f"{label[pair[1]]}, particles coloured by ρ/ρ_ref (0.98-1.02 band marked), walls grey; "
                        f"at most {ANIMATION_FRAMES} frames (every k-th rollout step), 10 frames per second.",
                    )
                )
        p = run_curves(r, store, run_folder / "curves.png")
        if p is not None:
            out.append(
                (
                    f"{key}/curves.png",
                    "Per-step test metrics of this run: MSE, Sinkhorn, E_kin error and ρ-MAE, "
                    "the mean over the test trajectories with the 0.25-0.75 quantile band (a diverged trajectory "
                    "leaves the band at its divergence).",
                )
            )
        p = run_density(r, store, run_folder / "density.png")
        if p is not None:
            out.append(
                (
                    f"{key}/density.png",
                    "ρ/ρ_ref of test trajectory 0: the ground truth at the last step, then "
                    "this run at its first, middle and last finite steps; the grey band on the colour bar is "
                    "0.98-1.02. 3D scenes: the slab |z - z_mid| < dx.",
                )
            )
        return out

    return assets
