"""Tables 1-4 (and the extended metrics, the error-time front and paper-vs-ours ratios) from a
pipeline's results.json, as Markdown, CSV and LaTeX in reports/<preset>/.

A value of a run with diverged trajectories carries the flag "diverged@k (n/m)": the earliest
divergence step and how many of the trajectories diverged; its number is the mean over the
trajectories up to their divergence. A run that failed shows "failed"; nothing is shown as NaN.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any, Sequence

from bench.harness.spec import MODEL_LABEL
from bench.reports.paper_numbers import TABLE3, TABLE4, paper_values

# MSE_n: the time mean of the per-step MSE over the n steps the preset rolls out (the paper's
# MSE_400 at paper scale; n is the scene's horizon, given in each row)
TABLE_METRICS = (("mse", "MSE_n"), ("sinkhorn", "Sinkhorn"), ("ekin", "MSE_Ekin"))
EXTENDED_METRICS = (("mse_fluid", "MSE_n (fluid)"), ("rho_mae", "ρ-MAE"), ("dirichlet", "Dirichlet"), ("chamfer", "Chamfer"))
SCENE_LABEL = {"tgv2d": "2D TGV", "rpf2d": "2D RPF", "ldc2d": "2D LDC", "dam2d": "2D DAM", "tgv3d": "3D TGV",
               "rpf3d": "3D RPF", "ldc3d": "3D LDC"}  # fmt: skip


class Table:
    def __init__(self, name: str, title: str, header: Sequence[str], rows: list[Sequence[str]], notes: str = ""):
        self.name, self.title, self.header, self.rows, self.notes = name, title, list(header), rows, notes

    def markdown(self) -> str:
        lines = [f"## {self.title}", "", "| " + " | ".join(self.header) + " |", "|" + "---|" * len(self.header)]
        lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in self.rows]
        if self.notes:
            lines += ["", self.notes]
        return "\n".join(lines) + "\n"

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.header)
        w.writerows(self.rows)
        return buf.getvalue()

    def latex(self) -> str:
        esc = lambda s: str(s).replace("_", r"\_").replace("%", r"\%").replace("ρ", r"$\rho$").replace("ν", r"$\nu$").replace("α", r"$\alpha$").replace("β", r"$\beta$")  # noqa: E731
        lines = [r"\begin{tabular}{" + "l" * len(self.header) + "}", r"\hline", " & ".join(esc(h) for h in self.header) + r" \\", r"\hline"]
        lines += [" & ".join(esc(c) for c in r) + r" \\" for r in self.rows]
        lines += [r"\hline", r"\end{tabular}"]
        return "\n".join(lines) + "\n"

    def write(self, folder: Path) -> list[Path]:
        folder.mkdir(parents=True, exist_ok=True)
        out = []
        for ext, text in (("md", self.markdown()), ("csv", self.csv()), ("tex", self.latex())):
            p = folder / f"{self.name}.{ext}"
            p.write_text(text)
            out.append(p)
        return out


def fmt(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.1e}"


def divergence_flag(summary: dict[str, Any] | None) -> str:
    if not summary:
        return ""
    d = summary["metrics"].get("diverged", {})
    if d.get("count"):
        return f" diverged@{d['first_step']} ({d['count']}/{d['n_trajectories']})"
    return ""


def cell(row: dict[str, Any], metric: str) -> str:
    if row["status"] != "done" or not row.get("summary"):
        return row["status"]
    m = row["summary"]["metrics"].get(metric)
    return fmt(m["mean"] if m else None) + divergence_flag(row["summary"])


def _rows_of(results: dict[str, Any], model: str) -> list[dict[str, Any]]:
    return [r for r in results["rows"] if r["model"] == model]


def model_table(results: dict[str, Any], model: str, metrics=TABLE_METRICS, name=None, title=None) -> Table:
    rows = []
    for r in _rows_of(results, model):
        rows.append([SCENE_LABEL[r["scene"]], r["label"], _steps(results, r["scene"]), *[cell(r, m) for m, _ in metrics]])
    n = {"gns": 1, "segnn": 2}[model]
    return Table(name or f"table{n}", title or f"Table {n}: {MODEL_LABEL[model]} at preset `{results['preset']}`",
                 ["Scene", "Model", "n", *[h for _, h in metrics]], rows,
                 "Means over the test trajectories of the time means over the n rollout steps of the preset "
                 "(MSE_n; the paper's MSE_400 at paper scale); MSE over all particles and dimensions, E_kin "
                 "without the 1/2 (as the paper).")  # fmt: skip


def _steps(results: dict[str, Any], scene: str) -> str:
    """The scene's rollout horizon at this preset (results of an older run store: from its rows)."""
    if scene in results.get("n_steps", {}):
        return str(results["n_steps"][scene])
    for r in results["rows"]:
        if r["scene"] == scene and r.get("summary"):
            return str(r["summary"]["n_steps"])
    return "?"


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


