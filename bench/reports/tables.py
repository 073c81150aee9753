"""Tables 1-4 (and the extended metrics, the error-time front and paper-vs-ours ratios) from a
pipeline's results.json, as Markdown, CSV, LaTeX and HTML in reports/<preset>/.

Each table is two pandas frames over the same rows: `data`, the numbers (the CSV: floats, counts,
flags in their own columns, empty where there is no value), and `display`, what a reader sees (the
Markdown, LaTeX and HTML: numbers formatted, a value of a run with diverged trajectories flagged
"diverged@k (n/m)" with the earliest divergence step and how many of the trajectories diverged;
its number is the mean over the trajectories up to their divergence). A run that failed shows
"failed"; nothing is shown as NaN. The model tables are built from `bench.results.summary`.
"""

from __future__ import annotations

import html
import math
import statistics
from pathlib import Path
from typing import Any, Sequence

import pandas as pd

from bench.harness import solver_timing
from bench.harness.spec import PAPER_SETTING_SUFFIX, TIMING_SCENES
from bench.metrics.aggregate import first_diverged_step
from bench.models.registry import model_label, model_slug
from bench.paper_numbers import TABLE3, TABLE4, paper_values
from bench.reports import verdict as verdict_rule
from bench.results import replicate_runs, summary

# MSE_n: the time mean of the per-step MSE over the n steps the preset rolls out (the paper's
# MSE_400 at paper scale; n is the scene's horizon, given in each row)
TABLE_METRICS = (("mse", "MSE_n"), ("sinkhorn", "Sinkhorn"), ("ekin", "MSE_Ekin"))
EXTENDED_METRICS = (
    ("mse_fluid", "MSE_n (fluid)"),
    ("rho_mae", "ρ-MAE"),
    ("dirichlet", "Dirichlet"),
    ("chamfer", "Chamfer"),
)


class _SceneLabels(dict):
    """The paper's names of the seven scenes; a scene from a file is named by its own name."""

    def __missing__(self, name: str) -> str:
        return name


SCENE_LABEL = _SceneLabels(
    {
        "tgv2d": "2D TGV",
        "rpf2d": "2D RPF",
        "ldc2d": "2D LDC",
        "dam2d": "2D DAM",
        "tgv3d": "3D TGV",
        "rpf3d": "3D RPF",
        "ldc3d": "3D LDC",
    }
)
LATEX_SYMBOLS = {"ρ": r"$\rho$", "ν": r"$\nu$", "α": r"$\alpha$", "β": r"$\beta$", "—": "--"}


class Table:
    """A table's rows twice: `data` (numbers, for the CSV and for sorting) and `display` (text)."""

    def __init__(
        self,
        name: str,
        title: str,
        data: pd.DataFrame,
        display: pd.DataFrame,
        notes: str = "",
        summary: Sequence[str] = (),
    ):
        if len(data) != len(display):
            raise ValueError(f"table {name}: {len(data)} data rows but {len(display)} display rows")
        self.name, self.title, self.data, self.display, self.notes = name, title, data, display, notes
        self.summary = list(summary)  # lines shown above the table (paper_vs_ours: one per finding)

    @property
    def header(self) -> list[str]:
        return [str(c) for c in self.display.columns]

    @property
    def rows(self) -> list[list[Any]]:
        return self.display.astype(object).values.tolist()

    def markdown(self) -> str:
        body = (
            self.display.to_markdown(index=False, tablefmt="github", disable_numparse=True)
            if len(self.display)
            else "| " + " | ".join(self.header) + " |\n|" + "---|" * len(self.header)
        )
        top = "".join(f"- {line}\n" for line in self.summary) + "\n" if self.summary else ""
        text = f"## {self.title}\n\n{top}{body}\n"
        return text + (f"\n{self.notes}\n" if self.notes else "")

    def csv(self) -> str:
        return self.data.to_csv(index=False, float_format="%.6g")

    def latex(self) -> str:
        text = self.display.astype(str).to_latex(index=False, escape=True)
        for k, v in LATEX_SYMBOLS.items():
            text = text.replace(k, v)
        return text

    def html(self, table_id: str | None = None) -> str:
        """A sortable <table> (pandas' Styler; the report's script sorts a column by the numbers
        its cells start with); cells of diverged or failed runs carry the class "diverged" / "failed"."""
        text = self.display.astype(str)
        classes = pd.DataFrame("", index=text.index, columns=text.columns)
        # a value of a run with diverged trajectories ("3.2e-03 diverged@14 (2/2)", "diverged: not
        # compared"), not a note that mentions the word ("0.06 (none tried diverged)")
        classes = classes.mask(text.apply(lambda c: c.str.contains(r"diverged@|^diverged", regex=True)), "diverged")
        classes = classes.mask(text.isin(["failed", "missing"]), "failed")
        uid = table_id or self.name
        styler = (
            text.style.hide(axis="index")
            .format(escape="html")
            .set_td_classes(classes)
            .set_table_attributes('class="sortable"')
            .set_caption(html.escape(self.title))
        )
        # Styler names the table T_<uuid>; the report links and scripts address it by its name
        return styler.to_html(table_uuid=uid).replace(f'<table id="T_{uid}"', f'<table id="{html.escape(uid)}"', 1)

    def write(self, folder: Path) -> list[Path]:
        folder.mkdir(parents=True, exist_ok=True)
        out = []
        for ext, text in (("md", self.markdown()), ("csv", self.csv()), ("tex", self.latex())):
            p = folder / f"{self.name}.{ext}"
            p.write_text(text)
            out.append(p)
        return out


