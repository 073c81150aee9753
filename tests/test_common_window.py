"""The ratios over the steps both sides held (bench/reports/common_window.py), on a hand-made
store: two seeds, a baseline that diverges, the expected means worked out by hand."""

import csv
import math

import pytest

from bench.reports.common_window import common_window_ratios


def _run(store, key, series, diverged):
    """series: {trajectory: {metric: [values at rollout steps 1, 2, ...]}}; diverged: {trajectory: step}."""
    folder = store / "store" / key
    folder.mkdir(parents=True)
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trajectory", "metric", "step", "frame", "value"])
        for k, metrics in series.items():
            for m, values in metrics.items():
                for step, v in enumerate(values, start=1):
                    w.writerow([k, m, step, step + 5, v])
    return {
        "seed": int(key[-1]),
        "key": key,
        "status": "done",
        "summary": {
            "split": "test",
            "trajectories": [{"trajectory": k, "diverged_step": diverged.get(k)} for k in series],
        },
    }


def _row(label, relax_kind, reps):
    return {
        "scene": "ldc2d",
        "model": "gns",
        "variant": "baseline",
        "label": label,
        "relax_kind": relax_kind,
        "relax": {},
        "status": "done",
        "replicates": reps,
        **reps[0],
    }


def test_ratios_cover_only_the_steps_before_the_pairs_first_divergence(tmp_path):
    nan = float("nan")
    # seed 0: the baseline's trajectory 1 diverges at step 3, so steps 1-2 of both trajectories count
    b0 = _run(tmp_path, "base_s0", {0: {"ekin": [1, 1, 1, 1]}, 1: {"ekin": [2, 4, nan, nan]}}, {1: 3})
    v0 = _run(tmp_path, "relx_s0", {0: {"ekin": [2, 2, 9, 9]}, 1: {"ekin": [3, 3, 9, 9]}}, {})
    # seed 1: the baseline diverges at step 4: steps 1-3
    b1 = _run(tmp_path, "base_s1", {0: {"ekin": [1, 2, 3, nan]}}, {0: 4})
    v1 = _run(tmp_path, "relx_s1", {0: {"ekin": [1, 1, 1, 5]}}, {})
    # a pair in which neither diverged is not listed
    h0 = _run(tmp_path, "held_s0", {0: {"ekin": [1, 1, 1, 1]}, 1: {"ekin": [1, 1, 1, 1]}}, {})
    results = {
        "rows": [
            _row("GNS", "none", [b0, b1]),
            _row("GNS_p", "relax", [v0, v1]),
        ],
        "runs_dir": str(tmp_path),
    }
    (pair,) = common_window_ratios(results)
    assert (pair["label"], pair["base_label"]) == ("GNS_p", "GNS")
    assert [(e["seed"], e["last"]) for e in pair["seeds"]] == [(0, 2), (1, 3)]
    # seed 0: variant (2 + 3) / 2 = 2.5 over baseline (1 + 3) / 2 = 2; seed 1: 1 over 2
    seed0, seed1 = 2.5 / 2.0, 1.0 / 2.0
    assert [e["ekin"] for e in pair["seeds"]] == pytest.approx([seed0, seed1])
    assert pair["ratio"]["ekin"] == pytest.approx(math.sqrt(seed0 * seed1))
    assert pair["range"]["ekin"] == pytest.approx([seed1, seed0])
    assert pair["ratio"]["mse"] is None  # not measured in these runs
    results["rows"][1] = _row("GNS_p", "relax", [h0])
    results["rows"][0] = _row("GNS", "none", [_run(tmp_path, "good_s0", {0: {"ekin": [1, 1]}}, {})])
    assert common_window_ratios(results) == []
