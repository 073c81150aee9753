"""`bench plan`: every run `bench run all` would do, its status in the store and an estimated
cost, with the tuning recipe replayed on what the store holds."""

from __future__ import annotations

from typing import Any

from bench.harness import cost
from bench.harness.pipeline import IMPORT_COST_S, Pipeline
from bench.harness.solver_timing import FRAMES as SOLVER_TIMING_FRAMES
from bench.harness.solver_timing import REPEATS as SOLVER_TIMING_REPEATS
from bench.harness.spec import TIMING_ALPHA, Spec
from bench.models.registry import model_label
from bench.relax import RelaxParams


def plan(spec: Spec, runs_dir="runs", data_dir="datasets") -> list[dict[str, Any]]:
    """Every run `bench run all` would do, its status in the store and an estimated cost.

    Each tuning step depends on the choice of the one before: its runs are listed by key once
    the store holds that step, as placeholders before; the relaxed test rows likewise."""
    from bench.train.recipes import train_config

    pipe = Pipeline(spec, runs_dir, data_dir, echo=lambda _: None)
    store = pipe.store
    entries = []

    def status(key: str | None) -> str:
        if key is None:
            return "pending"
        r = store.get(key)
        return r.status if r is not None else "pending"

    for s in spec.scenes:
        t = pipe.generate_task(s)
        entries.append(
            {
                "stage": "datasets",
                "run": f"generate {s}",
                "key": t["key"],
                "status": status(t["key"]),
                "est_s": cost.generate_s(s, spec.preset),
            }
        )
    for s, m, v, seed in [(*t, seed) for t in spec.trainings() for seed in pipe.seeds(*t)]:
        t = pipe.train_task(s, m, v, seed)
        if t["kind"] == "import":
            entries.append(
                {
                    "stage": "train",
                    "run": f"import {s} {model_label(m)} {v} from {t['source']} (LagrangeBench)",
                    "key": t["key"],
                    "status": status(t["key"]),
                    "est_s": IMPORT_COST_S,
                }
            )
            continue
        c = train_config(spec.preset, m, s, variant=v).to_dict()
        note = "; LagrangeBench publishes no _g models: trained" if spec.pretrained and v == "g" else ""
        entries.append(
            {
                "stage": "train",
                "run": f"train {s} {model_label(m)}-{c['num_mp_steps']}-{c['latent_size']} {v} "
                + (f"seed {seed} " if seed else "")
                + f"({c['step_max']} steps){note}",
                "key": t["key"],
                "status": status(t["key"]),
                "est_s": cost.train_s(s, spec.preset, m, c),
            }
        )

    def eval_cost(s: str, m: str, v: str, loops: int, n_trajs: int, split: str = "valid") -> float:
        c = train_config(spec.preset, m, s, variant=v).to_dict()
        return cost.evaluate_s(s, spec.preset, m, c, loops, n_trajs, spec.n_steps(s), spec.metric_stride, split)

    # the recipe replayed on the store: a step's runs are listed once the step before it is done
    stopped_at: list[str] = []

    def stored_wave(name: str, candidates: dict[tuple, list[RelaxParams]]):
        step = name.split()[0]
        outcomes, tasks = {}, {}
        for ch, ps in candidates.items():
            tasks[ch] = [pipe.eval_task(*ch, "valid", p, f"tune:{name}") for p in ps]
            for p, t in zip(ps, tasks[ch]):
                rec = store.get(t["key"])
                entries.append(
                    {
                        "stage": f"tune {step}",
                        "run": f"{ch[0]} {ch[1]} {ch[2]} valid {p.label()}",
                        "key": t["key"],
                        "status": rec.status if rec is not None else "pending",
                        "est_s": eval_cost(*ch, p.loops, spec.valid_trajs),
                    }
                )
                if rec is not None and rec.status == "done":
                    outcomes[t["key"]] = {"status": "done", "result": rec.result}
        if any(t["key"] not in outcomes for ts in tasks.values() for t in ts):
            stopped_at.append(step)
            return None
        return {ch: pipe._summaries(outcomes, ts) for ch, ts in tasks.items()}

    choices = pipe.tune(stored_wave)
    loops_max = max(spec.loops_grid or (1,))
    for s, m, v in spec.chains() if choices is None else ():
        if stopped_at[0] in ("baseline", "alpha"):
            entries.append(
                {
                    "stage": "tune loops, beta",
                    "run": f"{s} {m} {v} valid: loops {list(spec.loops_grid)} at the best "
                    f"alpha, then beta {list(spec.beta_grid)}",
                    "key": None,
                    "status": "after alpha",
                    "est_s": ((2 if spec.alpha_margin > 1 else 1) * len(spec.loops_grid) + len(spec.beta_grid))
                    * eval_cost(s, m, v, loops_max, spec.valid_trajs),
                }
            )
        elif stopped_at[0] == "loops" and spec.beta_grid:
            entries.append(
                {
                    "stage": "tune beta",
                    "run": f"{s} {m} {v} valid: beta {list(spec.beta_grid)} at the best loops",
                    "key": None,
                    "status": "after loops",
                    "est_s": len(spec.beta_grid) * eval_cost(s, m, v, loops_max, spec.valid_trajs),
                }
            )
    for s in spec.scenes:
        for m in spec.models:
            for row in spec.rows(s, m):
                relax = (
                    RelaxParams()
                    if row.relax == "none"
                    else (pipe.relax_for(row, choices or {}) if choices is not None or row.relax == "paper" else None)
                )
                if choices is not None and relax is None:
                    continue  # a _nu row where tuning kept no viscous term (as `bench run all` skips it)
                for seed in pipe.seeds(s, m, row.variant):
                    key = (
                        pipe.eval_task(s, m, row.variant, "test", relax, "", keep_positions=seed == 0, seed=seed)["key"]
                        if relax is not None
                        else None
                    )
                    entries.append(
                        {
                            "stage": "evaluate",
                            "run": f"test {s} {row.label}"
                            + (f" {relax.label()}" if relax is not None and row.relax != "none" else "")
                            + (f" seed {seed}" if seed else ""),
                            "key": key,
                            "status": status(key) if key else "after tuning",
                            "est_s": eval_cost(
                                s, m, row.variant, relax.loops if relax is not None else 3, spec.test_trajs, "test"
                            ),
                        }
                    )
    for s in spec.timing_scenes():
        for m in spec.models:
            c = train_config(spec.preset, m, s).to_dict()
            for loops in spec.timing_loops:
                relax = RelaxParams(loops, TIMING_ALPHA) if loops else RelaxParams()
                key = pipe.eval_task(s, m, "baseline", "test", relax, "timing", n_trajs=1)["key"]
                entries.append(
                    {
                        "stage": "timing",
                        "run": f"timing {s} {m} loops={loops}",
                        "key": key,
                        "status": status(key),
                        "est_s": cost.evaluate_s(s, spec.preset, m, c, loops, 1, spec.n_steps(s), spec.metric_stride),
                    }
                )
        key = pipe.solver_timing_task(s)["key"]
        entries.append(
            {
                "stage": "timing",
                "run": f"timing SPH solver {s}",
                "key": key,
                "status": status(key),
                "est_s": cost.solver_timing_s(s, spec.preset, SOLVER_TIMING_FRAMES * (SOLVER_TIMING_REPEATS + 1)),
            }
        )
    scale_by_finished_runs(entries, store)
    return entries


