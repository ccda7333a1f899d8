"""Request and result of the planner (the API that the CLI and mission code call)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CRITERIA = ("min-time", "min-consumption", "stpp-min-consumption", "stpp-min-time")
#: STPP transcriptions (ground_station/planner/stpp.py): the paper's RK2 collocation, or RK4
#: multiple shooting on a coarse grid (fast: the in-mission replanner's).
TRANSCRIPTIONS = ("collocation", "shooting")


@dataclass(frozen=True)
class PlanRequest:
    """What to plan. ``failed`` thrusters are 1-based; ``c_t`` gives T = c_t · params.tmin_reference.

    With ``thrust_bounds`` those bounds are what every thruster may deliver (a failed thruster's
    bounds then say what it delivers: [0, 0] dead, [s, s] stuck) and ``failed`` is recorded only.
    """

    criterion: str  # "min-time" | "min-consumption" | "stpp-min-consumption" | "stpp-min-time"
    x0: np.ndarray  # 12
    xT: np.ndarray  # 12  # noqa: N815 (the API name)
    failed: tuple[int, ...] = ()
    c_t: float | None = None
    n_intervals: int = 1000
    p: int = 2
    junction: float | None = None
    transcription: str = "collocation"  # STPP only: one of TRANSCRIPTIONS
    n_starts: int | None = None  # STPP only: multi-start size (None: stpp.N_STARTS)
    start_iterations: int | None = None  # STPP only: IPOPT iteration cap of one start (None: default)
    enough_converged: int | None = None  # STPP only: end the multi-start once this many starts converged
    #: Per-thruster delivered-thrust bounds (min (8,), max (8,)) N from a fault identification
    #: (dead [0, 0], stuck at s [s, s], weak g x Table II); None: Table II with ``failed`` at 0 N.
    thrust_bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    agree_stop: int | None = None  # STPP only: end it once this many starts agree (None: default, 0: never)


@dataclass
class PlanResult:
    """A plan and how it was found.

    ``knot_times``/``knot_thrusts`` are the thrust the vehicle executes: linear interpolation
    between consecutive knots. Two knots may share a time (a jump): the later one applies from
    that time on. A full-problem plan (thrust constant on each RK2 interval) has two knots per
    interval, (t_k, γ_k) and (t_{k+1}, γ_k), so it is piecewise constant, never smoothed; an STPP
    plan has two equal knots per arc and a straight line across each junction.
    """

    request: PlanRequest
    success: bool
    status: str
    iterations: int
    solve_time: float
    n_variables: int
    duration: float
    consumption: float
    times: np.ndarray
    states: np.ndarray
    knot_times: np.ndarray
    knot_thrusts: np.ndarray
    final_state_error: float
    stages: list[dict] = field(default_factory=list)


@dataclass
class Solution:
    """What a strategy (full.py, stpp.py) hands back to :func:`api.solve` before verification."""

    success: bool
    status: str
    n_variables: int
    times: np.ndarray
    states: np.ndarray
    knot_times: np.ndarray
    knot_thrusts: np.ndarray
