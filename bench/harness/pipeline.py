"""`bench run all`: datasets -> trainings -> three-step tuning -> test evaluation -> results.json
(bench.reports.chain writes the reports from them).

Each stage is a list of independent tasks (bench/harness/tasks.py) run by one executor; a task
whose record is done is not recomputed, so a killed run resumes where it stopped. The tuning
steps are stages of their own (step 2 needs step 1's choice). Progress: one line per finished
run with the stage, run i of n and an ETA from the stage's mean run time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bench.data.assemble import dataset_path
from bench.harness import cost, tuning
from bench.harness.executors import InProcessExecutor
from bench.harness.pretrained import checkpoint_fingerprint, find_lagrangebench_checkpoints
from bench.harness.solver_timing import FRAMES as SOLVER_TIMING_FRAMES
from bench.harness.solver_timing import REPEATS as SOLVER_TIMING_REPEATS
from bench.harness.spec import TIMING_ALPHA, Row, Spec
from bench.harness.store import RunStore, dataset_fingerprint
from bench.harness.tasks import describe_task, make_task
from bench.metrics.aggregate import first_diverged_step
from bench.metrics.version import METRICS_VERSION
from bench.models.registry import model_label, model_slug, resolve_model
from bench.paper_numbers import TABLE3
from bench.relax import RelaxParams
from bench.results import write_results
from bench.scenes import SCENES

Print = Callable[[str], None]
IMPORT_COST_S = 10.0  # a LagrangeBench checkpoint imported instead of trained (plan estimate)


def stage_eta_s(
    spent_s: float,
    finished: list[str],
    left: set[str] | list[str],
    parallelism: int,
    est_s: dict[str, float] | None = None,
) -> float:
    """Seconds left in a stage: the runs `left`, at the pace of the `finished` ones (their measured
    `spent_s` in all), shared by `parallelism` workers. With estimates for every run, the runs left
    are weighted by their estimates, scaled by measured / estimated of the finished runs; without,
    each counts as the mean finished run."""
    if not finished:
        return 0.0
    if est_s and all(k in est_s for k in [*finished, *left]) and sum(est_s[k] for k in finished) > 0:
        return spent_s / sum(est_s[k] for k in finished) * sum(est_s[k] for k in left) / parallelism
    return spent_s / len(finished) * len(left) / parallelism


class StageFailed(RuntimeError):
    pass


@dataclass
class ChainChoice:
    """The outcome of tuning one (scene, model, variant)."""

    p: RelaxParams | None = None
    p_score: float = math.inf
    nu: RelaxParams | None = None
    nu_reason: str = ""
    margin: str = ""  # what the stability margin check said of p (tuning.best_with_margin)
    alpha_limit: str = ""  # the largest surviving alpha at 1 loop on the validation split
    guard: str = ""  # what the metric guard excluded (tuning.guarded), per step where it bit
    trace: list[dict[str, Any]] = field(default_factory=list)


class Pipeline:
    def __init__(
        self,
        spec: Spec,
        runs_dir: str | Path = "runs",
        data_dir: str | Path = "datasets",
        reports_dir: str | Path = "reports",
        executor=None,
        echo: Print = print,
        on_run: Callable[[dict[str, Any], dict[str, Any]], None] | None = None,
    ):
        """`on_run(task, outcome)`, where given, is called in this process as each run of a stage
        finishes (done or failed, its record written; runs reused from the store are not reported)."""
        self.spec = spec
        self.runs_dir = Path(runs_dir)
        self.data_dir = Path(data_dir)
        self.reports_dir = Path(reports_dir) / spec.preset
        self.store = RunStore(self.runs_dir)
        self.pretrained = find_lagrangebench_checkpoints(spec.pretrained) if spec.pretrained else {}
        self.executor = executor or InProcessExecutor()
        self.echo = echo
        self.on_run = on_run
        self.stage_times: dict[str, float] = {}
        # per stage: its runs, how many were reused from the store, and those runs' own walls
        # (what a resumed chain's stage times leave out)
        self.stage_runs: dict[str, dict[str, float]] = {}
        self.failures: list[dict[str, Any]] = []
        self.baseline_valid: dict[tuple[str, str, str], dict[str, Any]] | None = None  # set by tune()

    # ---- tasks ---------------------------------------------------------------------------------
    def dataset(self, scene: str) -> Path:
        return dataset_path(self.data_dir, SCENES[scene], self.spec.preset)

    def generate_task(self, scene: str) -> dict[str, Any]:
        config: dict[str, Any] = {"scene": scene, "preset": self.spec.preset}
        if not SCENES[scene].is_builtin:  # a scene from a file: its definition, for the worker and the key
            config["scene_definition"] = SCENES[scene].definition
        elif scheme := SCENES[scene].regularisation(self.spec.preset):  # a built-in preset's own regularisation
            config["solver_scheme"] = scheme
        return make_task("generate", config, data_dir=self.data_dir)

    def seeds(self, scene: str, model: str, variant: str) -> tuple[int, ...]:
        """The training seeds of (scene, model, variant): the spec's, or seed 0 alone for a model
        imported with --pretrained (its replicates would not be the same model)."""
        if variant == "baseline" and (scene, model) in self.pretrained:
            return (0,)
        return self.spec.seed_list

    def train_task(self, scene: str, model: str, variant: str, seed: int = 0) -> dict[str, Any]:
        """The training of (scene, model, variant) with `seed`, or its import where --pretrained has it."""
        from bench.train.recipes import train_config

        ds = self.dataset(scene)
        source = self.pretrained.get((scene, model)) if variant == "baseline" and seed == 0 else None
        if source is not None:
            task = make_task(
                "import",
                {
                    "scene": scene,
                    "model": model,
                    "variant": variant,
                    "preset": self.spec.preset,
                    "source": str(Path(source).resolve()),
                    "source_fingerprint": checkpoint_fingerprint(source),
                    "dataset": dataset_fingerprint(ds),
                },
                dataset=ds,
                source=source,
            )
            task["checkpoints"] = str(
                self.runs_dir / "imported" / self.spec.preset / f"{scene}_{model_slug(model)}-{task['key'][:8]}"
            )
            return task
        config = train_config(self.spec.preset, model, scene, variant=variant).to_dict()
        config["seed"] = seed
        identity = {
            "scene": scene,
            "model": model,
            "variant": variant,
            "preset": self.spec.preset,
            "train_config": config,
            "dataset": dataset_fingerprint(ds),
        }
        version = resolve_model(model).version
        if version != "1":  # version 1 is left out: the keys of runs made before versions
            identity["model_version"] = version
        task = make_task("train", identity, dataset=ds)
        replicate = f"_s{seed}" if seed else ""
        task["checkpoints"] = str(
            self.runs_dir
            / "train"
            / self.spec.preset
            / f"{scene}_{model_slug(model)}_{variant}{replicate}-{task['key'][:8]}"
        )
        return task

    def train_cost_s(self, scene: str, model: str, variant: str) -> float:
        from bench.train.recipes import train_config

        if variant == "baseline" and (scene, model) in self.pretrained:
            return IMPORT_COST_S
        return cost.train_s(
            scene, self.spec.preset, model, train_config(self.spec.preset, model, scene, variant=variant).to_dict()
        )

    def eval_task(
        self,
        scene: str,
        model: str,
        variant: str,
        split: str,
        relax: RelaxParams,
        purpose: str,
        n_trajs: int | None = None,
        keep_positions: bool = False,
        seed: int = 0,
    ) -> dict[str, Any]:
        train = self.train_task(scene, model, variant, seed)
        rec = self.store.get(train["key"])
        checkpoint = rec.result.get("checkpoint") if rec is not None and rec.status == "done" else None
        if n_trajs is None:
            n_trajs = self.spec.valid_trajs if split == "valid" else self.spec.test_trajs
        config = {
            "train_key": train["key"],
            "scene": scene,
            "model": model,
            "variant": variant,
            "split": split,
            "relax": relax.as_dict(),
            "n_steps": self.spec.n_steps(scene),
            "n_trajs": n_trajs,
            "stride": self.spec.metric_stride,
            "walls_first": True,
            "keep_positions": keep_positions,
            "metrics": METRICS_VERSION,
            "dataset": dataset_fingerprint(self.dataset(scene)),
        }
        task = make_task("evaluate", config, dataset=self.dataset(scene), checkpoint=checkpoint)
        task["purpose"] = purpose
        return task

    # ---- running a stage -------------------------------------------------------------------------
    def run_stage(
        self, name: str, tasks: list[dict[str, Any]], executor=None, est_s: dict[str, float] | None = None
    ) -> dict[str, dict[str, Any]]:
        """Run the tasks (on `executor`, default the pipeline's); {key: outcome}. With `est_s`
        ({key: estimated seconds}), the ETA scales the estimates of the runs left by how the
        finished runs compared with theirs (a stage runs longest first, so a mean over the first
        runs overshoots)."""
        executor = executor or self.executor
        t0 = time.perf_counter()
        n = len(tasks)
        todo = [t for t in tasks if not self.store.is_done(t["key"])]
        done_before = n - len(todo)
        reused = [self.store.get(t["key"]) for t in tasks if t not in todo]
        out = {r.key: {"key": r.key, "status": "done", "result": r.result, "cached": True} for r in reused}
        reused_wall_s = sum(r.wall_s or 0.0 for r in reused)
        runs = self.stage_runs.setdefault(name, {"runs": 0, "reused": 0, "reused_wall_s": 0.0})
        runs["runs"] += n
        runs["reused"] += done_before
        runs["reused_wall_s"] += reused_wall_s
        self.echo(f"[{name}] {n} runs, {done_before} already done, {len(todo)} to run ({executor.name})")
        by_key = {t["key"]: t for t in todo}
        spent, finished, left = 0.0, [], set(by_key)
        for outcome in executor.run(todo, str(self.runs_dir)):
            out[outcome["key"]] = outcome
            finished.append(outcome["key"])
            left.discard(outcome["key"])
            spent += outcome.get("wall_s") or 0.0
            eta = stage_eta_s(spent, finished, left, executor.parallelism, est_s)
            t = by_key.get(outcome["key"], {})
            what = describe_task(t)
            status = outcome["status"] + (f" ({outcome['error'].splitlines()[0]})" if outcome.get("error") else "")
            self.echo(
                f"[{name}] run {done_before + len(finished)}/{n} {what}: {status}, {outcome.get('wall_s') or 0:.0f} s"
                f"; ETA {eta / 60:.1f} min"
            )
            if outcome["status"] != "done":
                self.failures.append({"stage": name, "run": what, "key": outcome["key"], "error": outcome.get("error")})
            if self.on_run is not None and outcome["key"] in by_key:
                self.on_run(by_key[outcome["key"]], outcome)
        self.stage_times[name] = self.stage_times.get(name, 0.0) + time.perf_counter() - t0
        return out

    # ---- the chain -----------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        spec = self.spec
        t_start = self.t_start = time.perf_counter()
        # longest first: a pool of workers then ends a stage together, not waiting on a late long task
        scenes = sorted(spec.scenes, key=lambda s: -cost.generate_s(s, spec.preset))
        gen_tasks = [self.generate_task(s) for s in scenes]
        gen = self.run_stage(
            "datasets", gen_tasks, est_s={t["key"]: cost.generate_s(s, spec.preset) for s, t in zip(scenes, gen_tasks)}
        )
        if any(o["status"] != "done" for o in gen.values()):
            raise StageFailed("dataset generation failed; see `bench runs --status failed`")
        trainings = sorted(spec.trainings(), key=lambda t: -self.train_cost_s(*t))
        trainings = [(*t, seed) for t in trainings for seed in self.seeds(*t)]
        train_tasks = [self.train_task(*t) for t in trainings]
        self.run_stage(
            "train",
            train_tasks,
            est_s={task["key"]: self.train_cost_s(*t[:3]) for t, task in zip(trainings, train_tasks)},
        )
        choices = self.tune()
        results = self.evaluate_test_rows(choices)
        results["trainings"] = self.training_summaries()
        results["stage_s"] = dict(self.stage_times)
        results["stage_runs"] = {k: dict(v) for k, v in self.stage_runs.items()}
        results["total_s"] = time.perf_counter() - t_start
        results["failures"] = self.failures
        write_results(results, self.reports_dir / "results.json")
        self.t_start = t_start
        return results

    def training_summaries(self) -> list[dict[str, Any]]:
        """Per training: steps, wall time, best validation MSE over its validation rollouts, the
        learning curve, and how its validation rollouts (no relaxation) fared over the horizon."""
        out = []
        for t, seed in [(t, seed) for t in self.spec.trainings() for seed in self.seeds(*t)]:
            rec = self.store.get(self.train_task(*t, seed)["key"])
            r = rec.result if rec is not None and rec.status == "done" else {}
            config = r.get("train_config") or train_config_dict(self.spec.preset, *t)
            valid = ((self.baseline_valid or {}).get(t) or {}) if seed == 0 else {}
            div = valid.get("diverged") or {}
            imported = " (LagrangeBench)" if r.get("imported_from") else ""
            out.append(
                {
                    "scene": t[0],
                    "model": t[1],
                    "variant": t[2],
                    "seed": seed,
                    "status": rec.status if rec else "missing",
                    "architecture": f"{model_label(t[1])}-{config['num_mp_steps']}-{config['latent_size']}{imported}",
                    "imported_from": r.get("imported_from"),
                    "steps": r.get("steps"),
                    "train_wall_s": r.get("train_wall_s"),
                    "best_val_loss": r.get("best_val_loss"),
                    "best_step": r.get("best_step"),
                    "eval_rollout_steps": config["eval_rollout_steps"],
                    "eval_history": r.get("eval_history") or [],
                    "valid_horizon": self.spec.n_steps(t[0]),
                    "valid_trajectories": div.get("n_trajectories"),
                    "valid_diverged": div.get("count"),
                    "valid_first_diverged": first_diverged_step(div),
                }
            )
        return out

    def _summaries(
        self, outcomes: dict[str, dict[str, Any]], tasks: list[dict[str, Any]]
    ) -> list[tuple[RelaxParams, dict, dict]]:
        """(relaxation, metrics summary, timing) per task; a failed task counts as diverged."""
        out = []
        for t in tasks:
            o = outcomes.get(t["key"])
            if o is None or o["status"] != "done":
                metrics, timing = {"diverged": {"count": 1}}, {}  # a failed candidate is never selected
            else:
                metrics, timing = o["result"]["metrics"], o["result"].get("timing", {})
            out.append((RelaxParams(**t["config"]["relax"]), metrics, timing))
        return out

    def _run_wave(
        self, name: str, candidates: dict[tuple, list[RelaxParams]]
    ) -> dict[tuple, list[tuple[RelaxParams, dict, dict]]]:
        tasks = {c: [self.eval_task(*c, "valid", p, f"tune:{name}") for p in ps] for c, ps in candidates.items()}
        outcomes = self.run_stage(f"tune {name}", [t for ts in tasks.values() for t in ts])
        return {c: self._summaries(outcomes, ts) for c, ts in tasks.items()}

    def tune(self, wave: Callable | None = None) -> dict[tuple[str, str, str], ChainChoice] | None:
        """The three-step recipe on every chain, one wave of runs per step. `wave(name, {chain:
        candidates})` gives each chain's (relaxation, metrics, timing); by default it runs them.
        `bench plan` passes one that reads the store and returns None where a wave is not done:
        the recipe then stops there and this returns None."""
        spec = self.spec
        chains = spec.chains()
        choices = {c: ChainChoice() for c in chains}
        wave = wave or self._run_wave

        # every trained model rolled out without relaxation on the validation split: the chains'
        # baselines, and for the training table whether each model holds the horizon
        base = wave("baseline", {t: [RelaxParams()] for t in spec.trainings()})
        self.baseline_valid = None if base is None else {t: base[t][0][1] for t in base}
        m = spec.alpha_margin
        alphas = {c: tuning.alpha_candidates(spec.alpha_grid, **spec.relax_flags(c[0])) for c in chains}
        step1 = wave("alpha (loops=1)", {c: tuning.with_probes(alphas[c], m) for c in chains})
        if base is None or step1 is None:
            return None

        def traced(step: str, entries, grid: list[RelaxParams]) -> list[dict[str, Any]]:
            on_grid = {tuning.relax_key(p) for p in grid}
            return [_trace(step if tuning.relax_key(e[0]) in on_grid else f"{step} probe", *e) for e in entries]

        g = spec.metric_guard
        reference = {c: base[c][0][1] for c in chains}
        notes: dict[tuple, list[str]] = {c: [] for c in chains}

        def allowed(c, step: str, results, candidates) -> list[RelaxParams]:
            kept, note = tuning.guarded(results, candidates, reference[c], g)
            if note and not note.startswith("all within"):
                notes[c].append(f"{step}: {note}")
            return kept

        for c in chains:
            ch = choices[c]
            ch.trace += [_trace("baseline", *e) for e in base[c]] + traced("alpha", step1[c], alphas[c])
            known = [(p, mt) for p, mt, _ in step1[c]]
            ch.p, ch.p_score, ch.margin = tuning.best_with_margin(known, allowed(c, "alpha", known, alphas[c]), m)
            limit, found = tuning.largest_surviving_alpha([(p, mt) for p, mt, _ in step1[c]], 1)
            ch.alpha_limit = (
                "none survives" if limit is None else f"{limit:g}" + ("" if found else " (none tried diverged)")
            )
        loops = {c: tuning.loops_candidates(choices[c].p, spec.loops_grid) for c in chains}
        step2 = wave("loops", {c: tuning.with_probes(loops[c], m, [p for p, _, _ in step1[c]]) for c in chains})
        if step2 is None:
            return None
        for c in chains:
            ch = choices[c]
            ch.trace += traced("loops", step2[c], loops[c])
            # the 1-loop candidates of step 1 keep their probes' results
            known = [(p, mt) for p, mt, _ in step1[c]] + [(p, mt) for p, mt, _ in step2[c]]
            ch.p, ch.p_score, ch.margin = tuning.best_with_margin(known, allowed(c, "loops", known, loops[c]), m)
        if spec.beta_grid:
            step3 = wave("beta", {c: tuning.beta_candidates(choices[c].p, spec.beta_grid) for c in chains})
            if step3 is None:
                return None
            for c in chains:
                ch = choices[c]
                ch.trace += [_trace("beta", *e) for e in step3[c]]
                known = [(p, mt) for p, mt, _ in step3[c]]
                kept = {tuning.relax_key(p) for p in allowed(c, "beta", known, [p for p, _ in known])}
                nu, nu_score = tuning.best([(p, mt) for p, mt in known if tuning.relax_key(p) in kept])
                ch.nu, ch.nu_reason = tuning.viscous_decision(ch.p_score, nu, nu_score, spec.viscous_min_gain)
        for c, ch in choices.items():
            ch.guard = "; ".join(notes[c]) if g is not None else "no guard asked"
            if g is not None and not ch.guard:
                ch.guard = f"every choice within {g:g}x"
            self.echo(
                f"[tune] {c[0]} {c[1]} {c[2]}: loops={ch.p.loops} alpha={ch.p.alpha:g}"
                + (f" beta={ch.nu.beta:g}" if ch.nu else "")
                + f" ({ch.nu_reason})"
            )
        return choices

    def relax_for(self, row: Row, choices: dict) -> RelaxParams | None:
        """The relaxation of a row: its own chain's choice, or the tuned model's for the same scene/variant."""
        if row.relax == "none":
            return RelaxParams()
        if row.relax == "paper":
            loops, alpha, beta = TABLE3[row.scene]
            return RelaxParams(loops, alpha, beta or 0.0, **self.spec.relax_flags(row.scene))
        for m in (row.model, *self.spec.tune_models):
            ch = choices.get((row.scene, m, row.variant))
            if ch is not None:
                return ch.p if row.relax == "p" else ch.nu
        return None

    def evaluate_test_rows(self, choices: dict) -> dict[str, Any]:
        spec = self.spec
        tasks, rows = [], []
        for scene in spec.scenes:
            for model in spec.models:
                for row in spec.rows(scene, model):
                    relax = self.relax_for(row, choices)
                    if relax is None:
                        continue  # a _nu row where tuning kept no viscous term
                    keys = []
                    for seed in self.seeds(scene, model, row.variant):
                        purpose = f"test:{row.label}" + (f":s{seed}" if seed else "")
                        # positions kept for seed 0's run, whose run page and animation the report shows
                        t = self.eval_task(
                            scene, model, row.variant, "test", relax, purpose, keep_positions=seed == 0, seed=seed
                        )
                        if all(t["key"] != other["key"] for other in tasks):  # the paper's setting may be ours
                            tasks.append(t)
                        keys.append((seed, t["key"]))
                    rows.append((row, relax, keys))
        timing, timing_tasks = [], []
        for scene in spec.timing_scenes():
            for model in spec.models:
                for loops in spec.timing_loops:
                    relax = RelaxParams(loops, TIMING_ALPHA) if loops else RelaxParams()
                    t = self.eval_task(scene, model, "baseline", "test", relax, f"timing:l{loops}", n_trajs=1)
                    timing_tasks.append(t)
                    timing.append((scene, model, loops, t["key"]))
        solver_tasks = {s: self.solver_timing_task(s) for s in spec.timing_scenes()}
        outcomes = self.run_stage("evaluate", tasks)
        # Table 4's times per step and the solver's: one run at a time in this process, never
        # beside another worker
        outcomes.update(self.run_stage("timing", timing_tasks + list(solver_tasks.values()), InProcessExecutor()))
        solver = {
            s: outcomes[t["key"]]["result"]["ms_per_frame"]
            for s, t in solver_tasks.items()
            if outcomes.get(t["key"], {}).get("status") == "done"
        }
        out_rows = []
        for row, relax, keys in rows:
            runs = []
            for seed, key in keys:
                o = outcomes.get(key, {})
                summary = o.get("result") if o.get("status") == "done" else None
                runs.append({"seed": seed, "key": key, "status": o.get("status", "missing"), "summary": summary})
            entry = {
                "scene": row.scene,
                "model": row.model,
                "variant": row.variant,
                "relax_kind": row.relax,
                "label": row.label,
                "relax": relax.as_dict(),
                "key": runs[0]["key"],
                "dataset": str(self.dataset(row.scene)),
                "status": runs[0]["status"],
                "summary": runs[0]["summary"],
            }
            if len(runs) > 1:  # the training seeds' runs, seed 0's first (its fields are the row's own)
                entry["replicates"] = runs
            out_rows.append(entry)
        out_timing = []
        for scene, model, loops, key in timing:
            o = outcomes.get(key, {})
            t = o["result"]["timing"] if o.get("status") == "done" else None
            out_timing.append({"scene": scene, "model": model, "loops": loops, "key": key, "timing": t})
        tuned = []
        for (scene, model, variant), ch in choices.items():
            tuned.append(
                {
                    "scene": scene,
                    "model": model,
                    "variant": variant,
                    "p": ch.p.as_dict() if ch.p else None,
                    "nu": ch.nu.as_dict() if ch.nu else None,
                    "nu_reason": ch.nu_reason,
                    "margin": ch.margin,
                    "alpha_limit": ch.alpha_limit,
                    "guard": ch.guard,
                    "trace": ch.trace,
                }
            )
        return {
            "preset": spec.preset,
            "runs_dir": str(self.runs_dir.resolve()),
            "scenes": list(spec.scenes),
            "models": list(spec.models),
            "tune_models": list(spec.tune_models),
            "alpha_margin": spec.alpha_margin,
            "metric_guard": spec.metric_guard,
            **({"relax_without_momentum": list(spec.relax_without_momentum)} if spec.relax_without_momentum else {}),
            **({"relax_complete_walls": list(spec.relax_complete_walls)} if spec.relax_complete_walls else {}),
            "seeds": spec.seeds,
            "n_steps": {s: spec.n_steps(s) for s in spec.scenes},
            "rows": out_rows,
            "tuning": tuned,
            "timing": out_timing,
            "solver_ms_per_frame": solver,
        }

    def solver_timing_task(self, scene: str) -> dict[str, Any]:
        """The ground-truth SPH time for one stored frame (write_every solver steps) of a timing
        scene, as a run of its own (bench.harness.solver_timing)."""
        task = make_task(
            "solver_timing",
            {
                "scene": scene,
                "preset": self.spec.preset,
                "frames": SOLVER_TIMING_FRAMES,
                "repeats": SOLVER_TIMING_REPEATS,
            },
        )
        task["purpose"] = "timing:solver"
        return task


def train_config_dict(preset: str, scene: str, model: str, variant: str) -> dict[str, Any]:
    from bench.train.recipes import train_config

    return train_config(preset, model, scene, variant=variant).to_dict()


def _trace(step: str, p: RelaxParams, metrics: dict[str, Any], timing: dict[str, Any]) -> dict[str, Any]:
    return {
        "step": step,
        "relax": p.as_dict(),
        "score": tuning.score(metrics),
        "step_s": timing.get("step_s_median"),
        "mse": (metrics.get("mse") or {}).get("mean"),
        "sinkhorn": (metrics.get("sinkhorn") or {}).get("mean"),
        "ekin": (metrics.get("ekin") or {}).get("mean"),
        "rho_mae": (metrics.get("rho_mae") or {}).get("mean"),
        "dirichlet": (metrics.get("dirichlet") or {}).get("mean"),
        "diverged": (metrics.get("diverged") or {}).get("count", 0),
    }
