"""`bench stability`: the report (reports/PRESET/stability.md, .json and a figure).

Per scene, on the trained baseline of the first tuned model (`tune_models`, GNS in every preset)
in the run store (`bench run all` trains it) and the first test trajectory: the largest stable
alpha per loop count next to the tuned alpha (the run store's tuning, completed here if `bench run
all` stopped before it) and its margin; free-running rollouts 3x the test horizon, baseline and
relaxed; float32 against float64. Then the stiff SPH runs and the extreme configurations, which
need no trained model.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np

from bench.evaluate import finite_or_none
from bench.harness.pipeline import Pipeline
from bench.harness.spec import load_benchmark_spec
from bench.models.registry import model_label
from bench.relax import RelaxParams
from bench.stability import extreme, rollouts, stiff

LONG_FACTOR = 3


def tuned_relaxations(pipe: Pipeline) -> dict[str, RelaxParams]:
    """The tuned relaxation of the first tuned model per scene (its baseline chain, else its `_g` chain), from the run
    store: the tuning stage of `bench run all`, which runs here whatever of it is missing."""
    choices = pipe.tune()
    out: dict[str, RelaxParams] = {}
    for variant in ("g", "baseline"):  # baseline last: it wins where a scene has both
        for (scene, model, v), ch in choices.items():
            if model == pipe.spec.tune_models[0] and v == variant and ch.p is not None:
                out[scene] = ch.p
    return out


def scene_stability(pipe: Pipeline, scene: str, tuned: RelaxParams | None, echo: Callable[[str], None]) -> dict:
    from bench.case.simulator import load_simulator
    from bench.data.h5format import read_split

    rec = pipe.store.get(pipe.train_task(scene, pipe.spec.tune_models[0], "baseline")["key"])
    sim, trainer = load_simulator(rec.result["checkpoint"], pipe.dataset(scene))
    first = read_split(trainer.dataset_dir, "test")[0]
    traj, ptype = np.swapaxes(first.position, 0, 1), np.asarray(first.particle_type, np.int32)  # (N, T, dim)
    n_steps = min(pipe.spec.n_steps(scene), traj.shape[1] - sim.isl)
    out: dict = {
        "scene": scene,
        "n_steps": n_steps,
        "tuned": tuned.__dict__ if tuned else None,
        "alpha_limits": [],
        # where the model alone diverges inside the horizon, no alpha can be "stable" over it
        "baseline_diverged_at": rollouts.diverged_step(sim, traj, ptype, n_steps, RelaxParams()),
    }
    for loops in rollouts.LOOP_COUNTS:
        t0 = time.perf_counter()
        lim = rollouts.alpha_limit(sim, traj, ptype, n_steps, loops)
        margin = None
        if tuned is not None and tuned.loops == loops and lim.alpha_max is not None:
            margin = lim.alpha_max / tuned.alpha
        out["alpha_limits"].append(
            {
                "loops": loops,
                "alpha_max": lim.alpha_max,
                "label": lim.label(),
                "margin": margin,
                "evaluated": {f"{a:.4g}": s for a, s in sorted(lim.evaluated.items())},
            }
        )
        echo(
            f"  {scene} loops {loops}: alpha_max {lim.label()} ({len(lim.evaluated)} rollouts, "
            f"{time.perf_counter() - t0:.0f} s)"
        )
    relaxed = tuned or RelaxParams(3, 0.01)
    long_steps = LONG_FACTOR * n_steps
    out["long"] = {
        "baseline": rollouts.long_horizon(sim, traj, ptype, long_steps, RelaxParams()),
        "relaxed": rollouts.long_horizon(sim, traj, ptype, long_steps, relaxed),
        "relaxed_with": relaxed.__dict__,
    }
    echo(
        f"  {scene} long horizon {long_steps} steps: baseline {out['long']['baseline']['reason']}, relaxed "
        f"{out['long']['relaxed']['reason']}"
    )
    out["precision"] = rollouts.precision_gap(sim, traj, ptype, n_steps, relaxed)
    return out


def run_stability(
    preset: str,
    scenes: list[str] | None = None,
    *,
    runs_dir="runs",
    data_dir="datasets",
    reports_dir="reports",
    echo: Callable[[str], None] = print,
) -> list[Path]:
    import jax

    jax.config.update("jax_enable_x64", True)  # as every bench task
    spec = load_benchmark_spec(preset, scenes=scenes)
    pipe = Pipeline(spec, runs_dir, data_dir, reports_dir, echo=echo)
    t0 = time.perf_counter()
    result: dict = {"preset": preset, "scenes": []}
    for scene in spec.scenes:  # trained baselines first: a clear error before any tuning runs
        rec = pipe.store.get(pipe.train_task(scene, pipe.spec.tune_models[0], "baseline")["key"])
        if rec is None or rec.status != "done":
            raise ValueError(
                f"{scene}: no trained {model_label(pipe.spec.tune_models[0])} baseline in {pipe.runs_dir}; "
                f"run `bench run all --preset "
                f"{preset} --scenes {scene}` first"
            )
    echo("[stability] tuned relaxations (the run store's tuning stage)")
    tuned = tuned_relaxations(pipe)
    parts = pipe.reports_dir / "stability_parts"
    for scene in spec.scenes:
        # one file per finished scene, keyed by its training and tuned relaxation: an interrupted
        # report resumes without redoing the scenes it finished
        key = {
            "train": pipe.train_task(scene, pipe.spec.tune_models[0], "baseline")["key"],
            "tuned": getattr(tuned.get(scene), "__dict__", None),
        }
        part = parts / f"{scene}.json"
        if part.is_file() and json.loads(part.read_text()).get("key") == key:
            echo(f"[stability] {scene}: kept from {part}")
            result["scenes"].append(json.loads(part.read_text())["result"])
            continue
        echo(f"[stability] {scene}")
        one = finite_or_none(scene_stability(pipe, scene, tuned.get(scene), echo))
        parts.mkdir(parents=True, exist_ok=True)
        _write_replacing(part, lambda f: f.write_text(json.dumps({"key": key, "result": one}, default=str)))
        result["scenes"].append(one)
    echo("[stability] stiff SPH ground truth (tgv2d)")
    result["stiff"] = stiff.stiff_cases(preset)
    echo("[stability] extreme configurations")
    result["extreme"] = [c.__dict__ for c in extreme.all_checks()]
    result["wall_s"] = time.perf_counter() - t0
    target = pipe.reports_dir
    target.mkdir(parents=True, exist_ok=True)
    names = ("stability.md", "stability.json", "stability_alpha_limits.png")
    _write_replacing(target / names[0], lambda f: f.write_text(markdown(result)))
    _write_replacing(
        target / names[1], lambda f: f.write_text(json.dumps(finite_or_none(result), indent=2, default=str) + "\n")
    )
    _write_replacing(target / names[2], lambda f: figure(result, f))
    return [target / n for n in names]


def _write_replacing(path: Path, write: Callable[[Path], None]) -> None:
    """write(tmp) to a sibling, then one rename: a reader never sees half a file."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # the suffix keeps matplotlib's format
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def _fmt(v, spec=".3g") -> str:
    return "—" if v is None else format(v, spec)


