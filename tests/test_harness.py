"""The experiment harness: spec expansion, tuning selection, run store, tables (no heavy runs)."""

import dataclasses
import json
import math

import numpy as np
import pytest

from bench.harness import tuning
from bench.harness.pipeline import stage_eta_s
from bench.harness.plan import plan
from bench.harness.spec import load_benchmark_spec
from bench.harness.store import RunStore, run_key
from bench.relax import RelaxParams
from bench.reports.tables import all_tables, pareto_front


def metrics(mse, sink, ekin, diverged=0):
    return {
        "mse": {"mean": mse},
        "sinkhorn": {"mean": sink},
        "ekin": {"mean": ekin},
        "diverged": {"count": diverged, "first_diverged_step": 7 if diverged else None, "n_trajectories": 4},
    }


def test_spec_derives_variants_chains_and_rows_from_the_scenes():
    spec = load_benchmark_spec("paper")
    assert spec.variants("tgv2d") == ("baseline",) and spec.variants("dam2d") == ("baseline", "g")
    assert {v for s, _, v in spec.trainings() if s == "ldc3d"} == {"baseline"}
    assert len(spec.trainings()) == 2 * (7 + 3)  # both models; _g for rpf2d, dam2d, rpf3d
    chains = spec.chains()
    assert ("rpf2d", "gns", "g") in chains and ("rpf2d", "gns", "baseline") not in chains  # the paper's rows
    assert ("dam2d", "gns", "baseline") in chains and ("dam2d", "gns", "g") in chains
    assert all(m == "gns" for _, m, _ in chains)  # tuned on GNS, reused for SEGNN
    labels = [r.label for r in spec.rows("rpf2d", "gns")]
    assert labels == ["GNS", "GNS_g", "GNS_g,p", "GNS_g,p,ν", "GNS_g,p,ν (paper's setting)"]
    assert [r.label for r in spec.rows("tgv2d", "segnn")] == [
        "SEGNN",
        "SEGNN_p",
        "SEGNN_p,ν",
        "SEGNN_p (paper's setting)",
    ]


def test_spec_errors_name_the_problem(tmp_path):
    bad = tmp_path / "spec.yaml"
    bad.write_text(
        "presets:\n  tiny:\n    models: [gns]\n    alpha_grid: [0.01]\n    loops_grid: [3]\n    beta_grid: []\n  "
        "  colour: red\n"
    )
    with pytest.raises(ValueError, match="unknown key.*colour"):
        load_benchmark_spec("tiny", bad)
    bad.write_text("presets:\n  tiny:\n    alpha_grid: [-0.01]\n    loops_grid: [3]\n    beta_grid: []\n")
    with pytest.raises(ValueError, match="alpha_grid"):
        load_benchmark_spec("tiny", bad)
    with pytest.raises(ValueError, match="unknown scene"):
        load_benchmark_spec("tiny", scenes=["tgv4d"])


def test_score_and_selection_exclude_diverged_and_prefer_the_geometric_mean():
    a, b, c = RelaxParams(1, 0.01), RelaxParams(1, 0.02), RelaxParams(1, 0.03)
    cands = [
        (a, metrics(1e-2, 1e-6, 1e-4)),
        (b, metrics(1e-2, 1e-8, 1e-4)),
        (c, metrics(1e-5, 1e-10, 1e-8, diverged=1)),
    ]
    chosen, s = tuning.best(cands)
    assert chosen == b and s == pytest.approx((-2 - 8 - 4) / 3)
    assert tuning.score(metrics(1, 1, 1, diverged=2)) == math.inf
    # ties keep the first (simpler) candidate
    assert tuning.best([(a, metrics(1e-2, 1e-6, 1e-4)), (b, metrics(1e-2, 1e-6, 1e-4))])[0] == a
    assert tuning.loops_candidates(RelaxParams(1, 0.02), [3, 5])[0] == RelaxParams(1, 0.02)


def test_every_tuning_step_keeps_the_relaxation_flags_of_its_scene():
    # a scene relaxed against completed walls (or without momentum) is tuned that way at every
    # step: the loops and beta candidates, and the margin probes, keep the 1-loop choice's flags
    flags = {"momentum": False, "complete_walls": True}
    step1 = tuning.alpha_candidates([0.01, 0.02], **flags)
    assert all(not p.momentum and p.complete_walls for p in step1)
    step2 = tuning.loops_candidates(step1[1], [3, 5])
    assert [p.loops for p in step2] == [1, 3, 5] and all(p.alpha == 0.02 for p in step2)
    assert all(not p.momentum and p.complete_walls for p in step2)
    step3 = tuning.beta_candidates(step2[1], [0.2])
    assert step3 == [RelaxParams(3, 0.02, 0.2, momentum=False, complete_walls=True)]
    assert tuning.probe(step2[2], 2.0) == RelaxParams(5, 0.04, momentum=False, complete_walls=True)
    # the flag is part of a configuration's identity
    assert tuning.relax_key(RelaxParams(1, 0.02)) != tuning.relax_key(RelaxParams(1, 0.02, complete_walls=True))


def test_the_margin_keeps_a_choice_whose_doubled_alpha_survives():
    # 0.03 scores best but 0.06 (its probe) diverges: with a margin of 2 the choice is 0.02, whose
    # probe 0.04 survived; without a margin the recipe takes the edge of the stable range
    grid = tuning.alpha_candidates([0.01, 0.02, 0.03])
    runs = tuning.with_probes(grid, 2.0)
    assert [p.alpha for p in runs] == [0.01, 0.02, 0.03, 0.04, 0.06]
    score = {0.01: 1e-3, 0.02: 1e-4, 0.03: 1e-5, 0.04: 1e-1, 0.06: None}
    results = [(p, metrics(score[p.alpha] or 1, 1e-6, 1e-4, diverged=int(score[p.alpha] is None))) for p in runs]
    assert tuning.best_with_margin(results, grid, 1.0)[0] == RelaxParams(1, 0.03)
    chosen, s, why = tuning.best_with_margin(results, grid, 2.0)
    assert chosen == RelaxParams(1, 0.02) and math.isfinite(s) and why == "2x alpha (0.04 at 1 loop) survives"
    assert tuning.largest_surviving_alpha(results, 1) == (0.04, True)
    # a probe never becomes the choice, even when it scores best
    assert (
        tuning.best_with_margin([(p, metrics(1e-9 if p.alpha == 0.04 else 1e-2, 1e-6, 1e-4)) for p in runs], grid, 2.0)[
            0
        ].alpha
        != 0.04
    )
    # no surviving candidate keeps the margin: the best surviving one, and Table 3 says so
    no_margin = [(p, metrics(1e-3, 1e-6, 1e-4, diverged=int(p.alpha >= 0.02))) for p in runs]
    chosen, _, why = tuning.best_with_margin(no_margin, grid, 2.0)
    assert chosen == RelaxParams(1, 0.01) and why.startswith("not met")
    assert tuning.largest_surviving_alpha(no_margin, 1) == (0.01, True)
    assert tuning.largest_surviving_alpha([(p, metrics(1, 1, 1)) for p in runs], 1) == (0.06, False)


def test_tuning_chain_with_a_stability_limit_keeps_the_margin_through_the_loops_step(tmp_path):
    # a fabricated validation split on which (loops, alpha) diverges once loops x alpha > 0.13 and
    # which otherwise scores better the stronger the relaxation: the recipe without a margin ends
    # on the limit, with one it keeps loops at 2 alpha alive
    from bench.harness.pipeline import Pipeline
    from bench.reports.tables import table3

    def fake_wave(seen):
        def wave(name, candidates):
            out = {}
            for c, ps in candidates.items():
                seen.extend(ps)
                out[c] = [
                    (
                        p,
                        metrics(
                            1e-3 / (1 + 100 * p.loops * p.alpha), 1e-6, 1e-4, diverged=int(p.loops * p.alpha > 0.13)
                        ),
                        {},
                    )
                    for p in ps
                ]
            return out

        return wave

    spec = load_benchmark_spec("cpu", scenes=["tgv2d"])
    assert spec.alpha_grid == (0.005, 0.01, 0.02, 0.03) and spec.loops_grid == (3, 5) and spec.alpha_margin == 2
    seen = []
    choices = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None).tune(fake_wave(seen))
    (ch,) = choices.values()
    p = ch.p
    # alpha 0.03 keeps its margin at 1 loop (0.06); 3 loops at 0.03 survive (0.09) but not at 0.06
    assert (p.loops, p.alpha) == (1, 0.03) and RelaxParams(3, 0.06) in seen
    assert ch.margin == "2x alpha (0.06 at 1 loop) survives" and ch.alpha_limit == "0.06 (none tried diverged)"
    unguarded = Pipeline(
        dataclasses.replace(spec, alpha_margin=1.0), tmp_path / "r2", tmp_path / "data", echo=lambda _: None
    )
    (free,) = unguarded.tune(fake_wave([])).values()
    assert (free.p.loops, free.p.alpha) == (3, 0.03)
    res = {
        "tune_models": ["gns"],
        "alpha_margin": 2.0,
        "tuning": [
            {
                "scene": "tgv2d",
                "model": "gns",
                "variant": "baseline",
                "p": dataclasses.asdict(p),
                "nu": None,
                "nu_reason": "",
                "margin": ch.margin,
                "alpha_limit": ch.alpha_limit,
                "trace": ch.trace,
            }
        ],
    }
    t3 = table3(res)
    assert t3.rows[0][6] == ch.margin and "2x its α" in t3.notes


