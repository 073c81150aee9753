"""How often a neighbour list that overflows is re-allocated and the step redone before giving up
(the model graph, the relaxation's and the metrics' 3 dx lists alike), and the error then."""

from __future__ import annotations

MAX_REALLOCATIONS = 20


class StillOverflowing(RuntimeError):
    def __init__(self, what: str):
        super().__init__(f"{what} neighbour list still overflows after {MAX_REALLOCATIONS} re-allocations")