def frames(
    records: list[tuple[dict[str, Any], dict[str, Any]]],
    data_columns: Sequence[str] = (),
    display_columns: Sequence[str] = (),
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(data, display) frames from (data row, display row) pairs (columns kept when there are no rows)."""
    data = pd.DataFrame([d for d, _ in records], columns=list(data_columns) or None)
    display = pd.DataFrame([v for _, v in records], columns=list(display_columns) or None, dtype=object)
    return data, display


def fmt(v: float | None) -> str:
    if v is None or pd.isna(v) or not math.isfinite(v):
        return "n/a"
    return f"{v:.1e}"


def divergence_flag(summary: dict[str, Any] | None) -> str:
    if not summary:
        return ""
    d = summary["metrics"].get("diverged", {})
    if d.get("count"):
        return f" diverged@{first_diverged_step(d)} ({d['count']}/{d['n_trajectories']})"
    return ""


def _flag(cell: pd.Series) -> str:
    """The divergence flag of one row of bench.results.summary."""
    if pd.isna(cell["n_diverged"]) or not cell["n_diverged"]:
        return ""
    return f" diverged@{cell['first_diverged']} ({cell['n_diverged']}/{cell['n_trajectories']})"


def _rows_of(results: dict[str, Any], model: str) -> list[dict[str, Any]]:
    return [r for r in results["rows"] if r["model"] == model]


def _int_or_none(v) -> int | None:
    return None if v is None or pd.isna(v) else int(v)


def _seed_cells(g: pd.DataFrame) -> tuple[pd.Series, dict[str, tuple[float, float, int]]]:
    """One table row's cells over its training seeds: (the divergence and status of all its runs
    together, {metric: (mean over seeds of the seeds' means, their standard deviation, seeds)})."""
    first = g.iloc[0].copy()
    runs = g.drop_duplicates("seed")
    not_done = runs[runs["status"] != "done"]
    if len(not_done):
        first["status"] = not_done.iloc[0]["status"]
    if len(runs) > 1 and not len(not_done):
        first["n_diverged"] = runs["n_diverged"].sum()
        first["n_trajectories"] = runs["n_trajectories"].sum()
        first["first_diverged"] = runs["first_diverged"].min()
    values = {}
    for m, gm in g.groupby("metric", sort=False):
        v = gm["mean"].astype(float)
        sd = float(v.std(ddof=1)) if len(v) > 1 else float("nan")
        values[m] = (float(v.mean()), sd, len(v))
    return first, values


def model_table_id(model: str) -> tuple[str, str]:
    """(file name, title) of a model's table: the paper's Table 1 (GNS) and 2 (SEGNN); a
    researcher's model gets a table of its own, named after it."""
    n = {"gns": 1, "segnn": 2}.get(model)
    return (f"table{n}", f"Table {n}") if n else (f"table_{model_slug(model)}", "Table")


def model_table(results: dict[str, Any], model: str, metrics=TABLE_METRICS, name=None, title=None) -> Table:
    """One row per evaluated variant of `model`: the metrics' means over the test trajectories
    (with several training seeds: the mean over seeds of those means, ± their standard deviation);
    the CSV adds status, diverged trajectories (of how many) and the first diverged step."""
    cells = summary(results)
    cells = cells[cells["model"] == model]
    rows = {(r["scene"], r["label"]): r for r in _rows_of(results, model)}
    seeded = bool(len(cells)) and cells.groupby(["scene", "label"])["seed"].nunique().max() > 1
    records = []
    for (scene, label), g in cells.groupby(["scene", "label"], sort=False):
        first, by_metric = _seed_cells(g)
        n = _steps(results, scene)
        done = first["status"] == "done"
        data = {"Scene": SCENE_LABEL[scene], "Model": label, "n": _int_or_none(n)}
        shown = {"Scene": SCENE_LABEL[scene], "Model": label, "n": str(n) if n is not None else "?"}
        for m, head in metrics:
            mean, sd, n_seeds = by_metric.get(m, (float("nan"), float("nan"), 0))
            data[head] = mean if done else float("nan")
            spread = f" ± {fmt(sd)}" if n_seeds > 1 and done else ""
            shown[head] = first["status"] if not done else fmt(data[head]) + spread + _flag(first)
            if seeded:
                data[f"{head} sd"] = sd if done else float("nan")
        # a diverged run's MSE_n covers fewer steps than the reference: no ratio
        skill = None if _flag(first) else mse_over_still(rows.get((scene, label)))
        data[STILL_HEAD] = skill if skill is not None and done else float("nan")
        shown[STILL_HEAD] = f"{skill:.2f}" if skill is not None and done else "—"
        data.update(
            {
                "status": first["status"],
                "diverged": _int_or_none(first["n_diverged"]),
                "trajectories": _int_or_none(first["n_trajectories"]),
                "first diverged step": _int_or_none(first["first_diverged"]),
            }
        )
        if seeded:
            data["seeds"] = int(g["seed"].nunique())
        records.append((data, shown))
    heads = ["Scene", "Model", "n", *[h for _, h in metrics], STILL_HEAD]
    extra = [*[f"{h} sd" for _, h in metrics], "seeds"] if seeded else []
    data, display = frames(
        records, [*heads, "status", "diverged", "trajectories", "first diverged step", *extra], heads
    )
    table_name, table_title = model_table_id(model)
    seeds_note = (
        " With several training seeds per model: the mean over seeds of those means ± the standard deviation "
        "over seeds; diverged counts the trajectories of every seed."
        if seeded
        else ""
    )
    return Table(
        name or table_name,
        title or f"{table_title}: {model_label(model)} at preset `{results['preset']}`",
        data,
        display,
        "Means over the test trajectories of the time means over the n rollout steps of the preset "
        "(MSE_n; the paper's MSE_400 at paper scale); MSE over all particles and dimensions, E_kin "
        "without the 1/2 (as the paper)." + seeds_note + momentum_note(results) + " " + STILL_NOTE,
    )


STILL_HEAD = "MSE_n / still"
STILL_NOTE = (
    "MSE_n / still: the MSE_n over that of leaving every particle at its last input position on the "
    "same test chunks (not in the paper): near 1, the model has not learnt the flow and its ratios to "
    "other variants say little; '—' where a trajectory diverged (its MSE_n covers fewer steps), the run did "
    "not finish, or the run store predates the reference."
)


def mse_over_still(row: dict[str, Any] | None) -> float | None:
    """A result row's MSE_n over the standing-still MSE of its test chunks (None if either is
    missing); with several training seeds, the mean over them (None if one is missing)."""
    if row and row.get("replicates"):
        each = [_mse_over_still_one(r) for r in replicate_runs(row)]
        return None if any(v is None for v in each) else sum(each) / len(each)
    return _mse_over_still_one(row)


def _mse_over_still_one(row: dict[str, Any] | None) -> float | None:
    s = (row or {}).get("summary") or {}
    mse, still = (s.get("metrics") or {}).get("mse", {}).get("mean"), s.get("still_mse")
    if mse is None or not still or not math.isfinite(mse) or not math.isfinite(still):
        return None
    return mse / still


def _steps(results: dict[str, Any], scene: str) -> int | None:
    """The scene's rollout horizon at this preset (results of an older run store: from its rows)."""
    if scene in results.get("n_steps", {}):
        return int(results["n_steps"][scene])
    for r in results["rows"]:
        if r["scene"] == scene and r.get("summary"):
            return int(r["summary"]["n_steps"])
    return None


def grid_edges(trace: list[dict[str, Any]], p: dict[str, Any] | None) -> str:
    """Where a choice sits on the edge of its tuning grid (a value beyond it was never tried)."""
    if not p:
        return "—"
    notes = []
    for step, name, label in (("alpha", "alpha", "α"), ("loops", "loops", "loops")):
        grid = sorted({e["relax"][name] for e in trace if e["step"] == step})
        if len(grid) > 1 and p[name] == grid[-1]:
            notes.append(f"{label} = top of grid")
        elif len(grid) > 1 and p[name] == grid[0] and step == "alpha":
            notes.append(f"{label} = bottom of grid")
    return ", ".join(notes) or "—"


def _alpha_limit_value(text: str | None) -> float | None:
    """The number at the start of Table 3's "largest surviving α" ("0.06 (none tried diverged)")."""
    try:
        return float(str(text).split()[0])
    except (ValueError, IndexError):
        return None


def momentum_note(results: dict[str, Any]) -> str:
    """The sentences naming the scenes relaxed without momentum and those relaxed against completed
    walls, '' where none is."""
    out = ""
    names = results.get("relax_without_momentum") or []
    if names:
        out += (
            f" Relaxed without momentum ({', '.join(SCENE_LABEL.get(s, s) for s in names)}): the relaxation moves "
            "the whole input window, so its displacement does not become velocity (the authors' code carries it; "
            "docs/verdict.md)."
        )
    walls = results.get("relax_complete_walls") or []
    if walls:
        out += (
            f" Relaxed against completed walls ({', '.join(SCENE_LABEL.get(s, s) for s in walls)}): the tank's wall "
            "layers the dataset leaves out are rebuilt for the relaxation, three as the solver had (the authors' "
            "code relaxes against the one stored layer; docs/verdict.md)."
        )
    return out


def table3(results: dict[str, Any]) -> Table:
    margin = results.get("alpha_margin", 1.0)
    without = set(results.get("relax_without_momentum") or [])
    completed = set(results.get("relax_complete_walls") or [])
    records = []
    for t in results["tuning"]:
        p, nu = t["p"], t["nu"]
        paper = TABLE3.get(t["scene"])
        paper_s = f"{paper[0]} / {paper[1]} / {paper[2] if paper[2] else '—'}" if paper else ""
        tuned_on = model_label(t["model"]) + ("_g" if t["variant"] == "g" else "")
        edges = grid_edges(t.get("trace", []), p)
        data = {
            "Scene": SCENE_LABEL[t["scene"]],
            "Tuned on": tuned_on,
            "loops": p["loops"] if p else None,
            "α": p["alpha"] if p else None,
            "β": nu["beta"] if nu else None,
            "paper loops": paper[0] if paper else None,
            "paper α": paper[1] if paper else None,
            "paper β": paper[2] if paper else None,
            "stability margin": t.get("margin") or "",
            "largest surviving α (1 loop)": _alpha_limit_value(t.get("alpha_limit")),
            "largest surviving α, note": t.get("alpha_limit") or "",
            "metric guard": t.get("guard") or "",
            "viscous step": t["nu_reason"],
            "grid edge": "" if edges == "—" else edges,
        }
        if without:
            data["momentum"] = "removed" if t["scene"] in without else "carried"
        if completed:
            data["walls"] = "completed" if t["scene"] in completed else "as stored"
        shown = {
            "Scene": SCENE_LABEL[t["scene"]],
            "Tuned on": tuned_on,
            "loops": p["loops"] if p else "—",
            "α": f"{p['alpha']:g}" if p else "—",
            "β": f"{nu['beta']:g}" if nu else "—",
            "paper (loops / α / β)": paper_s,
            "stability margin": t.get("margin") or "—",
            "largest surviving α (1 loop)": t.get("alpha_limit") or "—",
            "metric guard": t.get("guard") or "—",
            "viscous step": t["nu_reason"],
            "grid edge": edges,
        }
        if without:
            shown["momentum"] = data["momentum"]
        if completed:
            shown["walls"] = data["walls"]
        records.append((data, shown))
    data, display = frames(
        records,
        [
            "Scene",
            "Tuned on",
            "loops",
            "α",
            "β",
            "paper loops",
            "paper α",
            "paper β",
            "stability margin",
            "largest surviving α (1 loop)",
            "largest surviving α, note",
            "metric guard",
            "viscous step",
            "grid edge",
            *(["momentum"] if without else []),
            *(["walls"] if completed else []),
        ],
        [
            "Scene",
            "Tuned on",
            "loops",
            "α",
            "β",
            "paper (loops / α / β)",
            "stability margin",
            "largest surviving α (1 loop)",
            "metric guard",
            "viscous step",
            "grid edge",
            *(["momentum"] if without else []),
            *(["walls"] if completed else []),
        ],
    )
    models = ", ".join(model_label(m) for m in results["tune_models"])
    return Table(
        "table3",
        f"Table 3: relaxation parameters chosen by the three-step recipe (tuned on {models})",
        data,
        display,
        "Selection on the validation split by the mean of log10(MSE, Sinkhorn, MSE_Ekin); "
        "diverged configurations excluded. Models not tuned reuse these values, as the paper. "
        f"Stability margin: the choice's loops at {margin:g}x its α kept every validation rollout alive "
        "too (probes beyond the grid are run for this, never chosen); 'not met' where no surviving "
        "configuration has that margin. Largest surviving α: every α up to it, at 1 loop, kept the "
        "validation rollouts alive, the stability limit as the validation split shows it. "
        + (
            f"Metric guard: no configuration whose validation MSE, Sinkhorn or MSE_Ekin is above "
            f"{results['metric_guard']:g}x the unrelaxed model's is chosen (the score alone would trade "
            "one metric for another); the column names those it excluded. "
            if results.get("metric_guard")
            else "No metric guard (the paper's recipe). "
        )
        + "Grid edge: the choice is the largest (or smallest) value tried, so one beyond the grid "
        "may score better; widen the preset's grid in experiments/benchmark.yaml to find out." + momentum_note(results),
    )


def table4(results: dict[str, Any]) -> Table:
    by = {}
    for t in results["timing"]:
        by.setdefault((t["scene"], t["model"]), {})[t["loops"]] = t["timing"]
    loops = sorted({t["loops"] for t in results["timing"]})
    records = []
    for (scene, model), per in by.items():
        gt = results["solver_ms_per_frame"].get(scene)
        times = []
        for n in loops:
            tm = per.get(n)
            times.append(tm["step_s_median"] * 1e3 if tm and tm.get("step_s_median") else None)
        t0 = times[0] if loops and loops[0] == 0 else None
        factors = [f"{t / t0:.2f}x" if t and t0 else "n/a" for t in times]
        shares = [
            per[n]["relax_share"] if per.get(n) and per[n].get("relax_share") is not None else None for n in loops
        ]
        paper = TABLE4.get((scene, model))
        data = {"Scene": SCENE_LABEL[scene], "Model": model_label(model), "t_gt [ms]": gt}
        shown = {"Scene": SCENE_LABEL[scene], "Model": model_label(model), "t_gt [ms]": f"{gt:.1f}" if gt else "n/a"}
        for n, t, f, sh in zip(loops, times, factors, shares):
            data[f"t_l={n} [ms]"] = t
            data[f"relaxation share l={n}"] = sh
            shown[f"t_l={n} [ms]"] = (
                f"{t:.2f} ({f}, relax {100 * sh:.0f}%)" if t and sh is not None else (f"{t:.2f} ({f})" if t else "n/a")
            )
        data["speed-up t_gt/t_l=0"] = gt / t0 if gt and t0 else None
        shown["speed-up t_gt/t_l=0"] = f"{gt / t0:.1f}x" if gt and t0 else "n/a"
        data["paper GPU t_gt [ms]"] = paper[0] if paper else None
        for n, v in zip((0, 1, 3, 5), paper[1] if paper else ()):
            data[f"paper GPU t_l={n} [ms]"] = v
        shown["paper GPU: t_gt / t_l"] = f"{paper[0]:g} / " + ", ".join(f"{v:g}" for v in paper[1]) if paper else ""
        records.append((data, shown))
    heads = [
        "Scene",
        "Model",
        "t_gt [ms]",
        *[f"t_l={n} [ms]" for n in loops],
        "speed-up t_gt/t_l=0",
        "paper GPU: t_gt / t_l",
    ]
    data, display = frames(records, display_columns=heads)
    return Table(
        "table4",
        f"Table 4: time per rollout step on this machine (preset `{results['preset']}`)",
        data,
        display,
        "t_gt: the ground-truth SPH solver for one stored frame (write_every steps, float64; the median of "
        f"{solver_timing.REPEATS} timings of {solver_timing.FRAMES} frames). t_l: median "
        "wall time of one learned step (model + integration + l relaxation loops, alpha=0.001) after compilation; "
        "in brackets the factor over l=0 and the relaxation's share."
        + (
            ""
            if records
            else f" No timing in this chain: Table 4 times {', '.join(SCENE_LABEL[s] for s in TIMING_SCENES)}, "
            "which it did not run (add it with --scenes)."
        ),
    )


BASE_STILL_HEAD = "baseline MSE_n / still"


def _first_diverged(row: dict[str, Any] | None) -> int | None:
    """The earliest diverged step over the row's runs (every training seed), None if all held."""
    steps = []
    for run in replicate_runs(row) if row else []:
        d = ((run.get("summary") or {}).get("metrics") or {}).get("diverged") or {}
        if d.get("count"):
            steps.append(first_diverged_step(d))
    return min(steps) if steps else None


def _row_divergence_flag(row: dict[str, Any] | None) -> str:
    """divergence_flag over every seed's run: the earliest step, diverged of all trajectories."""
    runs = replicate_runs(row) if row else []
    if len(runs) <= 1:
        return divergence_flag((row or {}).get("summary"))
    count = total = 0
    for run in runs:
        d = ((run.get("summary") or {}).get("metrics") or {}).get("diverged") or {}
        count += d.get("count") or 0
        total += d.get("n_trajectories") or 0
    return f" diverged@{_first_diverged(row)} ({count}/{total})" if count else ""


def _per_trajectory(row: dict[str, Any] | None, metric: str) -> list[float | None]:
    return list(((((row or {}).get("summary") or {}).get("metrics") or {}).get(metric) or {}).get("values") or [])


def _per_seed(row: dict[str, Any] | None, metric: str) -> dict[int, float | None]:
    """{seed: the seed's mean over test trajectories} of one table row."""
    out = {}
    for run in replicate_runs(row) if row else []:
        out[run["seed"]] = (((run.get("summary") or {}).get("metrics") or {}).get(metric) or {}).get("mean")
    return out


def replicate_log_ratios(
    variant: dict[str, Any] | None, baseline: dict[str, Any] | None, metric: str
) -> tuple[list[float], str]:
    """(our log ratios variant / baseline, what they are): per training seed both rows share when
    there are two or more (the training's spread), else per test trajectory of the one seed."""
    v, b = _per_seed(variant, metric), _per_seed(baseline, metric)
    common = sorted(set(v) & set(b))
    if len(common) > 1:
        return verdict_rule.paired_log_ratios([v[k] for k in common], [b[k] for k in common]), "seeds"
    return verdict_rule.paired_log_ratios(
        _per_trajectory(variant, metric), _per_trajectory(baseline, metric)
    ), "trajectories"


def _seed_mean(row: dict[str, Any] | None, metric: str) -> float | None:
    """The row's mean over its seeds of each seed's mean (None where one is missing or not finite)."""
    values = list(_per_seed(row, metric).values())
    if not values or any(x is None or not math.isfinite(x) for x in values):
        return None
    return sum(values) / len(values)


# the paper's findings, each a set of (variant label suffix, metric, scenes) cells of paper_vs_ours
FINDINGS = (
    (
        "the relaxation lowers the Sinkhorn divergence",
        lambda label, metric, scene: "p" in _suffix(label) and metric == "sinkhorn",
    ),
    ("the relaxation lowers the E_kin error", lambda label, metric, scene: "p" in _suffix(label) and metric == "ekin"),
    (
        "`_g` lowers the E_kin error on the forced scenes",
        lambda label, metric, scene: _suffix(label) == ["g"] and metric == "ekin",
    ),
)


def _suffix(label: str) -> list[str]:
    """'GNS_g,p,ν' -> ['g', 'p', 'ν']."""
    return label.split("_", 1)[1].split(",") if "_" in label else []


def finding_summary(cells: list[dict[str, Any]]) -> list[str]:
    """One line per finding: how many of its judged cells reproduce the paper, with the cells."""
    lines = []
    for name, member in FINDINGS:
        mine = [c for c in cells if member(c["label"], c["metric"], c["scene"])]
        judged = [c for c in mine if verdict_rule.is_judged(c["verdict"])]
        hits = [c for c in judged if verdict_rule.is_reproduced(c["verdict"])]
        listed = "; ".join(
            f"{SCENE_LABEL[c['scene']]} {c['ratio']}: {c['verdict']}"
            + (f", {c['held']:.2g}x over the steps both held" if c.get("held") is not None else "")
            for c in judged
        )
        lines.append(f"{name}: {len(hits)} of {len(judged)} reproduced" + (f" ({listed})" if listed else ""))
    alive = {}
    for c in cells:
        if "p" in _suffix(c["label"]) and "stability" in c["verdict"]:
            alive[(c["scene"], c["ratio"])] = c["verdict"]
    kept = sum(v == "reproduced (stability)" for v in alive.values())
    lines.append(
        f"the relaxation keeps rollouts alive: {kept} of {len(alive)} pairs with a divergence"
        + (" (" + "; ".join(f"{SCENE_LABEL[s]} {r}: {v}" for (s, r), v in alive.items()) + ")" if alive else "")
    )
    return lines


HELD_HEAD = "ours, steps both held"


def _ratio_text(x: float) -> str:
    """Two decimals, and two significant digits below 0.1: a 1000x effect is 0.001, not 0.00."""
    return f"{x:.2f}" if abs(x) >= 0.1 else f"{x:.2g}"


def _held_cell(window: tuple[float, list[float], list[int]] | None) -> str:
    if window is None:
        return ""
    ratio, (lo, hi), lasts = window
    seeds = f" ({lo:.2g}-{hi:.2g})" if len(lasts) > 1 else ""
    return f"{ratio:.2g}{seeds}, to {', '.join(str(k) for k in lasts)}"


def ratio_table(results: dict[str, Any]) -> Table:
    """variant / baseline per metric, the paper's next to ours, and the verdict of docs/verdict.md
    (with the single-run rule of earlier releases beside it)."""
    records, counts, paper_counts, old_counts, cells, levels = [], {}, {}, {}, [], set()
    held = {(w["scene"], w["label"], w["base_label"]): w for w in results.get("common_windows") or []}
    for model in results["models"]:
        paper = paper_values(model)
        ours = {(r["scene"], r["label"]): r for r in _rows_of(results, model)}
        base_label = model_label(model)
        for (scene, label), values in paper.items():
            if label == base_label or scene not in results["scenes"]:
                continue
            pb = paper.get((scene, base_label))
            ob = ours.get((scene, base_label))
            g_row = ours.get((scene, f"{base_label}_g")) if "g" in _suffix(label) else None
            setting_label = label + PAPER_SETTING_SUFFIX
            for our_label in (label, setting_label):
                at_paper = our_label == setting_label
                ov = ours.get((scene, our_label))
                if at_paper and ov is None:
                    continue  # no row at the paper's setting (the preset has none, or another beta)
                for (metric, head), pv, pbv in zip(TABLE_METRICS, values, pb):
                    p_ratio = pv / pbv
                    o_ratio = None
                    if ob and ov and ob.get("summary") and ov.get("summary"):
                        a, b = _seed_mean(ov, metric), _seed_mean(ob, metric)
                        if a is not None and b:
                            o_ratio = a / b
                    variant_flag = _row_divergence_flag(ov)
                    base_flag = _row_divergence_flag(ob)
                    flag = variant_flag + (f" (baseline{base_flag})" if base_flag else "")
                    old = (
                        finding_verdict(p_ratio, o_ratio, bool(flag))
                        if o_ratio is not None
                        else ("not run" if ov is None else "n/a")
                    )
                    old_category = (
                        "paper: no change" if old.startswith("paper: no change") else old.split(":")[0].split(" (")[0]
                    )
                    if not at_paper:
                        old_counts[old_category] = old_counts.get(old_category, 0) + 1
                    skill = None if base_flag else mse_over_still(ob)
                    g_skill = mse_over_still(g_row) if g_row is not None else None
                    replicates, level = replicate_log_ratios(ov, ob, metric)
                    levels.add(level)
                    comparison = verdict_rule.Comparison(
                        paper_ratio=p_ratio,
                        log_ratios=replicates,
                        variant_diverged_at=_first_diverged(ov),
                        baseline_diverged_at=_first_diverged(ob),
                        baseline_skill=skill,
                        g_skill_ratio=g_skill / skill if g_skill is not None and skill else None,
                    )
                    without_nu = our_label.replace(",ν", "")
                    if ov is None and "ν" in _suffix(label) and ours.get((scene, without_nu)) is not None:
                        verdict = verdict_rule.NOT_CHOSEN  # the tuning dropped ν: the _p row stands for it
                    elif ov is None or not (ov.get("summary") and ob and ob.get("summary")):
                        verdict = "not run"
                    else:
                        verdict = verdict_rule.judge(comparison)
                    tally = paper_counts if at_paper else counts
                    tally[verdict] = tally.get(verdict, 0) + 1
                    steps = ""
                    window = None  # our ratio over the steps both sides held, where one diverged
                    if "stability" in verdict or "both diverged" in verdict:
                        steps = f" (variant {_first_diverged(ov) or 'held'}, baseline {_first_diverged(ob) or 'held'})"
                        w = held.get((scene, our_label, base_label))
                        if w is not None and w["ratio"].get(metric) is not None:
                            window = (w["ratio"][metric], w["range"][metric], [e["last"] for e in w["seeds"]])
                    if not at_paper:  # the findings are about the tuned rows
                        cells.append(
                            {
                                "scene": scene,
                                "label": label,
                                "metric": metric,
                                "ratio": f"{label} / {base_label}",
                                "verdict": verdict,
                                "held": window[0] if window else None,
                            }
                        )
                    spread = comparison.spread
                    data = {
                        "Scene": SCENE_LABEL[scene],
                        "Ratio": f"{our_label} / {base_label}",
                        "Metric": head,
                        "paper": p_ratio,
                        "ours": o_ratio,
                        "spread (log10)": spread if spread is not None else float("nan"),
                        "replicates": len(replicates),
                        "verdict": verdict,
                        "single-run rule": old_category,
                        HELD_HEAD: window[0] if window else float("nan"),
                        "variant diverged": bool(variant_flag),
                        "baseline diverged": bool(base_flag),
                        BASE_STILL_HEAD: skill if skill is not None else float("nan"),
                    }
                    shown = {
                        "Scene": SCENE_LABEL[scene],
                        "Ratio": f"{our_label} / {base_label}",
                        "Metric": head,
                        "paper": _ratio_text(p_ratio),
                        "ours": _ratio_text(o_ratio) if o_ratio is not None else "n/a",
                        "spread (log10)": f"{spread:.2f} ({len(replicates)})"
                        if spread is not None
                        else f"— ({len(replicates)})",
                        "verdict": verdict + steps,
                        "single-run rule": old + flag,
                        HELD_HEAD: _held_cell(window),
                        BASE_STILL_HEAD: f"{skill:.2f}" if skill is not None else "—",
                    }
                    records.append((data, shown))
    shown_columns = [
        *("Scene", "Ratio", "Metric", "paper", "ours", "spread (log10)", "verdict", "single-run rule"),
        *(BASE_STILL_HEAD, HELD_HEAD),
    ]
    data_columns = [*shown_columns[:6], "replicates", *shown_columns[6:], "variant diverged", "baseline diverged"]
    data, display = frames(records, data_columns, shown_columns)
    findings = finding_summary(cells)
    return Table(
        "paper_vs_ours",
        "The paper's findings at this scale: ratio variant / baseline per metric",
        data,
        display,
        "Below 1: the variant improves on the baseline. The verdict follows docs/verdict.md: paper "
        "effects of at least 2x are judged for direction and size, the paper's no-change cells (within "
        "10%) with the same 2x band, effects between 1.1x and 2x are 'below resolution'; our ratio's "
        + (
            "replicates are the training seeds, each seed's variant paired with the same seed's baseline "
            if "seeds" in levels
            else "replicates are the test trajectories paired with the baseline's (one training seed per model) "
        )
        + "(spread: their standard deviation in log10, and how many); a baseline that diverges where the "
        "variant holds reproduces the stability claim; 'inconclusive' where the baseline has not learnt "
        f"the flow (MSE_n / still > {verdict_rule.NOT_LEARNT:g}), a _g training is {verdict_rule.G_WEAKER:g}x "
        "weaker than its baseline (MSE_n / still), or there is one replicate. Counts: "
        + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none")
        + (
            ". At the paper's own Table 3 setting (rows '(paper's setting)', not in the counts above): "
            + ", ".join(f"{k} {v}" for k, v in sorted(paper_counts.items()))
            if paper_counts
            else ""
        )
        + ". Single-run rule (earlier releases: one run, any size of effect, diverged pairs left out): "
        + (", ".join(f"{k} {v}" for k, v in sorted(old_counts.items())) or "none")
        + ". baseline MSE_n / still: the baseline's MSE_n over that of leaving every particle at its "
        f"last input position. {HELD_HEAD} (where either side diverged, not part of the verdict): our ratio "
        "of the time means over rollout steps 1 to the pair's first diverged step less one, the geometric "
        "mean over seeds (their range in brackets), then the last step compared per seed.",
        summary=findings,
    )


NO_CHANGE = math.log10(1.1)


def finding_verdict(paper_ratio: float, our_ratio: float, diverged: bool = False) -> str:
    """Whether our ratio variant/baseline reproduces the paper's, in direction and (log) size."""
    if diverged:
        return "diverged: not compared"
    lp, lo = math.log10(paper_ratio), math.log10(max(our_ratio, 1e-300))
    if abs(lp) < NO_CHANGE:
        return "paper: no change; ours " + ("same" if abs(lo) < NO_CHANGE else ("lower" if lo < 0 else "higher"))
    if abs(lo) < NO_CHANGE or (lo < 0) != (lp < 0):
        return "NOT reproduced"
    return "reproduced" if abs(lo) >= 0.5 * abs(lp) else "weaker (same direction, less than half the size)"


def pareto_table(results: dict[str, Any]) -> Table:
    """Every tuning configuration (validation split): time per step and the selection score, the
    Pareto front (no other configuration both faster and better) marked."""
    records = []
    for t in results["tuning"]:
        pts = [
            (e["step_s"], e["score"], e)
            for e in t["trace"]
            if e.get("step_s") is not None and e.get("score") is not None and math.isfinite(e["score"])
        ]
        front = pareto_front([(a, b) for a, b, _ in pts])
        model = model_label(t["model"]) + ("_g" if t["variant"] == "g" else "")
        for k, (time_s, score, e) in enumerate(pts):
            r = e["relax"]
            label = (
                "none"
                if not r["loops"]
                else f"l={r['loops']} α={r['alpha']:g}" + (f" β={r['beta']:g}" if r["beta"] else "")
            )
            data = {
                "Scene": SCENE_LABEL[t["scene"]],
                "Model": model,
                "tuning step": e["step"],
                "loops": r["loops"],
                "α": r["alpha"],
                "β": r["beta"],
                "ms / step": time_s * 1e3,
                "geo-mean(MSE, Sinkhorn, MSE_Ekin)": 10**score,
                "Pareto": k in front,
            }
            shown = {
                "Scene": SCENE_LABEL[t["scene"]],
                "Model": model,
                "tuning step": e["step"],
                "relaxation": label,
                "ms / step": f"{time_s * 1e3:.2f}",
                "geo-mean(MSE, Sinkhorn, MSE_Ekin)": f"{10**score:.2e}",
                "Pareto": "yes" if k in front else "",
            }
            records.append((data, shown))
    data, display = frames(
        records,
        [
            "Scene",
            "Model",
            "tuning step",
            "loops",
            "α",
            "β",
            "ms / step",
            "geo-mean(MSE, Sinkhorn, MSE_Ekin)",
            "Pareto",
        ],
        ["Scene", "Model", "tuning step", "relaxation", "ms / step", "geo-mean(MSE, Sinkhorn, MSE_Ekin)", "Pareto"],
    )
    return Table(
        "error_vs_time",
        "Error against run time (validation split, every tuning configuration)",
        data,
        display,
        "Pareto: no other configuration of the same chain is both faster and more accurate.",
    )


def pareto_front(points: Sequence[tuple[float, float]]) -> set[int]:
    """Indices of the points (time, error) not dominated by another (<= both, < one)."""
    front = set()
    for i, (t, e) in enumerate(points):
        dominated = any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i)
        if not dominated:
            front.add(i)
    return front


def training_table(results: dict[str, Any]) -> Table:
    """Per training: steps, wall time, best validation MSE, and whether its validation rollouts
    (no relaxation) hold the preset's test horizon."""
    records = []
    for t in results.get("trainings", []):
        n, d = t.get("valid_trajectories"), t.get("valid_diverged")
        alive = (
            "n/a"
            if n is None or d is None
            else f"{n - d}/{n}" + (f" (first diverged@{t['valid_first_diverged']})" if d else "")
        )
        best = "n/a" if t.get("best_val_loss") is None else f"{fmt(t['best_val_loss'])} @ {t['best_step']}"
        model = t["architecture"] + ("_g" if t["variant"] == "g" else "")
        wall = t.get("train_wall_s")
        data = {
            "Scene": SCENE_LABEL[t["scene"]],
            "Model": model,
            "status": t.get("status"),
            "steps": t.get("steps"),
            "wall [s]": wall,
            "best validation MSE": t.get("best_val_loss"),
            "best step": t.get("best_step") if t.get("best_val_loss") is not None else None,
            "validation rollouts alive": None if n is None or d is None else n - d,
            "validation rollouts": n,
            "first diverged step": t.get("valid_first_diverged"),
            "horizon": t.get("valid_horizon"),
        }
        shown = {
            "Scene": SCENE_LABEL[t["scene"]],
            "Model": model,
            "steps": t.get("steps") if t.get("steps") is not None else t.get("status", "n/a"),
            "wall [s]": f"{wall:.0f}" if wall is not None else "n/a",
            "best": best,
            "alive": f"{alive} over {t['valid_horizon']}",
        }
        records.append((data, shown))
    k = next((t.get("eval_rollout_steps") for t in results.get("trainings", [])), 20)
    heads = [
        "Scene",
        "Model",
        "steps",
        "wall [s]",
        f"best validation MSE_{k} @ step",
        "validation rollouts alive over the horizon",
    ]
    data, display = frames(
        records,
        [
            "Scene",
            "Model",
            "status",
            "steps",
            "wall [s]",
            "best validation MSE",
            "best step",
            "validation rollouts alive",
            "validation rollouts",
            "first diverged step",
            "horizon",
        ],
        ["Scene", "Model", "steps", "wall [s]", "best", "alive"],
    )
    display.columns = heads
    data = data.rename(columns={"best validation MSE": f"best validation MSE_{k}"})
    return Table(
        "training",
        f"Trainings at preset `{results['preset']}`",
        data,
        display,
        f"Best validation MSE_{k}: the trainer's validation, the mean position MSE over {k}-step rollouts of its "
        "validation chunks, at the step of the kept checkpoint. Alive: the kept model rolled out without "
        "relaxation on the validation split over the test horizon; diverged = non-finite, fluid beyond the "
        "walls, or 100x the true kinetic energy. Wall time on this machine, validation included.",
    )


def seed_spread_table(results: dict[str, Any]) -> Table | None:
    """The coefficient of variation over training seeds (standard deviation / mean of the seeds'
    test means) of every row evaluated on several seeds: how far apart two trainings of one
    recipe land, the yardstick of every ratio between rows. None when no row has two seeds."""
    records = []
    for r in results["rows"]:
        if r.get("status") != "done":
            continue
        data = {"Scene": SCENE_LABEL[r["scene"]], "Model": r["label"]}
        seeds = 0
        for m, head in TABLE_METRICS:
            values = [v for v in _per_seed(r, m).values() if v is not None and math.isfinite(v)]
            seeds = max(seeds, len(values))
            mean = statistics.fmean(values) if values else 0.0
            cv = statistics.stdev(values) / mean if len(values) > 1 and mean else None
            data[f"CV {head}"] = cv
        if seeds < 2:
            continue
        data["seeds"] = seeds
        shown = {k: (f"{v:.2f}" if isinstance(v, float) else ("—" if v is None else str(v))) for k, v in data.items()}
        records.append((data, shown))
    if not records:
        return None
    heads = ["Scene", "Model", "seeds", *[f"CV {h}" for _, h in TABLE_METRICS]]
    data, display = frames(records, heads, heads)
    return Table(
        "seed_spread",
        f"Seed spread: coefficient of variation over training seeds at preset `{results['preset']}`",
        data,
        display,
        "CV = standard deviation over seeds (ddof 1) / mean over seeds of each seed's mean over the test "
        "trajectories (with 2 seeds at most √2, where one seed dominates). The larger it is, the larger a "
        "ratio between two rows must be to say more than another training of the same recipe would.",
    )


def all_tables(results: dict[str, Any]) -> list[Table]:
    tables = [training_table(results)] if results.get("trainings") else []
    for model in results["models"]:
        table_name, table_title = model_table_id(model)
        tables.append(model_table(results, model))
        tables.append(
            model_table(
                results,
                model,
                EXTENDED_METRICS,
                name=f"{table_name}_extended",
                title=f"{table_title} (extended): {model_label(model)}, further metrics",
            )
        )
    spread = seed_spread_table(results)
    tables += [
        *([spread] if spread else []),
        table3(results),
        table4(results),
        ratio_table(results),
        pareto_table(results),
    ]
    return tables


def write_all_tables(results: dict[str, Any], folder: str | Path, which: str = "all") -> list[Path]:
    folder = Path(folder)
    tables = all_tables(results)
    wanted = {
        "1": ("table1", "table1_extended"),
        "2": ("table2", "table2_extended"),
        "3": ("table3",),
        "4": ("table4",),
    }
    if which != "all":
        tables = [t for t in tables if t.name in wanted[which]]
    written = []
    for t in tables:
        written += t.write(folder)
    if which == "all":
        (folder / "tables.md").write_text("\n".join(t.markdown() for t in tables))
        written.append(folder / "tables.md")
    return written