def test_the_metric_guard_refuses_to_trade_one_metric_for_another():
    # alpha 0.03 scores best (Sinkhorn 3 decades down) but triples the E_kin error: with a 1.5x
    # guard the choice is 0.02, whose metrics all stay within 1.5x of the unrelaxed model's
    ref = metrics(1e-3, 1e-6, 1e-4)
    grid = tuning.alpha_candidates([0.01, 0.02, 0.03])
    results = [
        (grid[0], metrics(1e-3, 1e-7, 1.1e-4)),
        (grid[1], metrics(1.2e-3, 1e-8, 1.4e-4)),
        (grid[2], metrics(1e-3, 1e-9, 3e-4)),
    ]
    assert tuning.best(results)[0] == grid[2]
    kept, note = tuning.guarded(results, grid, ref, 1.5)
    assert kept == grid[:2] and note == "1 of 3 beyond 1.5x: l1_a0.03 (3x MSE_Ekin)"
    assert tuning.best_with_margin(results, kept, 1.0)[0] == grid[1]
    assert tuning.guarded(results, grid, ref, None) == (grid, "")
    assert tuning.excess(results[2][1], ref) == (pytest.approx(3.0), "MSE_Ekin")
    # every surviving candidate breaks it: the least excess alone, and the note says so
    worse = [(p, metrics(1e-3, 1e-9, e)) for p, e in zip(grid, (4e-4, 2e-4, 5e-4))]
    kept, note = tuning.guarded(worse, grid, ref, 1.5)
    assert kept == [grid[1]] and note.startswith("every surviving configuration beyond 1.5x; kept the least (l1_a0.02")
    # a diverged unrelaxed model gives nothing to compare with: no guard
    assert tuning.guarded(worse, grid, metrics(1, 1, 1, diverged=1), 1.5) == (
        grid,
        "no guard: the unrelaxed model diverged",
    )


def test_the_guard_acts_on_every_tuning_step_and_table3_names_what_it_excluded(tmp_path):
    # a fabricated validation split: every relaxation lowers Sinkhorn by loops x alpha decades and
    # raises the E_kin error by (1 + 30 loops x alpha): without the guard the recipe takes the
    # strongest; with it, no choice is more than 1.5x the unrelaxed E_kin error
    from bench.harness.pipeline import Pipeline
    from bench.reports.tables import table3

    def wave(name, candidates):
        return {
            c: [
                (p, metrics(1e-3, 1e-6 * 10 ** (-100 * p.loops * p.alpha), 1e-4 * (1 + 30 * p.loops * p.alpha)), {})
                for p in ps
            ]
            for c, ps in candidates.items()
        }

    spec = load_benchmark_spec("cpu", scenes=["tgv2d"])
    assert spec.metric_guard == 1.5 and load_benchmark_spec("paper").metric_guard is None
    (ch,) = Pipeline(spec, tmp_path / "r1", tmp_path / "data", echo=lambda _: None).tune(wave).values()
    assert ch.p.loops * ch.p.alpha * 30 <= 0.5 and (ch.p.loops, ch.p.alpha) == (1, 0.01)
    assert ch.guard.startswith("alpha: 2 of 4 beyond 1.5x: l1_a0.02 (1.6x MSE_Ekin), l1_a0.03 (1.9x MSE_Ekin)")
    free = dataclasses.replace(spec, metric_guard=None)
    (fc,) = Pipeline(free, tmp_path / "r2", tmp_path / "data", echo=lambda _: None).tune(wave).values()
    assert fc.p.loops * fc.p.alpha > 0.1 and fc.guard == "no guard asked"
    res = {
        "tune_models": ["gns"],
        "alpha_margin": 2.0,
        "metric_guard": 1.5,
        "tuning": [
            {
                "scene": "tgv2d",
                "model": "gns",
                "variant": "baseline",
                "p": dataclasses.asdict(ch.p),
                "nu": None,
                "nu_reason": "",
                "margin": ch.margin,
                "alpha_limit": ch.alpha_limit,
                "guard": ch.guard,
                "trace": ch.trace,
            }
        ],
    }
    t3 = table3(res)
    assert ch.guard in t3.rows[0] and "above 1.5x the unrelaxed model's" in t3.notes


def test_training_table_says_which_models_hold_the_horizon(tmp_path):
    from bench.reports.plots import learning_curves
    from bench.reports.tables import training_table

    curve = [{"step": 100 * k, "val_loss": 1e-3 / k, "wall_s": 10.0 * k} for k in (1, 2, 3)]
    res = {
        "preset": "cpu",
        "trainings": [
            {
                "scene": "ldc2d",
                "model": "gns",
                "variant": "baseline",
                "architecture": "GNS-5-64",
                "steps": 300,
                "train_wall_s": 31.0,
                "best_val_loss": 3.3e-4,
                "best_step": 300,
                "eval_rollout_steps": 20,
                "eval_history": curve,
                "valid_horizon": 100,
                "valid_trajectories": 2,
                "valid_diverged": 1,
                "valid_first_diverged": 41,
            },
            {
                "scene": "dam2d",
                "model": "segnn",
                "variant": "g",
                "architecture": "SEGNN-3-32",
                "steps": 200,
                "train_wall_s": 12.0,
                "best_val_loss": None,
                "best_step": -1,
                "eval_rollout_steps": 20,
                "eval_history": [],
                "valid_horizon": 195,
                "valid_trajectories": None,
                "valid_diverged": None,
                "valid_first_diverged": None,
            },
        ],
    }
    t = training_table(res)
    assert t.header[4] == "best validation MSE_20 @ step"
    assert t.rows[0] == ["2D LDC", "GNS-5-64", 300, "31", "3.3e-04 @ 300", "1/2 (first diverged@41) over 100"]
    assert t.rows[1][1] == "SEGNN-3-32_g" and t.rows[1][4] == "n/a" and t.rows[1][5] == "n/a over 195"
    (png,) = learning_curves(res, tmp_path)
    assert png.stat().st_size > 1000


def test_viscous_step_is_kept_only_with_a_gain():
    nu = RelaxParams(3, 0.02, 0.2)
    kept, why = tuning.viscous_decision(-5.0, nu, -5.1, 0.01)
    assert kept == nu and "lowers" in why
    dropped, why = tuning.viscous_decision(-5.0, nu, -5.001, 0.01)
    assert dropped is None and "no viscous term" in why
    assert tuning.viscous_decision(-5.0, None, math.inf, 0.01)[0] is None


def test_run_keys_are_stable_and_config_sensitive():
    a = run_key({"x": 1, "y": [1, 2], "z": {"b": 2, "a": 1}})
    assert a == run_key({"z": {"a": 1, "b": 2}, "y": [1, 2], "x": 1})
    assert a != run_key({"x": 1, "y": [1, 2], "z": {"b": 2, "a": 2}})


def test_store_records_are_atomic_and_listed(tmp_path):
    store = RunStore(tmp_path)
    store.mark_running("k1", "evaluate", {"scene": "tgv2d"})
    assert store.get("k1").status == "running" and not store.is_done("k1")

    def boom(folder):
        (folder / "partial.txt").write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        store.write("k1", "evaluate", {"scene": "tgv2d"}, "done", {}, None, 0.0, writer=boom)
    assert not store.folder("k1").exists()  # nothing half-written
    assert not [p for p in store.store.iterdir() if p.name.startswith(".k1")]
    store.write("k1", "evaluate", {"scene": "tgv2d"}, "done", {"v": 1}, None, 0.0)
    assert store.is_done("k1") and store.get("k1").result == {"v": 1}
    assert not (store.running_dir / "k1").exists()
    store.write("k2", "train", {"scene": "ldc2d"}, "failed", {}, "ValueError: bad", 0.0)
    assert [r.status for r in store.records()] == ["done", "failed"]


