"""The HTML report of a run of `bench run all`: reports/<preset>/index.html and one page per
evaluated run (reports/<preset>/runs/<key>.html), self-contained on disk.

No network: the style sheet and the table-sorting script are inline, every image and video is a
file beside the pages, linked by a relative path, so the folder can be copied or zipped as it is.
The tables are the ones of bench.reports.tables (their `html()`: sortable by a click on a column
head, numbers sorted as numbers, values of diverged runs marked); every figure has a caption that
says what it shows.
"""

from __future__ import annotations

import datetime
import html
import re
import shutil
from pathlib import Path
from typing import Any, Callable

from bench.atomic import atomic_file
from bench.harness.store import RunStore
from bench.metrics.aggregate import first_diverged_step
from bench.models.registry import is_builtin, model_label, model_slug
from bench.reports.stage_times import stage_times_text
from bench.reports.tables import SCENE_LABEL, Table, all_tables, model_table_id

STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; max-width: 1280px;
       padding: 0 1.2rem 3rem; color: #1b1b1b; line-height: 1.45; }
h1 { font-size: 1.5rem; margin-top: 1.2rem; }
h2 { font-size: 1.2rem; margin-top: 2.2rem; border-bottom: 1px solid #ddd; }
nav ul { columns: 3; font-size: 0.9rem; } .meta { color: #555; font-size: 0.9rem; }
.scroll { overflow-x: auto; }
table.sortable { border-collapse: collapse; font-size: 0.85rem; margin: 0.6rem 0; }
table.sortable caption { text-align: left; font-weight: 600; padding: 0.3rem 0; }
table.sortable th, table.sortable td { border: 1px solid #d0d0d0; padding: 0.2rem 0.45rem; text-align: left; }
table.sortable th { background: #f2f2f2; cursor: pointer; user-select: none; white-space: nowrap; }
table.sortable th[aria-sort="ascending"]::after { content: " \\25B2"; }
table.sortable th[aria-sort="descending"]::after { content: " \\25BC"; }
table.sortable tbody tr:nth-child(even) { background: #fafafa; }
td.diverged { background: #fde2e2; color: #8a1010; } td.failed { background: #eee; color: #777; font-style: italic; }
p.notes { font-size: 0.82rem; color: #444; max-width: 95ch; }
figure { margin: 1rem 0; } figure img, figure video { max-width: 100%; border: 1px solid #e3e3e3; }
figcaption { font-size: 0.85rem; color: #444; max-width: 95ch; }
"""

# Click a column head to sort by it (again: the other way). A column whose cells all start with a
# number ("1.4e-02 diverged@33 (2/2)" reads as 0.014) sorts numerically, any other as text.
SORT_SCRIPT = """
document.querySelectorAll("table.sortable").forEach(function (table) {
  table.querySelectorAll("thead th").forEach(function (th, col) {
    th.addEventListener("click", function () {
      var asc = th.getAttribute("aria-sort") !== "ascending";
      table.querySelectorAll("thead th").forEach(function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", asc ? "ascending" : "descending");
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      function key(row) {
        var td = row.cells[col];
        if (!td) return "";
        var x = parseFloat(td.textContent);
        return isNaN(x) ? td.textContent.trim().toLowerCase() : x;
      }
      var keys = rows.map(key);
      var numeric = keys.every(function (k) { return typeof k === "number"; });
      var order = rows.map(function (r, i) { return i; });
      order.sort(function (a, b) {
        var x = keys[a], y = keys[b];
        if (!numeric) { x = String(x); y = String(y); }
        var c = x < y ? -1 : x > y ? 1 : a - b;
        return asc ? c : -c;
      });
      order.forEach(function (i) { body.appendChild(rows[i]); });
    });
  });
});
"""

# (table name, heading, the model whose rows link to their run pages)
TABLE_SECTIONS = (
    ("training", "Trainings", None),
    ("table1", "Table 1: GNS", "gns"),
    ("table1_extended", "Table 1 (extended)", "gns"),
    ("table2", "Table 2: SEGNN", "segnn"),
    ("table2_extended", "Table 2 (extended)", "segnn"),
    ("seed_spread", "Seed spread", None),
    ("table3", "Table 3: relaxation parameters", None),
    ("table4", "Table 4: time per step", None),
    ("paper_vs_ours", "The paper's findings at this scale", None),
    ("error_vs_time", "Error against run time", None),
)


def table_sections(results: dict[str, Any]) -> list[tuple[str, str, str | None]]:
    """The index's sections: the paper's tables, with a researcher's models after SEGNN's."""
    own = []
    for m in results["models"]:
        if not is_builtin(m):
            name, _ = model_table_id(m)
            own += [(name, f"Table: {model_label(m)}", m), (f"{name}_extended", f"{model_label(m)} (extended)", m)]
    at = [name for name, _, _ in TABLE_SECTIONS].index("seed_spread")
    return [*TABLE_SECTIONS[:at], *own, *TABLE_SECTIONS[at:]]


METRIC_NAMES = {
    "mse": "MSE (all particles)",
    "mse_fluid": "MSE (fluid)",
    "sinkhorn": "Sinkhorn divergence",
    "ekin": "MSE_Ekin (kinetic energy error)",
    "ekin_pred": "E_kin, model",
    "ekin_true": "E_kin, ground truth",
    "rho_mae": "ρ-MAE",
    "dirichlet": "Dirichlet energy",
    "chamfer": "Chamfer distance",
}


def page(title: str, body: str) -> str:
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f'<link rel="icon" href="data:,"><title>{html.escape(title)}</title><style>{STYLE}</style></head>'
        f"<body>{body}<script>{SORT_SCRIPT}</script></body></html>\n"
    )


def figure(src: str, caption: str, alt: str | None = None) -> str:
    if src.endswith((".mp4", ".webm")):
        media = f'<video controls loop muted preload="metadata" src="{html.escape(src)}"></video>'
    else:
        media = f'<img src="{html.escape(src)}" alt="{html.escape(alt or caption)}">'
    return f"<figure>{media}<figcaption>{html.escape(caption)}</figcaption></figure>"


def table_block(table: Table, links: list[str | None] | None = None, link_column: str = "Model") -> str:
    text = table.html(table_id=table.name)
    if links:
        # the run pages: the link column's cell of each row (rows in table order, one <tr> each)
        head, _, rest = text.partition("<tbody>")
        body, _, tail = rest.partition("</tbody>")
        col = table.header.index(link_column)
        rows = body.split("</tr>")
        for i, href in enumerate(links):
            if href is None or i >= len(rows):
                continue
            cells = rows[i].split("</td>")
            start = cells[col].rfind(">") + 1
            cells[col] = cells[col][:start] + f'<a href="{html.escape(href)}">' + cells[col][start:] + "</a>"
            rows[i] = "</td>".join(cells)
        text = head + "<tbody>" + "</tr>".join(rows) + "</tbody>" + tail
    notes = f'<p class="notes">{html.escape(table.notes)}</p>' if table.notes else ""
    top = (
        '<ul class="findings">' + "".join(f"<li>{html.escape(line)}</li>" for line in table.summary) + "</ul>"
        if table.summary
        else ""
    )
    return f'{top}<div class="scroll">{text}</div>{notes}'


def _row_links(results: dict[str, Any], table: Table, model: str) -> list[str | None]:
    """The run page of each row of a model table (rows in the order the table lists them)."""
    by = {(SCENE_LABEL[r["scene"]], r["label"]): r for r in results["rows"] if r["model"] == model}
    links = []
    for scene_label, label in zip(table.data["Scene"], table.data["Model"]):
        r = by.get((scene_label, label))
        links.append(f"runs/{r['key']}.html" if r and r.get("status") == "done" and r.get("key") else None)
    return links


def _figures(folder: Path, results: dict[str, Any]) -> dict[str, list[str]]:
    """Figure sections of the index: (relative path, caption) per existing file in figures/."""
    fig = folder / "figures"
    out: dict[str, list[tuple[str, str]]] = {"training": [], "table3": [], "error_vs_time": [], "scenes": []}
    if (fig / "learning_curves.png").is_file():
        out["training"].append(
            (
                "figures/learning_curves.png",
                "Learning curves: the validation MSE over the trainer's "
                "validation rollouts against training wall time, per scene; the legend gives the steps "
                "and how many validation rollouts hold the test horizon.",
            )
        )
    for t in results.get("tuning", []):
        f = f"tuning_{t['scene']}_{model_slug(t['model'])}_{t['variant']}.png"
        if (fig / f).is_file():
            out["table3"].append(
                (
                    f"figures/{f}",
                    f"Tuning trace, {SCENE_LABEL[t['scene']]} {model_label(t['model'])}"
                    f"{'_g' if t['variant'] == 'g' else ''}: the selection score (log10 of the geometric "
                    "mean of MSE, Sinkhorn and E_kin error, validation split) of every configuration "
                    "tried, step by step (labels loops/α/β); lower is better.",
                )
            )
    for scene in results["scenes"]:
        f = f"error_vs_time_{scene}.png"
        if (fig / f).is_file():
            out["error_vs_time"].append(
                (
                    f"figures/{f}",
                    f"{SCENE_LABEL[scene]}: error against time per rollout step "
                    "for every tuning configuration (validation split), the Pareto front as a line.",
                )
            )
        for model in results["models"]:
            name = f"{SCENE_LABEL[scene]} {model_label(model)}"
            for prefix, caption in (
                (
                    "curves",
                    f"{name}: per-step test metrics (MSE, Sinkhorn, E_kin error, ρ-MAE), mean over the test "
                    "trajectories with the 0.25-0.75 quantile band, one line per variant.",
                ),
                (
                    "velocity",
                    f"{name}: velocity magnitudes at the last rollout step, ground truth against each variant "
                    "(the paper's Fig. 4).",
                ),
                (
                    "density",
                    f"{name}: ρ/ρ_ref at the last rollout step of test trajectory 0, ground truth and each "
                    "variant; the grey band on the colour bar is 0.98-1.02 (the paper's Figs. 1, 5).",
                ),
            ):
                f = f"{prefix}_{scene}_{model_slug(model)}.png"
                if (fig / f).is_file():
                    out["scenes"].append((f"figures/{f}", caption))
    return out


def _header(results: dict[str, Any]) -> str:
    import bench

    stage_text = stage_times_text(results)
    total = results.get("total_s")
    failures = results.get("failures") or []
    when = datetime.datetime.now().strftime("%Y-%m-%d %H:%M")
    return (
        f"<h1>Neural SPH benchmark: preset <code>{html.escape(results['preset'])}</code></h1>"
        f'<p class="meta">bench {html.escape(bench.__version__)}; report written {when}; scenes '
        + ", ".join(SCENE_LABEL[s] for s in results["scenes"])
        + "; models "
        + ", ".join(model_label(m) for m in results["models"])
        + (f"; time per stage: {html.escape(stage_text)}" if stage_text else "")
        + (f"; total {total / 60:.1f} min up to this report" if total else "")
        + (
            f"; <strong>{len(failures)} failed runs</strong> (see <code>bench runs --status failed</code>)"
            if failures
            else ""
        )
        + "</p>"
    )


def write_index(results: dict[str, Any], folder: str | Path, run_pages: dict[str, str]) -> Path:
    folder = Path(folder)
    tables = {t.name: t for t in all_tables(results)}
    figs = _figures(folder, results)
    nav, sections = [], []
    for name, heading, model in table_sections(results):
        t = tables.get(name)
        if t is None:
            continue
        block = table_block(t, _row_links(results, t, model) if model else None)
        extra = "".join(figure(src, cap) for src, cap in figs.get(name, []))
        sections.append(f'<section id="s-{name}"><h2>{html.escape(heading)}</h2>{block}{extra}</section>')
        nav.append(f'<li><a href="#s-{name}">{html.escape(heading)}</a></li>')
    if figs["scenes"]:
        sections.append(
            '<section id="s-figures"><h2>Per-step curves, velocities and densities</h2>'
            + "".join(figure(src, cap) for src, cap in figs["scenes"])
            + "</section>"
        )
        nav.append('<li><a href="#s-figures">Per-step curves, velocities and densities</a></li>')
    runs = [f'<li><a href="{html.escape(href)}">{html.escape(text)}</a></li>' for href, text in run_pages.items()]
    if runs:
        sections.append(f'<section id="s-runs"><h2>Evaluated runs</h2><ul>{"".join(runs)}</ul></section>')
        nav.append('<li><a href="#s-runs">Evaluated runs</a></li>')
    body = _header(results) + f"<nav><ul>{''.join(nav)}</ul></nav>" + "".join(sections)
    out = folder / "index.html"
    _write_text(out, page(f"bench report: {results['preset']}", body))
    return out


def _write_text(path: Path, text: str) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(text)


def run_label(r: dict[str, Any]) -> str:
    return f"{SCENE_LABEL[r['scene']]} {r['label']}"


def write_run_page(
    r: dict[str, Any],
    results: dict[str, Any],
    store: RunStore,
    folder: Path,
    assets: Callable[[dict[str, Any], Path], list[tuple[str, str]]],
) -> Path:
    """runs/<key>.html: the run's configuration, its table values, and its figures (from `assets`:
    (file relative to runs/, caption) pairs it writes under runs/<key>/)."""
    runs = folder / "runs"
    run_folder = runs / r["key"]
    run_folder.mkdir(parents=True, exist_ok=True)
    s = r.get("summary") or {}
    metrics = s.get("metrics", {})
    div = metrics.get("diverged", {})
    relax = r.get("relax") or {}
    rows = "".join(
        f'<tr><td>{html.escape(METRIC_NAMES.get(m, m))}</td><td data-sort="{v["mean"]:.17g}">{v["mean"]:.3e}</td>'
        f"<td>{v.get('q25', float('nan')):.3e}</td><td>{v.get('q75', float('nan')):.3e}</td>"
        f"<td>{v.get('n', '')}</td></tr>"
        for m, v in metrics.items()
        if m != "diverged" and v.get("mean") is not None
    )
    table = (
        f'<table class="sortable" id="metrics"><caption>Time means over the {s.get("n_steps", "?")} rollout steps, '
        "over the test trajectories</caption><thead><tr><th>metric</th><th>mean</th><th>q25</th><th>q75</th>"
        f"<th>trajectories</th></tr></thead><tbody>{rows}</tbody></table>"
    )
    div_text = (
        f"<strong>{div['count']} of {div['n_trajectories']} trajectories diverged</strong> (first at step "
        f"{first_diverged_step(div)}); their means cover the steps before."
        if div.get("count")
        else f"No trajectory diverged ({div.get('n_trajectories', '?')} rolled out)."
    )
    relax_text = (
        "none"
        if not relax.get("loops")
        else (
            f"{relax['loops']} loops, α = {relax['alpha']:g}"
            + (f", β = {relax['beta']:g}" if relax.get("beta") else "")
        )
    )
    figs = "".join(figure(src, cap) for src, cap in assets(r, run_folder))
    t = s.get("timing") or {}
    timing = f"; median time per step {1e3 * t['step_s_median']:.2f} ms" if t.get("step_s_median") else ""
    body = (
        f'<p><a href="../index.html">&larr; report</a></p><h1>{html.escape(run_label(r))}</h1>'
        f'<p class="meta">{html.escape(model_label(r["model"]))}, variant {html.escape(r["variant"])}, relaxation '
        f"{html.escape(relax_text)}, split {html.escape(s.get('split', 'test'))}, run key "
        f"<code>{html.escape(r['key'])}</code>"
        f'{timing}</p><p>{div_text}</p><div class="scroll">{table}</div>{figs}'
    )
    out = runs / f"{r['key']}.html"
    _write_text(out, page(f"{run_label(r)} ({results['preset']})", body))
    return out


def write_report(
    results: dict[str, Any],
    store: RunStore,
    folder: str | Path,
    assets: Callable[[dict[str, Any], Path], list[tuple[str, str]]] | None = None,
    progress: Callable[[str], None] | None = None,
    animations: bool = True,
) -> list[Path]:
    """index.html and the run pages; `assets(row, run_folder)` draws a run's figures (default:
    bench.reports.run_figures.run_assets, with an animation of each relaxed run beside its
    unrelaxed one unless `animations` is False)."""
    from bench.reports.run_figures import run_assets

    folder = Path(folder)
    assets = assets or run_assets(results, store, animations)
    written, pages = [], {}
    done = [r for r in results["rows"] if r.get("status") == "done" and r.get("key")]
    # one page per run: a row that shares another's run (the paper's setting equal to the tuned
    # one) links to the page of the first row with it, which names that run
    first: dict[str, dict[str, Any]] = {}
    for r in done:
        first.setdefault(r["key"], r)
    done = list(first.values())
    for i, r in enumerate(done):
        if progress:
            progress(f"run page {i + 1}/{len(done)}: {run_label(r)}")
        written.append(write_run_page(r, results, store, folder, assets))
        pages[f"runs/{r['key']}.html"] = run_label(r)
    written.insert(0, write_index(results, folder, pages))
    remove_stale_run_pages(folder / "runs", {r["key"] for r in done})
    return written


_RUN_PAGE = re.compile(r"[0-9a-f]{16}(\.html)?")


def remove_stale_run_pages(runs: Path, keep: set[str]) -> list[Path]:
    """Delete the run pages (`<key>.html`) and figure folders (`<key>/`) under `runs` whose key is
    not in `keep`: left by an earlier report of the same folder whose runs have since changed (a
    config edited, a version bumped), they would be reachable by no link yet read as current.
    Anything not named like a run key is left alone. Returns what was removed."""
    removed = []
    if not runs.is_dir():
        return removed
    for path in sorted(runs.iterdir()):
        if not _RUN_PAGE.fullmatch(path.name) or path.name.removesuffix(".html") in keep:
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.is_file() or path.is_symlink():
            path.unlink()
        else:
            continue
        removed.append(path)
    return removed
