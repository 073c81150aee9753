"""The time per stage of a `bench run all`, as the CLI prints it and the report's header shows it.

A resumed chain reuses runs from the store, so its own stage times are not what the results
cost. Each stage that reused runs says how many and the minutes they took when they were computed
(the sum of their walls: worker-minutes, which a pool of workers overlaps)."""

from __future__ import annotations

from typing import Any


def stage_times_text(results: dict[str, Any]) -> str:
    """'datasets 15.2 min, train 7.4 min (20 of 21 runs reused, 172.0 worker-min when computed), ...'."""
    reuse = results.get("stage_runs") or {}
    parts = []
    for name, seconds in (results.get("stage_s") or {}).items():
        text = f"{name} {seconds / 60:.1f} min"
        r = reuse.get(name) or {}
        if r.get("reused"):
            text += (
                f" ({int(r['reused'])} of {int(r['runs'])} runs reused, "
                f"{r.get('reused_wall_s', 0.0) / 60:.1f} worker-min when computed)"
            )
        parts.append(text)
    return ", ".join(parts)