def test_pareto_front():
    pts = [(1.0, 5.0), (2.0, 3.0), (3.0, 4.0), (4.0, 1.0), (2.0, 6.0)]
    assert pareto_front(pts) == {0, 1, 3}


def _results(diverged=False, failed=False):
    summary = {
        "n_steps": 10,
        "metrics": {
            **metrics(1e-3, 2e-6, 3e-5, diverged=int(diverged)),
            "rho_mae": {"mean": 0.01},
            "dirichlet": {"mean": 0.5},
            "chamfer": {"mean": 0.02},
            "mse_fluid": {"mean": 1e-3},
        },
        "timing": {"step_s_median": 0.01, "relax_share": 0.1},
    }
    rows = [
        {
            "scene": "tgv2d",
            "model": "gns",
            "variant": "baseline",
            "relax_kind": "none",
            "label": "GNS",
            "relax": {"loops": 0, "alpha": 0.0, "beta": 0.0},
            "key": "a",
            "status": "failed" if failed else "done",
            "summary": None if failed else summary,
        },
        {
            "scene": "tgv2d",
            "model": "gns",
            "variant": "baseline",
            "relax_kind": "p",
            "label": "GNS_p",
            "relax": {"loops": 3, "alpha": 0.02, "beta": 0.0},
            "key": "b",
            "status": "done",
            "summary": summary,
        },
    ]
    trace = [
        {"step": "baseline", "relax": {"loops": 0, "alpha": 0, "beta": 0}, "score": -4.0, "step_s": 0.01},
        {"step": "alpha", "relax": {"loops": 1, "alpha": 0.02, "beta": 0}, "score": None, "step_s": 0.012},
    ]
    return {
        "preset": "tiny",
        "scenes": ["tgv2d"],
        "models": ["gns"],
        "tune_models": ["gns"],
        "rows": rows,
        "tuning": [
            {
                "scene": "tgv2d",
                "model": "gns",
                "variant": "baseline",
                "p": {"loops": 3, "alpha": 0.02, "beta": 0.0},
                "nu": None,
                "nu_reason": "no gain",
                "trace": trace,
            }
        ],
        "timing": [],
        "solver_ms_per_frame": {},
    }


def test_table3_marks_a_choice_on_the_edge_of_its_grid():
    res = _results()
    tuned = res["tuning"][0]
    tuned["trace"] += [{"step": "alpha", "relax": {"loops": 1, "alpha": a, "beta": 0}} for a in (0.005, 0.01)]
    tuned["trace"] += [{"step": "loops", "relax": {"loops": n, "alpha": 0.02, "beta": 0}} for n in (1, 3, 5)]
    row = {t.name: t for t in all_tables(res)}["table3"].rows[0]
    assert row[-1] == "α = top of grid"  # alpha 0.02 the largest tried, loops 3 inside [1, 5]
    tuned["p"] = {"loops": 5, "alpha": 0.005, "beta": 0.0}
    row = {t.name: t for t in all_tables(res)}["table3"].rows[0]
    assert row[-1] == "α = bottom of grid, loops = top of grid"
    tuned["p"] = {"loops": 3, "alpha": 0.01, "beta": 0.0}
    assert {t.name: t for t in all_tables(res)}["table3"].rows[0][-1] == "—"


def test_tables_flag_divergence_and_failures_never_nan():
    res = _results(diverged=True, failed=True)
    tables = {t.name: t for t in all_tables(res)}
    t1 = tables["table1"]
    assert [r[1] for r in t1.rows] == ["GNS", "GNS_p"]
    assert t1.header[2:4] == ["n", "MSE_n"] and t1.rows[1][2] == "10"
    assert t1.rows[0][3] == "failed"
    assert "diverged@7 (1/4)" in t1.rows[1][3]
    text = "".join(t.markdown() + t.csv() + t.latex() for t in tables.values())
    assert "nan" not in text.lower()
    assert tables["table3"].rows[0][2:5] == [3, "0.02", "—"]
    ratio = {(r[1], r[2]): r for r in tables["paper_vs_ours"].rows}
    assert ratio[("GNS_p / GNS", "Sinkhorn")][3] == "0.031"  # 1.7e-8 / 5.4e-7 (the paper's), not "0.03"


@pytest.mark.parametrize(
    "paper, ours, diverged, verdict",
    [
        (0.5, 0.6, False, "reproduced"),  # log sizes 0.22 vs 0.30: more than half
        (0.01, 0.71, False, "weaker"),  # the right way, but 0.15 of the paper's 2 decades
        (0.5, 1.05, False, "NOT reproduced"),  # no change where the paper halves
        (0.5, 2.0, False, "NOT reproduced"),  # the other way
        (0.5, 0.01, False, "reproduced"),  # a stronger effect still reproduces
        (1.02, 0.5, False, "paper: no change; ours lower"),
        (0.5, 0.4, True, "diverged"),  # means over different steps: not compared
    ],
)
def test_finding_verdicts_weigh_direction_and_size(paper, ours, diverged, verdict):
    from bench.reports.tables import finding_verdict

    assert finding_verdict(paper, ours, diverged).startswith(verdict)


def test_tables_read_each_mse_against_standing_still():
    res = json.loads(json.dumps(_results()))
    res["rows"][0]["summary"]["still_mse"] = 4e-3  # baseline: MSE_n 1e-3, a quarter of doing nothing
    tables = {t.name: t for t in all_tables(res)}
    t1 = tables["table1"]
    assert t1.header[-1] == "MSE_n / still"
    assert [r[-1] for r in t1.rows] == ["0.25", "—"]  # the relaxed row's summary has no reference: '—', not nan
    assert t1.data["MSE_n / still"].iloc[0] == pytest.approx(0.25)
    ratio = tables["paper_vs_ours"]
    assert ratio.header[8] == "baseline MSE_n / still"
    assert {r[8] for r in ratio.rows} == {"0.25"}  # every GNS_p / GNS comparison is read against GNS's reference
    res["rows"][0]["summary"]["still_mse"] = 1.1e-3
    again = {t.name: t for t in all_tables(res)}["paper_vs_ours"]
    assert {r[8] for r in again.rows} == {"0.91"}
    # a baseline at 0.91 of standing still has not learnt the flow: no ratio to it is judged (the
    # paper's effects under 2x are below resolution whatever the baseline)
    assert {r[6] for r in again.rows} - {"below resolution"} == {"inconclusive (baseline not learnt)"}
    # a diverged baseline's MSE_n covers fewer steps than the reference: no ratio
    res["rows"][0]["summary"]["metrics"]["diverged"] = {"count": 1, "first_diverged_step": 7, "n_trajectories": 4}
    tables = {t.name: t for t in all_tables(res)}
    assert tables["table1"].rows[0][-1] == "—" and {r[8] for r in tables["paper_vs_ours"].rows} == {"—"}


def test_ratio_table_reads_a_diverged_baseline_as_the_stability_claim():
    res = _results()
    res["rows"][0]["summary"] = json.loads(json.dumps(res["rows"][0]["summary"]))
    res["rows"][0]["summary"]["metrics"]["diverged"] = {"count": 1, "first_diverged_step": 7, "n_trajectories": 4}
    tables = {t.name: t for t in all_tables(res)}
    row = {(r[1], r[2]): r for r in tables["paper_vs_ours"].rows}[("GNS_p / GNS", "Sinkhorn")]
    # the relaxed variant held where the baseline left at step 7: counted, with both step counts
    assert row[6] == "reproduced (stability) (variant held, baseline 7)"
    # the single-run rule beside it left the pair out
    assert row[7].startswith("diverged") and "baseline diverged@7" in row[7]
    notes = tables["paper_vs_ours"].notes
    assert "reproduced (stability) 3" in notes and "diverged 3" in notes
    summary = tables["paper_vs_ours"].summary  # one line per finding, above the table
    assert any(line.startswith("the relaxation keeps rollouts alive: 1 of 1 pairs") for line in summary)
    md = tables["paper_vs_ours"].markdown()
    assert md.index("- the relaxation keeps rollouts alive") < md.index("| Scene")
    assert tables["paper_vs_ours"].header[-1] == "ours, steps both held" and row[-1] == ""  # none measured


