"""The paper's three-step relaxation tuning (§3), as pure selection functions.

On the validation split: (1) alpha over the grid with loops = 1, beta = 0; (2) loops over the grid
at the best alpha (the 1-loop winner stays a candidate); (3) beta over the grid at the best alpha
and loops, kept only if it lowers the score by more than `viscous_min_gain` (relative, on the
geometric mean); otherwise the chain has no viscous row and the trace says why.

Score: mean of log10 of MSE, Sinkhorn and MSE_Ekin, i.e. the log of their geometric mean: the
three metrics of the paper's tables, none allowed to dominate by its scale. A configuration
with any diverged validation rollout scores +inf and is never chosen; ties keep the earlier
(simpler) candidate.

Stability margin (`alpha_margin` m > 1 in experiments/benchmark.yaml): a configuration (loops,
alpha) is chosen only if the same loops at m x alpha also kept every validation rollout alive.
Each step therefore also runs these probes (those not already on its grid); they are never
chosen themselves. An alpha that merely survives the few validation rollouts sits at the edge of
the stable range, and the test split, or a longer horizon, then falls over it. Where no
candidate keeps the margin, the best surviving one is chosen and Table 3 says the margin is not met.
"""

from __future__ import annotations

import dataclasses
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


def relax_key(p: RelaxParams) -> tuple:
    """(loops, alpha, beta) rounded to 12 digits, and momentum / complete_walls where they differ
    from the authors' behaviour: equal for a probe and the grid value it lands on."""
    c = p.carried
    key = (p.loops, float(f"{p.alpha:.12g}"), float(f"{p.beta:.12g}")) + (
        () if c == 1 else (False,) if c == 0 else (c,)
    )
    return key + (("complete_walls",) if p.complete_walls else ())


def probe(p: RelaxParams, margin: float) -> RelaxParams:
    """The configuration whose survival gives p its margin: the same loops, beta and flags at margin x alpha."""
    return dataclasses.replace(p, alpha=float(f"{margin * p.alpha:.12g}"))


def with_probes(
    candidates: Sequence[RelaxParams], margin: float, already: Sequence[RelaxParams] = ()
) -> list[RelaxParams]:
    """The candidates, then the margin probes neither among them nor `already` run (none for margin <= 1)."""
    out = list(candidates)
    if margin > 1:
        seen = {relax_key(p) for p in (*out, *already)}
        for p in candidates:
            q = probe(p, margin)
            if relax_key(q) not in seen:
                seen.add(relax_key(q))
                out.append(q)
    return out


def survived(metrics: dict[str, Any]) -> bool:
    """Every rollout of the run stayed alive (no divergence, finite scores)."""
    return math.isfinite(score(metrics))


def best_with_margin(
    results: Sequence[tuple[RelaxParams, dict[str, Any]]], candidates: Sequence[RelaxParams], margin: float
) -> tuple[RelaxParams, float, str]:
    """(choice, its score, what Table 3 says of the margin) among `candidates`, using the results
    of the candidates and their probes. Without a margin (m <= 1) this is `best`."""
    by = {relax_key(p): m for p, m in results}
    pool = [(p, by[relax_key(p)]) for p in candidates if relax_key(p) in by]
    if margin <= 1:
        p, s = best(pool)
        return p, s, "no margin asked"
    kept = [(p, m) for p, m in pool if survived(by.get(relax_key(probe(p, margin)), {"diverged": {"count": 1}}))]
    if kept:
        p, s = best(kept)
        if math.isfinite(s):
            q = probe(p, margin)
            return p, s, f"{margin:g}x alpha ({q.alpha:g} at {q.loops} loop{'s' if q.loops > 1 else ''}) survives"
    p, s = best(pool)
    if not math.isfinite(s):
        return p, s, "no configuration survives"
    return p, s, f"not met: {margin:g}x alpha diverges for every surviving configuration"


GUARD_METRICS = (("mse", "MSE"), ("sinkhorn", "Sinkhorn"), ("ekin", "MSE_Ekin"))


def excess(metrics: dict[str, Any], reference: dict[str, Any]) -> tuple[float, str]:
    """(the largest ratio of a guarded metric over the unrelaxed model's, that metric's name); 0
    where the reference has no finite positive value to compare with (a diverged unrelaxed model)."""
    worst, name = 0.0, ""
    if not survived(reference):
        return worst, name
    for key, label in GUARD_METRICS:
        ref = (reference.get(key) or {}).get("mean")
        v = (metrics.get(key) or {}).get("mean")
        if ref is None or v is None or not (math.isfinite(ref) and ref > 0):
            continue
        r = v / ref if math.isfinite(v) else math.inf
        if r > worst:
            worst, name = r, label
    return worst, name