def markdown(r: dict) -> str:
    lines = [
        f"# Stability report — preset `{r['preset']}`",
        "",
        f"Trained GNS baseline per scene, first test trajectory. Wall time {r['wall_s'] / 60:.1f} min.",
        "",
        "## Largest stable alpha per loop count",
        "",
        "alpha on a log grid 1e-3 .. 1 (ratio 1.58), bisection; stable = not diverged over the test horizon "
        "(non-finite, out of the domain, relaxation collapse, kinetic energy 100x the truth's running maximum).",
        "",
        "| scene | steps | baseline diverges at | "
        + " | ".join(f"α_max @ {n} loops" for n in rollouts.LOOP_COUNTS)
        + " | tuned (loops, α, β) | margin α_max/α_tuned |",
        "|---|---|---|" + "---|" * len(rollouts.LOOP_COUNTS) + "---|---|",
    ]
    for s in r["scenes"]:
        t = s["tuned"]
        margin = next((a["margin"] for a in s["alpha_limits"] if a["margin"] is not None), None)
        tuned = f"({t['loops']}, {t['alpha']:g}, {t['beta']:g})" if t else "— (no tuning results yet)"
        base = s.get("baseline_diverged_at")
        lines.append(
            f"| {s['scene']} | {s['n_steps']} | {'—' if base is None else base + 1} | "
            + " | ".join(a["label"] for a in s["alpha_limits"])
            + f" | {tuned} | {_fmt(margin, '.2f') + 'x' if margin else '—'} |"
        )
    lines += [
        "",
        "## Long horizons (free-running past the ground truth)",
        "",
        f"{LONG_FACTOR}x the test horizon; past the truth the walls stay at their last true position and only "
        "physics is checked (finite, in the domain, kinetic energy <= 100x the truth's maximum, ρ-MAE <= "
        f"{rollouts.RHO_MAE_LIMIT}).",
        "",
        "| scene | steps (true) | baseline: diverged at | relaxed: diverged at | relaxation |",
        "|---|---|---|---|---|",
    ]
    for s in r["scenes"]:
        b, x = s["long"]["baseline"], s["long"]["relaxed"]
        w = s["long"]["relaxed_with"]

        def cell(d):
            return "stable" if d["diverged_at"] is None else f"step {d['diverged_at'] + 1} ({d['reason']})"

        lines.append(
            f"| {s['scene']} | {b['n_steps']} ({b['n_true']}) | {cell(b)} | {cell(x)} | loops {w['loops']}, α "
            f"{w['alpha']:g}, β {w['beta']:g} |"
        )
    lines += [
        "",
        "## float32 against float64 (same model, same relaxation)",
        "",
        "| scene | max position gap / dx at step 1, 10, 100, last | relaxation alone, one frame (dx) | largest "
        "metric rel. diff |",
        "|---|---|---|---|",
    ]
    for s in r["scenes"]:
        p = s["precision"]
        # a step past the rollout's divergence has no gap (NaN positions, stored as null)
        gaps = ", ".join(_fmt(v, ".2g") for v in p["gap_dx_at"].values())
        worst = max(p["metric_rel_diff"].items(), key=lambda kv: kv[1]) if p["metric_rel_diff"] else ("—", None)
        lines.append(
            f"| {s['scene']} | {gaps} | {_fmt(p['relax_only_gap_dx'], '.2g')} | {worst[0]} {_fmt(worst[1], '.2g')} |"
        )
    lines += [
        "",
        "## Stiff SPH ground truth (tgv2d)",
        "",
        "| c0 / u_ref | ν | dt (limit, binding) | steps | 1.5x limit refused | max / mean abs(ρ-1) | within "
        f"{stiff.BAND:.0%} | E(t_end)/exact - 1 | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in r["stiff"]:
        lines.append(
            f"| {c['c0_over_u_ref']:g} | {c['viscosity']:g} | {c['dt']:.3g} ({c['dt_limit']:.3g}, {c['binding']}) "
            f"| {c['steps']} | "
            f"{c['above_limit_refused']} | {c['max_density_deviation']:.3g} / {c['mean_density_deviation']:.3g} | "
            f"{c['in_band']} | "
            f"{c['energy_rel_error_end']:+.2f} | {c['wall_s']:.0f} |"
        )
    lines += [
        "",
        "## Extreme configurations (relaxation and metrics)",
        "",
        "| case | expected | observed | holds |",
        "|---|---|---|---|",
    ]
    for c in r["extreme"]:
        holds = (
            "yes" if c["passed"] else ("**no: known limitation** — " + c["limitation"] if c["limitation"] else "**NO**")
        )
        lines.append(f"| {c['case']} | {c['expected']} | {c['observed']} | {holds} |")
    return "\n".join(lines) + "\n"


def figure(r: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for s in r["scenes"]:
        loops = [a["loops"] for a in s["alpha_limits"]]
        amax = [a["alpha_max"] if a["alpha_max"] is not None else np.nan for a in s["alpha_limits"]]
        (line,) = ax.plot(loops, amax, "o-", label=s["scene"])
        if s["tuned"]:
            ax.plot([s["tuned"]["loops"]], [s["tuned"]["alpha"]], "x", color=line.get_color(), ms=10)
    ax.set_xscale("log")
    if any(a["alpha_max"] for s in r["scenes"] for a in s["alpha_limits"]):  # all None: nothing to log-scale
        ax.set_yscale("log")
    ax.set_xlabel("loops")
    ax.set_ylabel("largest stable α (x: tuned)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
