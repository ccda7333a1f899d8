"""Deterministic choice among multi-start outcomes, and how many starts agreed.

The planner must give the same plan for the same request on any machine load and with any
number of worker processes: outcomes are kept in start order (never completion order), and the
best is chosen by objective with ties (objectives within :data:`TIE_RTOL`) broken by the lower
start index. Each start is itself deterministic (seeded guesses, iteration caps, single-threaded
linear algebra), so the same request gives the same plan bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ground_station.planner.solver import SolveOutcome

#: Objectives this close (relative) are a tie: the lower start index wins.
TIE_RTOL = 1e-9
#: Converged starts within this (relative) of the best objective count as agreeing with it (a
#: coarse-grid optimum: starts in the same basin differ in the 4th digit).
AGREE_RTOL = 1e-3


@dataclass(frozen=True)
class Choice:
    """The chosen start (index into the outcomes) and the agreement count."""

    index: int | None  # None: no start converged
    converged: int  # starts that converged
    agreeing: int  # converged starts within AGREE_RTOL of the best objective (the best included)
    total: int

    def summary(self) -> dict:
        """A stage entry for the result's ``stages``."""
        return {"stage": "multistart", "chosen_start": None if self.index is None else self.index + 1,
                "converged": self.converged, "agreeing": self.agreeing, "starts": self.total}


def _close(a: float, b: float, rtol: float) -> bool:
    return abs(a - b) <= rtol * max(1.0, abs(a), abs(b))


def choose(outcomes: Sequence[SolveOutcome]) -> Choice:
    """The best converged outcome: lowest objective, the lower start index among (near) ties."""
    ok = [i for i, o in enumerate(outcomes) if o.success]
    if not ok:
        return Choice(None, 0, 0, len(outcomes))
    low = min(outcomes[i].objective for i in ok)
    tied = [i for i in ok if _close(outcomes[i].objective, low, TIE_RTOL)]
    agree = sum(_close(outcomes[i].objective, low, AGREE_RTOL) for i in ok)
    return Choice(tied[0], len(ok), agree, len(outcomes))