def guarded(
    results: Sequence[tuple[RelaxParams, dict[str, Any]]],
    candidates: Sequence[RelaxParams],
    reference: dict[str, Any] | None,
    factor: float | None,
) -> tuple[list[RelaxParams], str]:
    """(the candidates the metric guard allows, what Table 3 says of it): no configuration whose
    validation MSE, Sinkhorn or MSE_Ekin is more than `factor` x the unrelaxed model's (a selection
    score that is a mean of logs would otherwise buy a decade less Sinkhorn with a decade more
    E_kin error). Where every surviving candidate breaks it, the one with the smallest excess is
    kept alone, and the note names it. No guard (factor None) or no reference: all candidates."""
    if factor is None or reference is None:
        return list(candidates), ""
    by = {relax_key(p): m for p, m in results}
    alive = [(p, by[relax_key(p)]) for p in candidates if relax_key(p) in by and survived(by[relax_key(p)])]
    if not survived(reference):
        return list(candidates), "no guard: the unrelaxed model diverged"
    within = [p for p, m in alive if excess(m, reference)[0] <= factor]
    if not alive:
        return list(candidates), ""
    if len(within) == len(alive):
        return within, f"all within {factor:g}x"
    if within:
        out = [
            f"{p.label()} ({excess(m, reference)[0]:.2g}x {excess(m, reference)[1]})"
            for p, m in alive
            if p not in within
        ]
        return within, f"{len(alive) - len(within)} of {len(alive)} beyond {factor:g}x: " + ", ".join(out)
    p, m = min(alive, key=lambda e: excess(e[1], reference)[0])
    r, name = excess(m, reference)
    return [p], f"every surviving configuration beyond {factor:g}x; kept the least ({p.label()}, {r:.2g}x {name})"


def largest_surviving_alpha(
    results: Sequence[tuple[RelaxParams, dict[str, Any]]], loops: int
) -> tuple[float | None, bool]:
    """(the largest alpha at `loops` below which every tried alpha survived, whether a larger one
    was tried and diverged): the stability limit as the validation split shows it."""
    tried = sorted((p.alpha, survived(m)) for p, m in results if p.loops == loops and p.beta == 0 and p.alpha > 0)
    limit = None
    for a, ok in tried:
        if not ok:
            return limit, True
        limit = a
    return limit, False


def alpha_candidates(
    alpha_grid: Sequence[float], momentum: bool = True, complete_walls: bool = False
) -> list[RelaxParams]:
    return [RelaxParams(1, a, momentum=momentum, complete_walls=complete_walls) for a in alpha_grid]


def loops_candidates(alpha: RelaxParams, loops_grid: Sequence[int]) -> list[RelaxParams]:
    """The loops of step 2 at the 1-loop choice `alpha` (its alpha and flags)."""
    return [dataclasses.replace(alpha, loops=n) for n in (1, *(n for n in loops_grid if n != 1))]


def beta_candidates(p: RelaxParams, beta_grid: Sequence[float]) -> list[RelaxParams]:
    return [dataclasses.replace(p, beta=b) for b in beta_grid]


def viscous_decision(
    p_score: float, nu: RelaxParams | None, nu_score: float, min_gain: float
) -> tuple[RelaxParams | None, str]:
    """(kept beta config or None, why). Gain = relative reduction of the geometric-mean score."""
    if nu is None or not math.isfinite(nu_score):
        return None, "no viscous configuration without divergence"
    if not math.isfinite(p_score):
        return nu, "the pressure-only configuration diverged; the viscous one did not"
    gain = 1.0 - 10 ** (nu_score - p_score)
    if gain > min_gain:
        return (
            nu,
            f"beta={nu.beta:g} lowers the geometric mean of MSE, Sinkhorn, MSE_Ekin by {100 * gain:.1f}% (> "
            f"{100 * min_gain:.0f}%)",
        )
    return (
        None,
        f"best beta={nu.beta:g} changes the geometric mean by {-100 * gain:+.1f}% (needs a gain > "
        f"{100 * min_gain:.0f}%): no viscous term",
    )