def test_paper_vs_ours_shows_a_stability_pair_over_the_steps_both_held():
    """Where the baseline diverged, the verdict is the stability claim's, and beside it (not in
    it) what the chain's common_windows measured before the divergence, in the cell and in the
    finding's line: a relaxation that keeps the rollout alive but raises the E_kin error says so."""
    res = _results()
    res["rows"][0]["summary"] = json.loads(json.dumps(res["rows"][0]["summary"]))
    res["rows"][0]["summary"]["metrics"]["diverged"] = {"count": 1, "first_diverged_step": 7, "n_trajectories": 4}
    window = {"mse": 0.5, "sinkhorn": 4e-4, "ekin": 1.6, "rho_mae": 0.01, "dirichlet": 0.06}
    res["common_windows"] = [
        {
            "scene": "tgv2d",
            "model": "gns",
            "label": "GNS_p",
            "base_label": "GNS",
            "seeds": [{"seed": 0, "last": 6, **window}],
            "ratio": window,
            "range": {m: [v, v] for m, v in window.items()},
        }
    ]
    table = {t.name: t for t in all_tables(res)}["paper_vs_ours"]
    rows = {(r[1], r[2]): r for r in table.rows}
    assert rows[("GNS_p / GNS", "MSE_Ekin")][6].startswith("reproduced (stability)")
    assert rows[("GNS_p / GNS", "MSE_Ekin")][-1] == "1.6, to 6"
    assert rows[("GNS_p / GNS", "Sinkhorn")][-1] == "0.0004, to 6"
    assert table.data["ours, steps both held"].tolist()[:3] == [0.5, 4e-4, 1.6]
    (ekin,) = [line for line in table.summary if line.startswith("the relaxation lowers the E_kin error")]
    assert ekin.endswith("reproduced (stability), 1.6x over the steps both held)"), ekin


def test_an_empty_table4_says_which_scenes_it_times():
    """A chain without the timing scenes (the verdict preset on TGV and LDC) writes Table 4 with no
    rows; its note says why, instead of an empty table without a word."""
    res = _results()  # tgv2d alone, no timing runs
    t4 = {t.name: t for t in all_tables(res)}["table4"]
    assert t4.rows == [] and "No timing in this chain: Table 4 times 2D RPF, 3D RPF" in t4.notes
    res["timing"] = [{"scene": "rpf2d", "model": "gns", "loops": 0, "timing": {"step_s_median": 0.01}}]
    res["solver_ms_per_frame"] = {"rpf2d": 50.0}
    t4 = {t.name: t for t in all_tables(res)}["table4"]
    assert len(t4.rows) == 1 and "No timing" not in t4.notes


def test_tables_from_results_json_round_trip(tmp_path):
    from bench.reports.tables import write_all_tables

    res = json.loads(json.dumps(_results()))
    written = write_all_tables(res, tmp_path)
    names = {p.name for p in written}
    assert {"table1.md", "table1.csv", "table1.tex", "table3.md", "table4.md", "paper_vs_ours.md", "tables.md"} <= names


def test_plan_for_the_paper_preset_lists_the_full_grid(tmp_path):
    spec = load_benchmark_spec("paper")
    entries = plan(spec, tmp_path / "runs", tmp_path / "data")
    stages = {}
    for e in entries:
        stages.setdefault(e["stage"], []).append(e)
    assert len(stages["datasets"]) == 7 and len(stages["train"]) == 20
    alphas = {e["run"].split()[-1] for e in stages["tune alpha"]}
    assert alphas == {f"l1_a{a:g}" for a in (0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05)}
    assert len(stages["tune alpha"]) == 7 * len(spec.chains()) and len(spec.chains()) == 9
    assert all(
        "loops [3, 5, 7, 10]" in e["run"] and "beta [0.1, 0.2, 0.5, 1.0]" in e["run"]
        for e in stages["tune loops, beta"]
    )
    rows = [e["run"] for e in stages["evaluate"] if e["run"].startswith("test")]
    assert "test rpf2d GNS_g,p,ν" in rows and "test dam2d SEGNN_g,p" in rows
    assert all(e["est_s"] > 0 for e in entries) and all(
        e["status"] == "pending" or e["status"].startswith("after") for e in entries
    )
    # Table 4's runs are a stage of their own (run in-process, one at a time, whatever the executor)
    # (2 models x 4 loop counts per scene, and the SPH solver's own time for the speed-up column)
    assert len(stages["timing"]) == len(spec.timing_scenes()) * (2 * 4 + 1) and all(
        e["run"].startswith("timing") for e in stages["timing"]
    )
    assert sorted(e["run"] for e in stages["timing"] if "solver" in e["run"]) == [
        f"timing SPH solver {s}" for s in sorted(spec.timing_scenes())
    ]
    gns_train = [e for e in stages["train"] if "GNS-10-128" in e["run"]]
    assert gns_train and all("500000 steps" in e["run"] for e in gns_train)


def test_plan_scales_what_is_left_by_the_finished_runs_of_the_same_kind(tmp_path):
    """A training that took 3x its estimate here makes `bench plan` expect 3x for the trainings
    still to do (its own total over sittings, not its record's last sitting); kinds with no finished
    run keep cost.py's figures."""
    import time

    from bench.harness.pipeline import Pipeline
    from bench.harness.store import RunStore

    spec = load_benchmark_spec("tiny", scenes=["tgv2d", "rpf2d"])
    before = {e["run"]: e["est_s"] for e in plan(spec, tmp_path / "runs", tmp_path / "data")}
    done = Pipeline(spec, tmp_path / "runs", tmp_path / "data").train_task("tgv2d", "gns", "baseline")
    (run,) = [r for r in before if r.startswith("train tgv2d")]
    # the record covers a resumed last sitting of 1 s; the training's own total is 3x the estimate
    RunStore(tmp_path / "runs").write(
        done["key"], "train", done["config"], "done", {"train_wall_s": 3 * before[run]}, None, time.time() - 1.0
    )
    entries = plan(spec, tmp_path / "runs", tmp_path / "data")
    trains = [e for e in entries if e["stage"] == "train" and e["status"] != "done"]
    assert len(trains) == 2  # rpf2d: baseline and g
    for e in trains:
        assert e["scaled_by"] == pytest.approx(3.0) and e["est_s"] == pytest.approx(3 * before[e["run"]])
    others = [e for e in entries if e["stage"] != "train"]
    assert others and all("scaled_by" not in e and e["est_s"] == before[e["run"]] for e in others)


def test_plan_lists_the_next_tuning_step_by_key_once_the_step_before_is_stored(tmp_path):
    """With the baseline and alpha waves in the store, `bench plan` knows each chain's alpha: the
    loops runs appear by key at that alpha, beta waits as a placeholder, test rows after tuning."""
    from bench.harness.pipeline import Pipeline

    spec = load_benchmark_spec("tiny", scenes=["tgv2d"])
    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    (chain,) = spec.chains()
    better = {0.01: 1e-3, 0.03: 1e-5}  # alpha 0.03 scores lower: the loops wave must use it
    step1 = tuning.with_probes(tuning.alpha_candidates(spec.alpha_grid), spec.alpha_margin)  # with the margin probes
    assert spec.alpha_margin == 2 and [q.alpha for q in step1] == [0.01, 0.03, 0.02, 0.06]
    for step, p in [("baseline", RelaxParams())] + [("alpha", q) for q in step1]:
        t = pipe.eval_task(*chain, "valid", p, f"tune:{step}")
        v = better.get(p.alpha, 1e-2)
        metrics = {name: {"mean": v} for name in tuning.SCORE_METRICS}
        pipe.store.write(t["key"], "evaluate", t["config"], "done", {"metrics": metrics, "timing": {}}, None, 0.0)
    entries = plan(spec, tmp_path / "runs", tmp_path / "data")
    by_stage = {}
    for e in entries:
        by_stage.setdefault(e["stage"], []).append(e)
    assert all(e["status"] == "done" for e in by_stage["tune baseline"] + by_stage["tune alpha"])
    loops = by_stage["tune loops"]
    # then the probes at 2 x alpha for the loop counts (1 loop at 0.06 is the alpha step's probe)
    assert [e["run"].split()[-1] for e in loops] == (
        ["l1_a0.03"] + [f"l{n}_a0.03" for n in spec.loops_grid] + [f"l{n}_a0.06" for n in spec.loops_grid]
    )
    # loops = 1 at that alpha is the alpha step's own run (same key), the others are to run
    assert all(e["key"] for e in loops) and [e["status"] for e in loops] == ["done"] + ["pending"] * 2 * len(
        spec.loops_grid
    )
    assert [e["status"] for e in by_stage["tune beta"]] == ["after loops"] and "tune loops, beta" not in by_stage
    tuned = [e for e in by_stage["evaluate"] if "_p" in e["run"] and "paper's setting" not in e["run"]]
    assert tuned and {e["status"] for e in tuned} == {"after tuning"}
    # the paper's own setting needs no tuning: listed with its key from the start
    at_paper = [e for e in by_stage["evaluate"] if "paper's setting" in e["run"]]
    assert at_paper and all(e["key"] and e["status"] == "pending" for e in at_paper)


