"""The paper's three-step relaxation tuning (§3), as pure selection functions.

On the validation split: (1) alpha over the grid with loops = 1, beta = 0; (2) loops over the grid
at the best alpha (the 1-loop winner stays a candidate); (3) beta over the grid at the best alpha
and loops, kept only if it lowers the score by more than `viscous_min_gain` (relative, on the
geometric mean); otherwise the chain has no viscous row and the trace says why.

Score: mean of log10 of MSE, Sinkhorn and MSE_Ekin, i.e. the log of their geometric mean: the
three metrics of the paper's tables, none allowed to dominate by its scale. A configuration
with any diverged validation rollout scores +inf and is never chosen; ties keep the earlier
(simpler) candidate.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from bench.relax import RelaxParams

SCORE_METRICS = ("mse", "sinkhorn", "ekin")
FLOOR = 1e-20  # Sinkhorn can come out a hair below 0 by round-off


def score(summary_metrics: dict[str, Any]) -> float:
    if summary_metrics.get("diverged", {}).get("count", 0):
        return math.inf
    logs = []
    for name in SCORE_METRICS:
        v = (summary_metrics.get(name) or {}).get("mean")
        if v is None or not math.isfinite(v):
            return math.inf
        logs.append(math.log10(max(v, FLOOR)))
    return sum(logs) / len(logs)


def best(candidates: Sequence[tuple[RelaxParams, dict[str, Any]]]) -> tuple[RelaxParams, float]:
    """The lowest-scoring candidate (the first on ties)."""
    chosen, chosen_score = None, math.inf
    for params, metrics in candidates:
        s = score(metrics)
        if chosen is None or s < chosen_score:
            chosen, chosen_score = params, s
    return chosen, chosen_score


def alpha_candidates(alpha_grid: Sequence[float]) -> list[RelaxParams]:
    return [RelaxParams(1, a) for a in alpha_grid]


def loops_candidates(alpha: float, loops_grid: Sequence[int]) -> list[RelaxParams]:
    return [RelaxParams(1, alpha)] + [RelaxParams(n, alpha) for n in loops_grid if n != 1]


def beta_candidates(p: RelaxParams, beta_grid: Sequence[float]) -> list[RelaxParams]:
    return [RelaxParams(p.loops, p.alpha, b) for b in beta_grid]


def viscous_decision(p_score: float, nu: RelaxParams | None, nu_score: float, min_gain: float) -> tuple[RelaxParams | None, str]:
    """(kept beta config or None, why). Gain = relative reduction of the geometric-mean score."""
    if nu is None or not math.isfinite(nu_score):
        return None, "no viscous configuration without divergence"
    if not math.isfinite(p_score):
        return nu, "the pressure-only configuration diverged; the viscous one did not"
    gain = 1.0 - 10 ** (nu_score - p_score)
    if gain > min_gain:
        return nu, f"beta={nu.beta:g} lowers the geometric mean of MSE, Sinkhorn, MSE_Ekin by {100 * gain:.1f}% (> {100 * min_gain:.0f}%)"
    return None, f"best beta={nu.beta:g} changes the geometric mean by {-100 * gain:+.1f}% (needs a gain > {100 * min_gain:.0f}%): no viscous term"