def stage_kind(stage: str) -> str:
    return "tune" if stage.startswith("tune") else stage


def scale_by_finished_runs(entries: list[dict[str, Any]], store) -> dict[str, tuple[float, int]]:
    """Scale the estimates of the runs still to do by how this store's finished runs of the same
    kind (datasets, train, tune, evaluate, timing) compared with theirs: cost.py's constants come
    from one small machine, and the finished runs tell what this one takes. A training's measured
    time is its own total over every sitting (a resumed training's record covers the last one).
    Each scaled entry keeps its unscaled figure as `est_s_unscaled` and its factor as `scaled_by`.
    Returns {kind: (factor, finished runs it comes from)}."""
    measured: dict[str, list[float]] = {}
    estimated: dict[str, list[float]] = {}
    for e in entries:
        record = store.get(e["key"]) if e.get("key") and e["status"] == "done" else None
        if record is None:
            continue
        wall = record.result.get("train_wall_s") if e["stage"] == "train" else None
        wall = wall if wall else record.wall_s
        if wall and wall > 0 and e["est_s"] > 0:
            measured.setdefault(stage_kind(e["stage"]), []).append(wall)
            estimated.setdefault(stage_kind(e["stage"]), []).append(e["est_s"])
    factors = {k: (sum(measured[k]) / sum(estimated[k]), len(measured[k])) for k in measured}
    for e in entries:
        kind = stage_kind(e["stage"])
        if e["status"] != "done" and kind in factors:
            e["est_s_unscaled"], e["scaled_by"] = e["est_s"], factors[kind][0]
            e["est_s"] = e["est_s"] * factors[kind][0]
    return factors