def test_cached_simulators_are_dropped_when_memory_mappings_crowd(monkeypatch):
    from bench.harness import tasks

    assert 0.0 <= tasks.map_pressure() < 1.0
    monkeypatch.setitem(tasks._SIMULATORS, ("ckpt", "data"), object())
    monkeypatch.setattr(tasks, "map_pressure", lambda: 0.1)
    assert not tasks.release_compiled_if_crowded() and tasks._SIMULATORS
    monkeypatch.setattr(tasks, "map_pressure", lambda: 0.9)
    assert tasks.release_compiled_if_crowded() and not tasks._SIMULATORS


def test_a_training_task_checks_memory_mappings_before_and_at_each_validation(make_dataset, tmp_path, monkeypatch):
    # a pool worker trains one model after another; the check runs before the training and at
    # each of its validations (here 2), not only before evaluations
    from bench.harness import tasks
    from bench.train.config import TrainConfig

    folder, _, _ = make_dataset("tgv2d", n_runs=4, n_frames=20)
    cfg = TrainConfig(
        latent_size=8,
        num_mp_steps=1,
        noise_std=0.0,
        step_max=4,
        eval_every=2,
        eval_n_trajs=1,
        eval_rollout_steps=2,
        checkpoint_every=0,
        log_every=0,
        pushforward_steps=(-1,),
        pushforward_unrolls=(0,),
        pushforward_probs=(1,),
    )
    task = tasks.make_task("train", {"train_config": cfg.to_dict()}, dataset=folder, checkpoints=tmp_path / "ckpt")
    checks = []
    monkeypatch.setattr(tasks, "release_compiled_if_crowded", lambda: checks.append(True) or False)
    out = tasks._train(task)
    assert out["steps"] == 4 and [e["step"] for e in out["eval_history"]] == [2, 4]
    assert len(checks) == 3


CACHE_PROBE = """
import sys, jax, jax.numpy as jnp
from bench.compile_cache import enable_compilation_cache
print(enable_compilation_cache(sys.argv[1]))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((7, 5))).block_until_ready()
"""


