"""The rule of docs/verdict.md on hand-made cells: one per verdict, the stability cases, the spread."""

import math

import pytest

from bench.reports.verdict import VERDICTS, Comparison, excludes_no_change, judge, paired_log_ratios

L = math.log10


def cell(paper, ours, **kw):
    """A cell whose replicates are the given ratios (not logs)."""
    return Comparison(paper_ratio=paper, log_ratios=[L(r) for r in ours], **kw)


@pytest.mark.parametrize(
    "comparison, verdict",
    [
        # the paper: 10x lower; ours 5x and 4x lower: at least half the paper's log size (0.5 of 1)
        (cell(0.1, [0.2, 0.25]), "reproduced"),
        # ours 1.6x and 2.5x lower: mean log -0.3, under half of 1, spread excludes 1
        (cell(0.1, [0.625, 0.4]), "weaker"),
        # ours 3x and 5x higher where the paper is 10x lower
        (cell(0.1, [3.0, 5.0]), "opposite"),
        # ours 1.5x higher, clearly (1.45, 1.55): the other way but inside the 2x band
        (cell(0.1, [1.45, 1.55]), "not reproduced"),
        # ours within the band and the spread includes 1 (0.8 and 1.2)
        (cell(0.1, [0.8, 1.2]), "not reproduced"),
        # ours 10x lower on average but one replicate 100x lower, one 1x: not told from noise
        (cell(0.1, [0.01, 1.0]), "inconclusive"),
        # the paper: no change (1.05); ours 1.3x and 1.6x: inside the 2x band
        (cell(1.05, [1.3, 1.6]), "reproduced (no change)"),
        # the paper: no change; ours 5x and 6x higher
        (cell(1.05, [5.0, 6.0]), "not reproduced (ours changes)"),
        # the paper: no change; ours 4x on average but 1x and 16x
        (cell(1.05, [1.0, 16.0]), "inconclusive"),
        # the paper: 1.5x lower, between its no-change band and our resolution
        (cell(1 / 1.5, [0.1, 0.1]), "below resolution"),
        (cell(0.1, [0.2]), "inconclusive (no spread)"),
        (cell(0.1, [0.2, 0.25], baseline_skill=0.7), "inconclusive (baseline not learnt)"),
        (cell(0.1, [0.2, 0.25], baseline_skill=0.4, g_skill_ratio=1.6), "inconclusive (_g training weaker)"),
        # a _g training 1.3x its baseline's MSE_n / still: past the 1.2x it is held to
        (cell(0.1, [0.2, 0.25], baseline_skill=0.4, g_skill_ratio=1.3), "inconclusive (_g training weaker)"),
        (cell(0.1, [0.2, 0.25], baseline_skill=0.4, g_skill_ratio=1.15), "reproduced"),
    ],
)
def test_each_verdict_on_a_hand_made_cell(comparison, verdict):
    assert judge(comparison) == verdict


def test_stability_comes_first_and_is_never_excluded():
    # the baseline left the domain at step 146, the relaxed variant held: the paper's central claim,
    # whatever the means (they cover different steps) and even with one replicate
    assert judge(cell(0.5, [3.0], baseline_diverged_at=146)) == "reproduced (stability)"
    assert judge(cell(0.5, [0.1], variant_diverged_at=11)) == "opposite (stability)"
    assert judge(cell(0.5, [1.0], variant_diverged_at=11, baseline_diverged_at=9)) == "inconclusive (both diverged)"
    # a stability verdict is given even below resolution and for a baseline that has not learnt
    assert judge(cell(1 / 1.5, [1.0], baseline_diverged_at=5, baseline_skill=0.9)) == "reproduced (stability)"


def test_the_spread_is_the_standard_deviation_of_the_replicates():
    c = cell(0.1, [0.1, 1.0, 10.0])  # logs -1, 0, 1: mean 0, sample std 1
    assert c.ours_log == pytest.approx(0.0) and c.spread == pytest.approx(1.0)
    assert not excludes_no_change(0.0, 1.0)
    assert excludes_no_change(-1.01, 1.0) and excludes_no_change(1.01, 1.0)
    assert not excludes_no_change(-0.99, 1.0)
    assert cell(0.1, [0.5]).spread is None


def test_paired_log_ratios_skip_what_one_side_did_not_score():
    out = paired_log_ratios([0.1, None, 2.0, float("nan"), 0.0], [1.0, 1.0, 0.2, 1.0, 1.0])
    assert out == pytest.approx([-1.0, 1.0])


def test_every_verdict_the_rule_gives_is_listed():
    seen = set()
    for paper in (0.01, 0.1, 1 / 1.5, 1.0, 1.5, 10.0):
        for ours in ([0.01, 0.02], [0.5, 0.6], [0.9, 1.1], [2.5, 3.0], [100.0, 50.0], [0.01, 1.0], [1.0]):
            for kw in ({}, {"baseline_diverged_at": 3}, {"variant_diverged_at": 3}, {"baseline_skill": 0.9}):
                seen.add(judge(cell(paper, ours, **kw)))
    assert seen <= set(VERDICTS)
