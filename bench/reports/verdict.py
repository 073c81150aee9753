"""The rule that judges one of the paper's variant / baseline ratios at this scale (docs/verdict.md).

Pure functions of hand-checkable inputs: the paper's ratio, our replicate log ratios, the two
sides' divergence and skill; `Comparison` holds one cell, `judge` gives its verdict."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

RESOLUTION = math.log10(2.0)  # a paper effect is judged from 2x on; also our no-change band
PAPER_NO_CHANGE = math.log10(1.1)  # the paper's own values within 10%: its no-change cells
NOT_LEARNT = 0.5  # a baseline MSE_n / still above this has not learnt the flow
# a `_g` model this many times the baseline's MSE_n / still judges its training, not the force
# treatment: a `_g` training is held to within 1.2x of its baseline's skill
G_WEAKER = 1.2

VERDICTS = (
    "reproduced",
    "weaker",
    "not reproduced",
    "opposite",
    "reproduced (no change)",
    "not reproduced (ours changes)",
    "reproduced (stability)",
    "opposite (stability)",
    "inconclusive",
    "inconclusive (both diverged)",
    "inconclusive (baseline not learnt)",
    "inconclusive (_g training weaker)",
    "inconclusive (no spread)",
    "below resolution",
)
# a paper row whose viscous step the tuning did not keep: our chain has no such row, by choice
NOT_CHOSEN = "not chosen by tuning (no viscous step)"


@dataclass(frozen=True)
class Comparison:
    """One cell of paper_vs_ours: the paper's ratio and ours, with what the rule needs."""

    paper_ratio: float
    # our log10 ratios, one per replicate (paired test trajectories); empty: none scored
    log_ratios: Sequence[float] = field(default_factory=tuple)
    variant_diverged_at: int | None = None  # first diverged step of the variant's rollouts
    baseline_diverged_at: int | None = None
    baseline_skill: float | None = None  # the baseline's MSE_n / still
    g_skill_ratio: float | None = None  # a `_g` model's MSE_n / still over its baseline's

    @property
    def paper_log(self) -> float:
        return math.log10(self.paper_ratio)

    @property
    def ours_log(self) -> float | None:
        finite = [v for v in self.log_ratios if math.isfinite(v)]
        return sum(finite) / len(finite) if finite else None

    @property
    def spread(self) -> float | None:
        """The replicates' standard deviation (None with fewer than two)."""
        finite = [v for v in self.log_ratios if math.isfinite(v)]
        if len(finite) < 2:
            return None
        m = sum(finite) / len(finite)
        return math.sqrt(sum((v - m) ** 2 for v in finite) / (len(finite) - 1))


def excludes_no_change(mean: float, spread: float) -> bool:
    """Does [mean - spread, mean + spread] leave out 0 (a ratio of 1)?"""
    return mean - spread > 0 or mean + spread < 0


def judge(c: Comparison) -> str:
    """The verdict of one cell, by the rule of docs/verdict.md (the first that applies)."""
    v_div, b_div = c.variant_diverged_at is not None, c.baseline_diverged_at is not None
    if b_div and v_div:
        return "inconclusive (both diverged)"
    if b_div:
        return "reproduced (stability)"
    if v_div:
        return "opposite (stability)"
    p = c.paper_log
    if PAPER_NO_CHANGE <= abs(p) < RESOLUTION:
        return "below resolution"
    if c.baseline_skill is not None and c.baseline_skill > NOT_LEARNT:
        return "inconclusive (baseline not learnt)"
    if c.g_skill_ratio is not None and c.g_skill_ratio >= G_WEAKER:
        return "inconclusive (_g training weaker)"
    o, s = c.ours_log, c.spread
    if o is None or s is None:
        return "inconclusive (no spread)"
    clear = excludes_no_change(o, s)
    if abs(p) < PAPER_NO_CHANGE:
        if abs(o) < RESOLUTION:
            return "reproduced (no change)"
        return "not reproduced (ours changes)" if clear else "inconclusive"
    if clear:
        if (o < 0) == (p < 0):
            return "reproduced" if abs(o) >= 0.5 * abs(p) else "weaker"
        return "opposite" if abs(o) >= RESOLUTION else "not reproduced"
    return "not reproduced" if abs(o) < RESOLUTION else "inconclusive"


def is_judged(verdict: str) -> bool:
    return verdict not in ("below resolution", NOT_CHOSEN)


def is_reproduced(verdict: str) -> bool:
    return verdict.startswith("reproduced")


def paired_log_ratios(variant: Sequence[float | None], baseline: Sequence[float | None]) -> list[float]:
    """log10(variant_k / baseline_k) over the test trajectories k both sides scored (finite, > 0)."""
    out = []
    for a, b in zip(variant, baseline):
        if a is not None and b is not None and a > 0 and b > 0 and math.isfinite(a) and math.isfinite(b):
            out.append(math.log10(a / b))
    return out