@pytest.mark.parametrize("from_env", [False, True])
def test_compiled_executables_persist_beside_the_run_store(tmp_path, from_env):
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    expected = tmp_path / "runs" / "xla_cache"
    if from_env:  # an explicit JAX_COMPILATION_CACHE_DIR wins over the run store's folder
        expected = tmp_path / "shared_cache"
        env["JAX_COMPILATION_CACHE_DIR"] = str(expected)
    out = subprocess.run(
        [sys.executable, "-c", CACHE_PROBE, str(tmp_path / "runs")],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert out.stdout.strip() == str(expected)
    assert any(expected.iterdir()), f"no cache entry written under {expected}"
    assert from_env != (tmp_path / "runs" / "xla_cache").exists()


def test_timing_runs_alone_in_the_main_process_whatever_the_executor(tmp_path, monkeypatch):
    from bench.harness.executors import InProcessExecutor
    from bench.harness.pipeline import Pipeline

    class Pool:  # stands in for a process pool or a Dask cluster
        name, parallelism = "pool", 2

    spec = load_benchmark_spec("tiny")
    pipe = Pipeline(
        spec, tmp_path / "runs", tmp_path / "data", tmp_path / "reports", executor=Pool(), echo=lambda _: None
    )
    calls = []
    monkeypatch.setattr(
        pipe, "run_stage", lambda name, tasks, executor=None: calls.append((name, executor, tasks)) or {}
    )
    pipe.evaluate_test_rows({})
    stages = {name: (executor, tasks) for name, executor, tasks in calls}
    assert set(stages) == {"evaluate", "timing"}
    assert stages["evaluate"][0] is None  # the pipeline's own executor
    timing_executor, timing_tasks = stages["timing"]
    assert isinstance(timing_executor, InProcessExecutor)
    # the model's steps at each loop count, and the SPH solver's frame (Table 4's ground truth)
    solver = [t for t in timing_tasks if t["kind"] == "solver_timing"]
    assert sorted(t["config"]["scene"] for t in solver) == sorted(spec.timing_scenes())
    assert len(timing_tasks) - len(solver) == len(spec.timing_scenes()) * len(spec.models) * len(spec.timing_loops)
    assert all(t["purpose"].startswith("timing") for t in timing_tasks)
    assert not any(t["purpose"].startswith("timing") for t in stages["evaluate"][1])


def test_html_marks_diverged_values_not_notes_that_mention_divergence():
    import pandas as pd

    from bench.reports.tables import Table

    shown = pd.DataFrame(
        {
            "MSE_n": ["3.2e-03 diverged@14 (2/2)", "1.0e-03"],
            "verdict": ["diverged: not compared", "reproduced"],
            "largest surviving α": ["0.06 (none tried diverged)", "failed"],
        },
        dtype=object,
    )
    html = Table("t", "T", pd.DataFrame({"MSE_n": [3.2e-3, 1e-3]}), shown).html("t")
    cells = [c.split(">", 1) for c in html.split("<td")[1:]]
    classes = {text.split("</td>")[0].strip(): attrs for attrs, text in cells}
    assert "diverged" in classes["3.2e-03 diverged@14 (2/2)"] and "diverged" in classes["diverged: not compared"]
    assert "diverged" not in classes["0.06 (none tried diverged)"] and "diverged" not in classes["1.0e-03"]
    assert "failed" in classes["failed"]


def test_training_estimate_counts_the_selection_rollouts_over_the_test_horizon():
    """`bench plan`'s training estimate includes the checkpoint selection's rollouts: with
    select_rollout_steps -1 (the scene's test horizon, dam2d cpu: 195 steps) it is the estimate
    for select_rollout_steps 195, and above the one without selection rollouts by more than the
    20-step validation rollouts alone cost."""
    from bench.harness import cost
    from bench.train.recipes import train_config

    config = train_config("cpu", "gns", "dam2d").to_dict()
    assert config["select_rollout_steps"] == -1
    with_horizon = cost.train_s("dam2d", "cpu", "gns", config)
    explicit = cost.train_s("dam2d", "cpu", "gns", {**config, "select_rollout_steps": 195})
    without = cost.train_s("dam2d", "cpu", "gns", {**config, "select_rollout_steps": 0})
    no_validation = cost.train_s("dam2d", "cpu", "gns", {**config, "eval_every": 0})
    assert with_horizon == pytest.approx(explicit)
    # the horizon is ~10x the 20-step validation rollouts: its share is ~10x theirs
    assert with_horizon - without > 5 * (without - no_validation) > 0
    # selection rollouts from the second half: 4 of dam2d cpu's 8 validations (at 1250..2500 of
    # 2500 steps, every 312) run them, so the estimate keeps half of their share
    config["select_rollouts_from"] = 0.5
    assert config["eval_every"] == 312 and config["step_max"] == 2500
    half = cost.train_s("dam2d", "cpu", "gns", config)
    assert half - without == pytest.approx(0.5 * (with_horizon - without))


@pytest.mark.parametrize("scene_name", ["tgv2d", "ldc2d"])  # several runs split by count; one long run cut in time
def test_evaluation_estimate_counts_the_chunks_the_split_holds(make_dataset, scene_name):
    """`bench plan` costs a `-1` (every chunk) evaluation by the chunks the preset's split holds:
    the count from the preset alone equals the chunks `bench.evaluate.split_chunks` reads from a
    dataset with the preset's runs and frames, and the estimate scales with it."""
    from bench.evaluate import split_chunks
    from bench.harness import cost
    from bench.scenes import get_scene
    from bench.train.recipes import train_config

    p = get_scene(scene_name).preset("tiny")
    folder, _, _ = make_dataset(scene_name, n_runs=p.n_trajectories, n_frames=p.n_frames)
    config = train_config("tiny", "gns", scene_name).to_dict()
    for split in ("valid", "test"):
        for n_steps in (p.n_rollout_steps, 4):
            held = len(split_chunks(folder, split, 6, n_steps))
            assert cost.eval_chunk_count(scene_name, "tiny", split, n_steps) == held
            every = cost.evaluate_s(scene_name, "tiny", "gns", config, 0, -1, n_steps, 1, split)
            one = cost.evaluate_s(scene_name, "tiny", "gns", config, 0, 1, n_steps, 1, split)
            assert every - 5.0 == pytest.approx(held * (one - 5.0))


def test_the_stage_eta_weights_the_runs_left_by_their_estimates():
    # longest first: a 600 s estimate finished in 900 s (1.5x), two 100 s runs are left on 2 workers
    est = {"long": 600.0, "a": 100.0, "b": 100.0}
    assert stage_eta_s(900.0, ["long"], {"a", "b"}, 2, est) == pytest.approx(1.5 * 200 / 2)
    # without estimates (or with one missing) each run left counts as the mean finished one
    assert stage_eta_s(900.0, ["long"], {"a", "b"}, 2) == pytest.approx(900.0)
    assert stage_eta_s(900.0, ["long"], {"a", "c"}, 2, est) == pytest.approx(900.0)
    assert stage_eta_s(0.0, [], {"a"}, 2, est) == 0.0
    assert stage_eta_s(900.0, ["long", "a", "b"], set(), 2, est) == 0.0


def test_solver_timing_is_a_stored_run_that_a_resumed_chain_reuses(tmp_path):
    """Table 4's ground-truth time is measured once and stored: the second execution returns the
    stored number instead of timing the solver again (one timing moved by 2x between runs of the
    same code on a shared host, so re-measuring on resume changed the speed-up column alone)."""
    from bench.harness.pipeline import Pipeline
    from bench.harness.tasks import execute_task

    spec = load_benchmark_spec("tiny")
    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", tmp_path / "reports", echo=lambda _: None)
    task = pipe.solver_timing_task(spec.timing_scenes()[0])
    first = execute_task(task, str(tmp_path / "runs"))
    assert first["status"] == "done" and not first["cached"], first["error"]
    r = first["result"]
    assert len(r["repeats_ms"]) == r["repeats"] == 5 and all(t > 0 for t in r["repeats_ms"])
    assert r["ms_per_frame"] == sorted(r["repeats_ms"])[2]  # the median of five
    again = execute_task(task, str(tmp_path / "runs"))
    assert again["cached"] and again["result"] == r


def test_warnings_logged_inside_a_task_name_the_task(tmp_path, monkeypatch, caplog):
    """A chain's workers log into one stream: a warning from inside a run ("rollout diverged at
    step 174 ...") carries the run's progress-line name, and only while that run runs."""
    import logging

    from bench.harness import tasks as tasks_module
    from bench.harness.pipeline import Pipeline

    spec = load_benchmark_spec("tiny")
    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", tmp_path / "reports", echo=lambda _: None)
    task = pipe.solver_timing_task(spec.timing_scenes()[0])
    sim_log = logging.getLogger("bench.case.simulator")

    def diverging(task):
        sim_log.warning("rollout diverged at step %d (%s)", 174, "fluid beyond the y+ wall")
        sim_log.warning("no arguments, a literal 100% kept")
        return {"ms_per_frame": 1.0}

    monkeypatch.setattr(tasks_module, "_solver_timing", diverging)
    with caplog.at_level(logging.WARNING):
        out = tasks_module.execute_task(task, str(tmp_path / "runs"))
        sim_log.warning("after the run")
    assert out["status"] == "done", out["error"]
    what = tasks_module.describe_task(task)
    assert what.startswith("timing SPH solver ")
    messages = [r.getMessage() for r in caplog.records if r.name == "bench.case.simulator"]
    assert messages == [
        f"[{what}] rollout diverged at step 174 (fluid beyond the y+ wall)",
        f"[{what}] no arguments, a literal 100% kept",
        "after the run",
    ]


def test_solver_timing_refuses_an_empty_measurement():
    from bench.harness.solver_timing import solver_timing

    with pytest.raises(ValueError, match="frames >= 1"):
        solver_timing("tgv2d", "tiny", frames=0)


def _seeded(res, metric, per_seed, row_index):
    """Give results row `row_index` one run per training seed, `metric`'s mean per seed as given."""
    row = res["rows"][row_index]
    runs = []
    for seed, v in enumerate(per_seed):
        s = json.loads(json.dumps(row["summary"]))
        s["metrics"][metric]["mean"] = v
        runs.append({"seed": seed, "key": f"{row['key']}{seed}", "status": "done", "summary": s})
    row["replicates"] = runs
    row["key"], row["summary"] = runs[0]["key"], runs[0]["summary"]
    return runs


def test_training_seeds_are_replicates_of_every_row_and_seed_0_keeps_its_keys(tmp_path):
    from bench.harness.pipeline import Pipeline

    spec = load_benchmark_spec("tiny", scenes=["rpf2d"])
    assert spec.seeds == 1 and spec.seed_list == (0,)
    one = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    three = Pipeline(dataclasses.replace(spec, seeds=3), tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    assert three.seeds("rpf2d", "gns", "g") == (0, 1, 2)
    # seed 0 is the one-seed chain's training and test run, key for key
    assert three.train_task("rpf2d", "gns", "g", 0)["key"] == one.train_task("rpf2d", "gns", "g")["key"]
    relax = RelaxParams(3, 0.01)
    assert (
        three.eval_task("rpf2d", "gns", "g", "test", relax, "", seed=0)["key"]
        == one.eval_task("rpf2d", "gns", "g", "test", relax, "")["key"]
    )
    tasks = [three.train_task("rpf2d", "gns", "g", s) for s in three.seeds("rpf2d", "gns", "g")]
    assert len({t["key"] for t in tasks}) == 3 and [t["config"]["train_config"]["seed"] for t in tasks] == [0, 1, 2]
    assert tasks[1]["checkpoints"].split("/")[-1].startswith("rpf2d_gns_g_s1-")
    from bench.harness.tasks import describe_task

    assert [describe_task(t) for t in tasks[:2]] == ["train rpf2d gns g", "train rpf2d gns g seed 1"]  # progress lines
    evals = {three.eval_task("rpf2d", "gns", "g", "test", relax, "", seed=s)["key"] for s in (0, 1, 2)}
    assert len(evals) == 3
    # `bench plan` lists each seed's training and test run
    runs = [e["run"] for e in plan(dataclasses.replace(spec, seeds=3), tmp_path / "runs", tmp_path / "data")]
    assert sum(r.startswith("train rpf2d") and "seed 2" in r for r in runs) == 2  # baseline and _g
    assert sum(r.startswith("test rpf2d GNS_g ") and r.endswith("seed 1") for r in runs) == 1
    # a model imported from LagrangeBench has no replicates (its seeds would not be that model)
    three.pretrained = {("rpf2d", "gns"): tmp_path}
    assert three.seeds("rpf2d", "gns", "baseline") == (0,) and three.seeds("rpf2d", "gns", "g") == (0, 1, 2)
    with pytest.raises(ValueError, match="seeds"):
        bad = tmp_path / "spec.yaml"
        bad.write_text(
            "presets:\n  tiny:\n    alpha_grid: [0.01]\n    loops_grid: [3]\n    beta_grid: []\n    seeds: 0\n"
        )
        load_benchmark_spec("tiny", bad)


def test_tables_show_the_spread_over_seeds_and_the_verdict_judges_seeds():
    from bench import results as tidy
    from bench.reports.tables import model_table, ratio_table

    res = _results()
    _seeded(res, "sinkhorn", [2e-6, 4e-6, 3e-6], 0)  # GNS
    _seeded(res, "sinkhorn", [2e-8, 8e-8, 3e-8], 1)  # GNS_p: log ratios -2, -1.70, -2
    cells = tidy.summary(res)
    assert sorted(cells[(cells.metric == "sinkhorn") & (cells.label == "GNS")]["seed"]) == [0, 1, 2]
    t1 = model_table(res, "gns")
    shown = {r[1]: r for r in t1.rows}
    assert shown["GNS"][4] == "3.0e-06 ± 1.0e-06" and shown["GNS"][3] == "1.0e-03 ± 0.0e+00"
    assert t1.data.loc[0, "Sinkhorn sd"] == pytest.approx(1e-6) and t1.data.loc[0, "seeds"] == 3
    assert "the mean over seeds" in t1.notes
    pvo = ratio_table(res)
    row = {(r[1], r[2]): r for r in pvo.rows}[("GNS_p / GNS", "Sinkhorn")]
    logs = [math.log10(a / b) for a, b in zip([2e-8, 8e-8, 3e-8], [2e-6, 4e-6, 3e-6])]
    mean = sum(logs) / 3
    sd = math.sqrt(sum((v - mean) ** 2 for v in logs) / 2)
    assert row[3] == "0.031"  # the paper's 1.7e-8 / 5.4e-7
    assert row[4] == "0.014" and row[5] == f"{sd:.2f} (3)"  # ours: (13e-8 / 3) / 3e-6
    assert row[6] == "reproduced" and "replicates are the training seeds" in pvo.notes
    # one seed's baseline diverged, the relaxed runs all held: the stability claim, with the step
    res["rows"][0]["replicates"][1]["summary"]["metrics"]["diverged"] = {
        "count": 1,
        "first_diverged_step": 9,
        "n_trajectories": 4,
    }
    row = {(r[1], r[2]): r for r in ratio_table(res).rows}[("GNS_p / GNS", "Sinkhorn")]
    assert row[6] == "reproduced (stability) (variant held, baseline 9)"
    assert "diverged@9 (1/12)" in {r[1]: r for r in model_table(res, "gns").rows}["GNS"][4]


def test_a_viscous_row_the_tuning_did_not_keep_is_not_chosen_and_not_judged():
    from bench.reports.tables import ratio_table
    from bench.reports.verdict import NOT_CHOSEN

    res = _results()
    base, relaxed = res["rows"]
    g = json.loads(json.dumps(base))
    g.update(variant="g", label="GNS_g", key="g")
    relaxed.update(variant="g", label="GNS_g,p")
    for row in (base, relaxed, g):
        row["scene"] = "rpf2d"
    res["rows"].append(g)
    res["scenes"] = ["rpf2d"]
    pvo = ratio_table(res)
    verdicts = {(r[1], r[2]): r[6] for r in pvo.rows}
    # RPF 2D's paper rows: GNS_g, GNS_g,p, GNS_g,p,ν; the tuning kept no viscous step
    assert all(verdicts[("GNS_g,p,ν / GNS", m)] == NOT_CHOSEN for m in ("MSE_n", "Sinkhorn", "MSE_Ekin"))
    assert verdicts[("GNS_g,p / GNS", "Sinkhorn")] != NOT_CHOSEN
    sinkhorn = next(line for line in pvo.summary if line.startswith("the relaxation lowers the Sinkhorn"))
    assert "ν" not in sinkhorn and " of 1 reproduced" in sinkhorn  # the GNS_g,p pair alone is judged
    # without the relaxed row the viscous one is missing for another reason: not run
    res["rows"].remove(relaxed)
    verdicts = {(r[1], r[2]): r[6] for r in ratio_table(res).rows}
    assert verdicts[("GNS_g,p,ν / GNS", "Sinkhorn")] == "not run"


def test_every_tuned_variant_is_also_evaluated_at_the_papers_own_setting(tmp_path):
    from bench.harness.pipeline import Pipeline
    from bench.harness.spec import Row
    from bench.paper_numbers import TABLE3
    from bench.reports.tables import ratio_table

    spec = load_benchmark_spec("tiny", scenes=["tgv2d", "rpf2d"])
    labels = {s: [r.label for r in spec.rows(s, "gns")] for s in spec.scenes}
    assert labels["tgv2d"][-1] == "GNS_p (paper's setting)"
    # RPF 2D: the paper's 3 loops / 0.02 / beta 0.2 on the tuned _g variant, a viscous row
    assert labels["rpf2d"][-1] == "GNS_g,p,ν (paper's setting)" and len(labels["rpf2d"]) == 5
    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    assert pipe.relax_for(Row("rpf2d", "gns", "g", "paper"), {}) == RelaxParams(*TABLE3["rpf2d"])
    assert pipe.relax_for(Row("tgv2d", "gns", "baseline", "paper"), {}) == RelaxParams(5, 0.02, 0.0)
    assert all("paper" not in r.relax for r in dataclasses.replace(spec, paper_setting=False).rows("tgv2d", "gns"))
    # paper_vs_ours judges the row beside ours, counted apart from the tuned rows
    res = _results()
    at_paper = json.loads(json.dumps(res["rows"][1]))
    at_paper.update(relax_kind="paper", label="GNS_p (paper's setting)", key="c")
    at_paper["summary"]["metrics"]["sinkhorn"]["mean"] = 2e-8
    res["rows"].append(at_paper)
    pvo = ratio_table(res)
    rows = {(r[1], r[2]): r for r in pvo.rows}
    assert rows[("GNS_p (paper's setting) / GNS", "Sinkhorn")][4] == "0.01"
    assert rows[("GNS_p / GNS", "Sinkhorn")][4] == "1.00"
    assert "At the paper's own Table 3 setting" in pvo.notes
    assert not any("paper's setting" in line for line in pvo.summary)  # the findings judge the tuned rows


def test_a_paper_setting_equal_to_the_tuned_one_is_one_run(tmp_path):
    from bench.harness.pipeline import ChainChoice, Pipeline

    spec = load_benchmark_spec("tiny", scenes=["tgv2d"])
    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    staged = []
    pipe.run_stage = lambda name, tasks, executor=None, est_s=None: staged.append(tasks) or {}
    # tuning chose the paper's own 5 loops at alpha 0.02 for TGV 2D
    res = pipe.evaluate_test_rows({("tgv2d", "gns", "baseline"): ChainChoice(p=RelaxParams(5, 0.02))})
    keys = [t["key"] for t in staged[0]]
    assert len(keys) == len(set(keys)) == 2  # GNS and GNS_p; the paper's-setting row reuses GNS_p's run
    rows = {r["label"]: r["key"] for r in res["rows"]}
    assert rows["GNS_p (paper's setting)"] == rows["GNS_p"]


def test_two_rows_of_one_run_get_one_run_page_named_by_the_first(tmp_path):
    from bench.reports.html_report import write_report

    res = _results()
    shared = json.loads(json.dumps(res["rows"][1]))  # GNS_p's run, at the paper's setting too
    shared.update(relax_kind="paper", label="GNS_p (paper's setting)")
    res["rows"].append(shared)
    written = write_report(res, RunStore(tmp_path / "runs"), tmp_path / "report", assets=lambda r, f: [])
    pages = sorted(p.name for p in written if p.parent.name == "runs")
    assert pages == ["a.html", "b.html"]
    page = (tmp_path / "report" / "runs" / "b.html").read_text()
    title = page.split("<h1>", 1)[1].split("</h1>", 1)[0]
    assert title.endswith("GNS_p") and "paper" not in title


def tune_recording(spec, tmp_path):
    """A Pipeline of `spec` tuned on made-up metrics: (pipeline, its choices, every relaxed
    candidate it rolled out, per scene)."""
    from bench.harness.pipeline import Pipeline

    seen = {}

    def wave(name, candidates):
        for c, ps in candidates.items():
            seen.setdefault(c[0], []).extend(ps)
        return {
            c: [(p, metrics(1e-3 / (1 + p.loops * p.alpha), 1e-6, 1e-4), {}) for p in ps]
            for c, ps in candidates.items()
        }

    pipe = Pipeline(spec, tmp_path / "runs", tmp_path / "data", echo=lambda _: None)
    choices = pipe.tune(wave)
    return pipe, choices, {s: [p for p in ps if p.enabled] for s, ps in seen.items()}


def tuning_rows(choices: dict) -> list[dict]:
    """results.json's "tuning" entries of a Pipeline.tune result (GNS tuned, no viscous step)."""
    return [
        {
            "scene": s,
            "model": "gns",
            "variant": v,
            "p": ch.p.as_dict(),
            "nu": None,
            "nu_reason": "",
            "margin": ch.margin,
            "alpha_limit": ch.alpha_limit,
            "guard": ch.guard,
            "trace": ch.trace,
        }
        for (s, _, v), ch in choices.items()
    ]


def test_a_scene_relaxed_without_momentum_tunes_evaluates_and_tabulates_that_way(tmp_path):
    # a preset that relaxes DAM 2D without momentum: every tuning candidate, the tuned and the
    # paper's-setting rows carry momentum=False, their runs are their own, and Table 3 says so;
    # the other scenes keep the authors' behaviour (no new key in their configs)
    from bench.harness.spec import Row
    from bench.reports.tables import table3

    spec = dataclasses.replace(load_benchmark_spec("cpu", scenes=["dam2d", "tgv2d"]), relax_without_momentum=("dam2d",))
    assert (
        load_benchmark_spec("paper").relax_without_momentum == load_benchmark_spec("cpu").relax_without_momentum == ()
    )
    pipe, choices, relaxed = tune_recording(spec, tmp_path)
    assert relaxed["dam2d"] and all(not p.momentum for p in relaxed["dam2d"])
    assert relaxed["tgv2d"] and all(p.momentum for p in relaxed["tgv2d"])
    assert all(not ch.p.momentum for c, ch in choices.items() if c[0] == "dam2d")
    assert not pipe.relax_for(Row("dam2d", "gns", "g", "paper"), choices).momentum
    assert pipe.relax_for(Row("tgv2d", "gns", "baseline", "paper"), choices).momentum
    rows = tuning_rows(choices)
    assert rows[0]["p"]["momentum"] is False and "momentum" not in rows[-1]["p"]
    t3 = table3({"tune_models": ["gns"], "relax_without_momentum": ["dam2d"], "tuning": rows})
    by_scene = {r[0]: r for r in t3.rows}
    assert by_scene["2D DAM"][-1] == "removed" and by_scene["2D TGV"][-1] == "carried"
    assert "without momentum (2D DAM)" in t3.notes
    assert "momentum" not in table3({"tune_models": ["gns"], "tuning": rows[-1:]}).header
    with pytest.raises(ValueError, match="relax_without_momentum: unknown scene"):
        from bench.harness.spec import _scene_names

        _scene_names({"relax_without_momentum": ["dam3d"]}, "relax_without_momentum", "spec")


def test_per_step_curves_of_several_seeds_show_the_mean_over_seeds_and_their_range(tmp_path):
    # seed s's test trajectories have MSE (s + 1) x step (two trajectories, 0.5x and 1.5x): the line is
    # the mean over seeds of each seed's mean, the band the lowest and highest seed; one seed keeps
    # the trajectory quantiles
    from bench.reports import plots

    store = RunStore(tmp_path / "runs")
    for s in range(3):
        f = store.folder(f"k{s}")
        f.mkdir(parents=True)
        lines = ["trajectory,metric,step,value"]
        lines += [
            f"{k},{m},{t},{(s + 1) * (t + 1) * (0.5 + k)}"
            for k in (0, 1)
            for m, _ in plots.CURVE_METRICS
            for t in range(4)
        ]
        (f / "metrics.csv").write_text("\n".join(lines) + "\n")
    row = {"scene": "tgv2d", "model": "gns", "label": "GNS", "status": "done", "key": "k0"}
    seeded = dict(row, replicates=[{"seed": s, "key": f"k{s}", "status": "done"} for s in range(3)])
    assert plots.seed_keys(seeded) == ["k0", "k1", "k2"] and plots.seed_keys(row) == ["k0"]
    by_seed = [plots.per_step_curves(plots.load_trajectory_metrics(store.folder(f"k{s}")), "mse") for s in range(3)]
    band = plots.seed_band(by_seed)
    steps = np.arange(4) + 1.0
    np.testing.assert_allclose(band["mean"], 2 * steps)  # seeds' means 1, 2, 3 x step
    np.testing.assert_allclose(band["low"], steps)
    np.testing.assert_allclose(band["high"], 3 * steps)
    drawn = []
    real_fill = plots._plt().Axes.fill_between

    def spy(ax, x, low, high, **kw):
        drawn.append((np.asarray(low), np.asarray(high)))
        return real_fill(ax, x, low, high, **kw)

    plots._plt().Axes.fill_between = spy
    try:
        for r in (seeded, row):
            drawn.clear()
            (png,) = plots.curves({"rows": [r]}, store, tmp_path)
            assert png.is_file() and len(drawn) == len(plots.CURVE_METRICS)
            low, high = drawn[0]  # the MSE panel
            if r is seeded:
                np.testing.assert_allclose(low, steps)
                np.testing.assert_allclose(high, 3 * steps)
            else:  # one seed: the two trajectories' quantiles (0.5x and 1.5x the step)
                assert np.all(low > 0.5 * steps) and np.all(high < 1.5 * steps) and np.all(low < high)
    finally:
        plots._plt().Axes.fill_between = real_fill


def test_the_seed_spread_table_gives_each_rows_coefficient_of_variation_over_seeds():
    from bench.reports.tables import all_tables, seed_spread_table

    def row(label, means_by_metric):
        n = len(next(iter(means_by_metric.values())))
        reps = [
            {
                "seed": s,
                "key": f"{label}{s}",
                "status": "done",
                "summary": {"metrics": {m: {"mean": v[s]} for m, v in means_by_metric.items()}},
            }
            for s in range(n)
        ]
        return {"scene": "rpf2d", "model": "gns", "variant": "g", "label": label, "status": "done", "replicates": reps}

    res = {
        "preset": "tiny",
        "rows": [
            row("GNS_g", {"mse": [1.0, 3.0], "sinkhorn": [2.0, 2.0], "ekin": [1.0, 2.0, 3.0][:2]}),
            row("GNS_g,p", {"mse": [1.0, 2.0, 3.0], "sinkhorn": [1.0, 1.0, 4.0], "ekin": [5.0, 5.0, 5.0]}),
        ],
    }
    t = seed_spread_table(res)
    cv = {r["Model"]: r for r in t.data.to_dict("records")}
    assert cv["GNS_g"]["seeds"] == 2 and cv["GNS_g,p"]["seeds"] == 3
    assert cv["GNS_g"]["CV MSE_n"] == pytest.approx(math.sqrt(2) / 2)  # sd of (1, 3) over their mean 2
    assert cv["GNS_g"]["CV Sinkhorn"] == 0
    assert cv["GNS_g,p"]["CV MSE_n"] == pytest.approx(0.5) and cv["GNS_g,p"]["CV Sinkhorn"] == pytest.approx(
        math.sqrt(3) / 2
    )
    # one seed per row: no spread to give, no table
    one = {"preset": "tiny", "rows": [dict(res["rows"][0], replicates=res["rows"][0]["replicates"][:1])]}
    assert seed_spread_table(one) is None
    assert "seed_spread" not in [x.name for x in all_tables(dict(_results(), rows=_results()["rows"]))]


def test_a_scene_relaxed_against_completed_walls_tunes_and_evaluates_that_way_and_table3_says_so(tmp_path):
    from bench.harness.spec import Row, _walled_scene_names
    from bench.reports.tables import table3

    spec = dataclasses.replace(load_benchmark_spec("cpu", scenes=["ldc2d", "tgv2d"]), relax_complete_walls=("ldc2d",))
    pipe, choices, relaxed = tune_recording(spec, tmp_path)
    assert relaxed["ldc2d"] and all(p.complete_walls and p.momentum for p in relaxed["ldc2d"])
    assert relaxed["tgv2d"] and not any(p.complete_walls for p in relaxed["tgv2d"])
    assert pipe.relax_for(Row("ldc2d", "gns", "baseline", "paper"), choices).complete_walls
    assert not pipe.relax_for(Row("tgv2d", "gns", "baseline", "paper"), choices).complete_walls
    rows = tuning_rows(choices)
    t3 = table3({"tune_models": ["gns"], "relax_complete_walls": ["ldc2d"], "tuning": rows})
    by_scene = {r[0]: r for r in t3.rows}
    assert by_scene["2D LDC"][-1] == "completed" and by_scene["2D TGV"][-1] == "as stored"
    assert "completed walls (2D LDC)" in t3.notes
    assert "walls" not in table3({"tune_models": ["gns"], "tuning": rows}).header
    with pytest.raises(ValueError, match=r"relax_complete_walls: \['tgv2d'\] have no walls"):
        _walled_scene_names({"relax_complete_walls": ["tgv2d"]}, "relax_complete_walls", "spec")


def test_a_generate_task_carries_the_presets_regularisation_in_its_key(tmp_path):
    """The verdict DAM's shifting and bulk summation key its generation: a run store that holds
    the authors'-scheme generation of the same scene and preset does not count it as done."""
    from bench.harness.pipeline import Pipeline

    def task(preset):
        return Pipeline(
            load_benchmark_spec(preset, scenes=["dam2d"]), tmp_path / "runs", tmp_path / "data"
        ).generate_task("dam2d")

    verdict, cpu = task("verdict"), task("cpu")
    assert verdict["config"]["solver_scheme"] == {"particle_shifting": 0.5, "bulk_summation": True}
    assert "solver_scheme" not in cpu["config"]  # the authors' scheme keys as it did
    unregularised = dict(verdict["config"])
    del unregularised["solver_scheme"]
    assert run_key(verdict["config"]) == verdict["key"] != run_key(unregularised)