def table3(results: dict[str, Any]) -> Table:
    margin = results.get("alpha_margin", 1.0)
    rows = []
    for t in results["tuning"]:
        p, nu = t["p"], t["nu"]
        paper = TABLE3.get(t["scene"])
        paper_s = f"{paper[0]} / {paper[1]} / {paper[2] if paper[2] else '—'}" if paper else ""
        rows.append([SCENE_LABEL[t["scene"]], MODEL_LABEL[t["model"]] + ("_g" if t["variant"] == "g" else ""),
                     p["loops"] if p else "—", f"{p['alpha']:g}" if p else "—", f"{nu['beta']:g}" if nu else "—",
                     paper_s, t.get("margin") or "—", t.get("alpha_limit") or "—", t["nu_reason"],
                     grid_edges(t.get("trace", []), p)])  # fmt: skip
    models = ", ".join(MODEL_LABEL[m] for m in results["tune_models"])
    return Table("table3", f"Table 3: relaxation parameters chosen by the three-step recipe (tuned on {models})",
                 ["Scene", "Tuned on", "loops", "α", "β", "paper (loops / α / β)", "stability margin",
                  "largest surviving α (1 loop)", "viscous step", "grid edge"], rows,
                 "Selection on the validation split by the mean of log10(MSE, Sinkhorn, MSE_Ekin); "
                 "diverged configurations excluded. Models not tuned reuse these values, as the paper. "
                 f"Stability margin: the choice's loops at {margin:g}x its α kept every validation rollout alive "
                 "too (probes beyond the grid are run for this, never chosen); 'not met' where no surviving "
                 "configuration has that margin. Largest surviving α: every α up to it, at 1 loop, kept the "
                 "validation rollouts alive, the stability limit as the validation split shows it. "
                 "Grid edge: the choice is the largest (or smallest) value tried, so one beyond the grid "
                 "may score better; widen the preset's grid in experiments/benchmark.yaml to find out.")  # fmt: skip


def table4(results: dict[str, Any]) -> Table:
    by = {}
    for t in results["timing"]:
        by.setdefault((t["scene"], t["model"]), {})[t["loops"]] = t["timing"]
    loops = sorted({t["loops"] for t in results["timing"]})
    rows = []
    for (scene, model), per in by.items():
        gt = results["solver_ms_per_frame"].get(scene)
        times = []
        for n in loops:
            tm = per.get(n)
            times.append(tm["step_s_median"] * 1e3 if tm and tm.get("step_s_median") else None)
        t0 = times[0] if loops and loops[0] == 0 else None
        factors = [f"{t / t0:.2f}x" if t and t0 else "n/a" for t in times]
        share = [f"{100 * per[n]['relax_share']:.0f}%" if per.get(n) and per[n].get("relax_share") is not None else "n/a" for n in loops]
        paper = TABLE4.get((scene, model))
        rows.append([SCENE_LABEL[scene], MODEL_LABEL[model], f"{gt:.1f}" if gt else "n/a",
                     *[f"{t:.2f} ({f}, relax {s})" if t else "n/a" for t, f, s in zip(times, factors, share)],
                     f"{gt / t0:.1f}x" if gt and t0 else "n/a",
                     f"{paper[0]:g} / " + ", ".join(f"{v:g}" for v in paper[1]) if paper else ""])  # fmt: skip
    return Table("table4", f"Table 4: time per rollout step on this machine (preset `{results['preset']}`)",
                 ["Scene", "Model", "t_gt [ms]", *[f"t_l={n} [ms]" for n in loops], "speed-up t_gt/t_l=0", "paper GPU: t_gt / t_l"],
                 rows, "t_gt: the ground-truth SPH solver for one stored frame (write_every steps, float64). t_l: median "
                 "wall time of one learned step (model + integration + l relaxation loops, alpha=0.001) after compilation; "
                 "in brackets the factor over l=0 and the relaxation's share.")  # fmt: skip


def ratio_table(results: dict[str, Any]) -> Table:
    """variant / baseline per metric, the paper's next to ours, and whether the direction agrees."""
    rows, counts = [], {}
    for model in results["models"]:
        paper = paper_values(model)
        ours = {(r["scene"], r["label"]): r for r in _rows_of(results, model)}
        base_label = MODEL_LABEL[model]
        for (scene, label), values in paper.items():
            if label == base_label or scene not in results["scenes"]:
                continue
            pb = paper.get((scene, base_label))
            ob, ov = ours.get((scene, base_label)), ours.get((scene, label))
            for (metric, head), pv, pbv in zip(TABLE_METRICS, values, pb):
                p_ratio = pv / pbv
                o_ratio = None
                if ob and ov and ob.get("summary") and ov.get("summary"):
                    a = ov["summary"]["metrics"].get(metric, {}).get("mean")
                    b = ob["summary"]["metrics"].get(metric, {}).get("mean")
                    if a is not None and b and math.isfinite(a) and math.isfinite(b):
                        o_ratio = a / b
                flag = divergence_flag(ov.get("summary")) if ov else ""
                base_flag = divergence_flag(ob.get("summary")) if ob else ""
                flag += f" (baseline{base_flag})" if base_flag else ""
                verdict = finding_verdict(p_ratio, o_ratio, bool(flag)) if o_ratio is not None else ("not run" if ov is None else "n/a")
                category = "paper: no change" if verdict.startswith("paper: no change") else verdict.split(":")[0].split(" (")[0]
                counts[category] = counts.get(category, 0) + 1
                rows.append([SCENE_LABEL[scene], f"{label} / {base_label}", head, f"{p_ratio:.2f}",
                             f"{o_ratio:.2f}" if o_ratio is not None else "n/a", verdict + flag])  # fmt: skip
    return Table("paper_vs_ours", "The paper's findings at this scale: ratio variant / baseline per metric",
                 ["Scene", "Ratio", "Metric", "paper", "ours", "verdict"], rows,
                 "Below 1: the variant improves on the baseline. A change of less than 10% counts as no change. "
                 "'reproduced': the paper's direction with at least half its size in log scale; 'weaker': the "
                 "paper's direction, less than half its size; 'NOT reproduced': no change or the other way; "
                 "'diverged': a rollout of the variant or the baseline diverged, so the means cover different "
                 "steps and are not compared. Counts: "
                 + (", ".join(f"{k} {v}" for k, v in sorted(counts.items())) or "none") + ".")  # fmt: skip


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
    rows = []
    for t in results["tuning"]:
        pts = [(e["step_s"], e["score"], e) for e in t["trace"]
               if e.get("step_s") is not None and e.get("score") is not None and math.isfinite(e["score"])]  # fmt: skip
        front = pareto_front([(a, b) for a, b, _ in pts])
        for k, (time_s, score, e) in enumerate(pts):
            r = e["relax"]
            label = "none" if not r["loops"] else f"l={r['loops']} α={r['alpha']:g}" + (f" β={r['beta']:g}" if r["beta"] else "")
            rows.append([SCENE_LABEL[t["scene"]], MODEL_LABEL[t["model"]] + ("_g" if t["variant"] == "g" else ""),
                         e["step"], label, f"{time_s * 1e3:.2f}", f"{10 ** score:.2e}", "yes" if k in front else ""])  # fmt: skip
    return Table("error_vs_time", "Error against run time (validation split, every tuning configuration)",
                 ["Scene", "Model", "tuning step", "relaxation", "ms / step", "geo-mean(MSE, Sinkhorn, MSE_Ekin)", "Pareto"],
                 rows, "Pareto: no other configuration of the same chain is both faster and more accurate.")  # fmt: skip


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
    rows = []
    for t in results.get("trainings", []):
        n, d = t.get("valid_trajectories"), t.get("valid_diverged")
        alive = "n/a" if n is None or d is None else f"{n - d}/{n}" + (f" (first diverged@{t['valid_first_diverged']})" if d else "")
        best = "n/a" if t.get("best_val_loss") is None else f"{fmt(t['best_val_loss'])} @ {t['best_step']}"
        rows.append([SCENE_LABEL[t["scene"]], t["architecture"] + ("_g" if t["variant"] == "g" else ""),
                     t.get("steps") if t.get("steps") is not None else t.get("status", "n/a"),
                     f"{t['train_wall_s']:.0f}" if t.get("train_wall_s") is not None else "n/a", best,
                     f"{alive} over {t['valid_horizon']}"])  # fmt: skip
    k = next((t.get("eval_rollout_steps") for t in results.get("trainings", [])), 20)
    return Table("training", f"Trainings at preset `{results['preset']}`",
                 ["Scene", "Model", "steps", "wall [s]", f"best validation MSE_{k} @ step",
                  "validation rollouts alive over the horizon"], rows,
                 f"Best validation MSE_{k}: the trainer's validation, the mean position MSE over {k}-step rollouts of its "
                 "validation chunks, at the step of the kept checkpoint. Alive: the kept model rolled out without "
                 "relaxation on the validation split over the test horizon; diverged = non-finite, fluid beyond the "
                 "walls, or 100x the true kinetic energy. Wall time on this machine, validation included.")  # fmt: skip


def all_tables(results: dict[str, Any]) -> list[Table]:
    tables = [training_table(results)] if results.get("trainings") else []
    for model in results["models"]:
        n = {"gns": 1, "segnn": 2}[model]
        tables.append(model_table(results, model))
        tables.append(model_table(results, model, EXTENDED_METRICS, name=f"table{n}_extended",
                                  title=f"Table {n} (extended): {MODEL_LABEL[model]}, further metrics"))  # fmt: skip
    tables += [table3(results), table4(results), ratio_table(results), pareto_table(results)]
    return tables


def write_all_tables(results: dict[str, Any], folder: str | Path, which: str = "all") -> list[Path]:
    folder = Path(folder)
    tables = all_tables(results)
    wanted = {"1": ("table1", "table1_extended"), "2": ("table2", "table2_extended"), "3": ("table3",), "4": ("table4",)}
    if which != "all":
        tables = [t for t in tables if t.name in wanted[which]]
    written = []
    for t in tables:
        written += t.write(folder)
    if which == "all":
        (folder / "tables.md").write_text("\n".join(t.markdown() for t in tables))
        written.append(folder / "tables.md")
    return written
