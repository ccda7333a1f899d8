"""Replanning after a thruster failure: from the vehicle's current state to the mission's target.

Frames. The vehicle reports ODOMETRY in the *mission frame* (origin and x axis at the pose where
the mission's first playback started; the original plan's coordinates). A new plan, like every
plan, is played back relative to the pose where *its* playback starts. So the replan is posed in
the frame anchored at the current pose (:func:`replan_frame`): x0 = the current state with its
position and heading zeroed (roll, pitch, body velocities and rates kept: not from rest), and xT
= the mission's target expressed in that frame.

Replanners (one interface, :class:`Replanner`):

- ``stpp`` (:class:`StppReplanner`, default): the STPP planner (``ground_station.planner``),
  minimum time with p switchings from that state, the failed thrusters at zero, on the RK4
  multiple-shooting grid with budgets in counts, never in wall time (so the same state gives the
  same plan on any machine load): at most ``n_starts`` seeded starts of at most
  ``start_iterations`` IPOPT iterations each, stopping once ``enough_converged`` have converged
  (1–4 s a replan on the development machine; the collocation grid takes 3–6 s with outliers);
- ``rollout`` (:class:`RolloutReplanner`): a guidance law flown on the model
  (ground_station/mission/rollout.py), not optimal; kept as an alternative.

Faulty thrusters. A replan is given the failed set and, from the vehicle's identification
(ground_station/mission/faults.py), per-thruster *delivered-thrust* bounds: dead [0, 0], stuck at
s [s, s] (a thrust the others must cancel), weak g x Table II. The plan's knots are delivered
thrusts; the plan records the bounds (``Plan.thrust_bounds``) and the flight controller maps
delivered thrust to commands.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from odin_fc.model import VehicleParams, controllability, default_params
from odin_fc.model.frames import relative_state
from odin_fc.model.params import N_STATES, FloatArray
from odin_fc.plan import Plan

if TYPE_CHECKING:  # the planner package is optional at runtime
    from ground_station.planner import PlanResult

#: Per-thruster delivered-thrust bounds (lower (8,), upper (8,)) N.
Bounds = tuple[FloatArray, FloatArray]

REPLANNERS = ("stpp", "rollout")
DEFAULT_REPLANNER = "stpp"


class ReplanError(RuntimeError):
    """No new plan: the message says why (uncontrollable, solver failure, ...)."""


def relative_to(anchor: FloatArray, state: FloatArray) -> FloatArray:
    """``state`` expressed in the frame anchored at ``anchor``'s position and heading (12-state).

    The same rule as the vehicle's ``odin_fc.model.frames.relative_state``: position shifted
    and turned by −ψ_anchor, yaw relative, everything else unchanged.
    """
    return relative_state(anchor, state)


def replan_frame(current: FloatArray, target: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(x0, xT) of the replan, in the frame anchored at the current pose (see the module doc)."""
    current = np.asarray(current, dtype=float).reshape(N_STATES)
    return relative_to(current, current), relative_to(current, np.asarray(target, dtype=float))



@dataclass(frozen=True)
class Replan:
    """A new plan and what it was made from."""

    plan: Plan
    method: str
    seconds: float  # wall time of the solve
    state: FloatArray  # the vehicle state it starts from (mission frame)
    failed: tuple[int, ...]
    bounds: Bounds | None = None  # delivered-thrust bounds it was planned with (None: failed at 0)


class Replanner(Protocol):
    """Makes a plan from x0 to xT (plan frame) without the ``failed`` thrusters (or within ``bounds``)."""

    name: str
    #: What made the last plan: ``name``, or e.g. "rollout (fallback: ...)" for a fallback.
    last_method: str

    def prepare(self) -> None:
        """Do the one-off set-up (building, compiling) now, so the first replan is fast."""
        ...

    def make(self, x0: FloatArray, xT: FloatArray, failed: tuple[int, ...],
             bounds: Bounds | None = None) -> Plan:
        """The new plan; :class:`ReplanError` when there is none."""
        ...


class RolloutReplanner:
    """The fast replanner (guidance rollout on the model)."""

    name = "rollout"
    last_method = "rollout"

    def __init__(self, params: VehicleParams | None = None) -> None:
        from ground_station.mission.rollout import RolloutPlanner

        self._planner = RolloutPlanner(params)

    def prepare(self) -> None:
        """Nothing to prepare: the rollout needs no set-up."""

    def make(self, x0: FloatArray, xT: FloatArray, failed: tuple[int, ...],
             bounds: Bounds | None = None) -> Plan:
        """Rollout plan; a guidance failure becomes a :class:`ReplanError`."""
        from ground_station.mission.rollout import RolloutError

        try:
            note = replan_note("rollout", failed, bounds, self._planner.params)
            return self._planner.plan(x0, xT, failed, note=note, bounds=bounds)
        except RolloutError as exc:
            raise ReplanError(f"rollout replanner: {exc}") from None


class StppReplanner:
    """STPP_p minimum time from the current state (the paper's planner, shooting grid)."""

    name = "stpp"
    last_method = "stpp"

    #: IPOPT iterations one start may take: converged replan starts take 15–70 (bench_replan).
    START_ITERATIONS = 100
    #: The multi-start ends once this many starts have converged (the best of them is used).
    ENOUGH_CONVERGED = 2

    def __init__(self, params: VehicleParams | None = None, p: int = 2, n_starts: int = 4) -> None:
        self.params = params or default_params()
        self.p = p
        self.n_starts = n_starts
        #: The planner's result of the last :meth:`make` (its stages say where the time went).
        self.last_result: PlanResult | None = None

    def prepare(self) -> None:
        """Build and compile the shooting NLP's blocks (≈ 7 s the first time on a machine)."""
        from ground_station.planner.stpp import replan_grid, stpp_problem

        junction = self.params.junction_duration
        stpp_problem(self.params, self.p, junction, "time", replan_grid(8.0, junction))

    def make(self, x0: FloatArray, xT: FloatArray, failed: tuple[int, ...],
             bounds: Bounds | None = None) -> Plan:
        """Solve ``stpp-min-time`` (shooting) and convert the result into a plan."""
        try:
            from ground_station.planner import PlanningError, PlanRequest, solve
        except ImportError as exc:  # the planner package is optional at runtime
            raise ReplanError(f"stpp replanner: the planner is not available ({exc})") from None
        from ground_station.planner_io import plan_from_result
        from odin_fc.plan import PlanError

        request = PlanRequest(criterion="stpp-min-time", x0=np.asarray(x0, dtype=float),
                              xT=np.asarray(xT, dtype=float), failed=tuple(failed), p=self.p,
                              transcription="shooting", n_starts=self.n_starts,
                              start_iterations=self.START_ITERATIONS, enough_converged=self.ENOUGH_CONVERGED,
                              thrust_bounds=None if bounds is None else (
                                  tuple(float(v) for v in bounds[0]), tuple(float(v) for v in bounds[1])))
        self.last_result = None
        try:
            result = solve(request, self.params)
        except PlanningError as exc:
            raise ReplanError(f"stpp replanner: {exc}") from None
        self.last_result = result
        if not result.success:
            raise ReplanError(f"stpp replanner: no verified plan ({result.status})")
        try:
            # No recorded command: `odin-gs plan` has no shooting grid or iteration budgets.
            note = replan_note("stpp", failed, bounds, self.params)
            return plan_from_result(result, self.params, note=note)
        except PlanError as exc:
            raise ReplanError(f"stpp replanner: {exc}") from None


class FallbackReplanner:
    """The primary replanner, and the secondary one when the primary finds no plan.

    A vehicle in FAULT_HOLD is better served by a non-optimal plan now than by none: the
    secondary's plan is used and the primary's reason is kept in ``last_method``.
    """

    def __init__(self, primary: Replanner, secondary: Replanner) -> None:
        self.primary, self.secondary = primary, secondary
        self.name = primary.name
        self.last_method = primary.name

    def prepare(self) -> None:
        """Prepare both."""
        self.primary.prepare()
        self.secondary.prepare()

    def make(self, x0: FloatArray, xT: FloatArray, failed: tuple[int, ...],
             bounds: Bounds | None = None) -> Plan:
        """The primary's plan, else the secondary's; ReplanError only when both fail."""
        try:
            plan = self.primary.make(x0, xT, failed, bounds)
            self.last_method = self.primary.last_method
            return plan
        except ReplanError as first:
            try:
                plan = self.secondary.make(x0, xT, failed, bounds)
            except ReplanError as second:
                raise ReplanError(f"{first}; then {second}") from None
            self.last_method = f"{self.secondary.last_method} (fallback: {first})"
            return plan


def make_replanner(name: str, params: VehicleParams | None = None) -> Replanner:
    """The replanner called ``name`` (one of :data:`REPLANNERS`); ``stpp`` falls back to the rollout."""
    if name == "rollout":
        return RolloutReplanner(params)
    if name == "stpp":
        return FallbackReplanner(StppReplanner(params), RolloutReplanner(params))
    raise ValueError(f"replanner: '{name}' is not one of {', '.join(REPLANNERS)}")


def replan_note(method: str, failed: tuple[int, ...], bounds: Bounds | None,
                params: VehicleParams | None = None) -> str:
    """The plan's note: which replanner, which thrusters failed, which have other delivered-thrust bounds."""
    text = f"replan ({method}) without {list(failed)}"
    if bounds is None:
        return text
    params = params or default_params()
    tmin, tmax = np.asarray(params.thrust_min, float), np.asarray(params.thrust_max, float)
    odd = [i for i in range(1, 9) if i not in failed
           and (abs(bounds[0][i - 1] - tmin[i - 1]) > 1e-9 or abs(bounds[1][i - 1] - tmax[i - 1]) > 1e-9)]
    parts = [f"{i}: [{bounds[0][i - 1]:+.3f}, {bounds[1][i - 1]:+.3f}] N" for i in odd]
    return f"{text}, delivered-thrust bounds " + (", ".join(parts) if parts else "Table II")


def replan(replanner: Replanner, state: FloatArray, target: FloatArray, failed: tuple[int, ...],
           params: VehicleParams | None = None, bounds: Bounds | None = None) -> Replan:
    """A plan from ``state`` to ``target`` (both mission frame) without ``failed``, or with every
    thruster within ``bounds`` (the faulty ones as identified: a stuck one at its thrust).

    Checks the §2.5 hold test first, with the bounds (a stuck thrust is a disturbance the others
    must cancel): survivors that cannot hold depth and attitude get a :class:`ReplanError` at once.
    A missing pure direction is no refusal (the vehicle can turn or combine motions: the planner
    decides, as the flight controller does when it holds for a replan).
    """
    params = params or default_params()
    ctrl = controllability(params, failed, bounds=bounds)
    if not ctrl.can_hold:
        raise ReplanError(f"the survivors cannot hold depth and attitude with thrusters {list(failed)} failed"
                          + ("" if bounds is None else " and the identified bounds")
                          + f" ({ctrl.hold_text()}): no plan can help")
    x0, xT = replan_frame(state, target)
    t0 = time.perf_counter()
    plan = replanner.make(x0, xT, tuple(sorted(failed)), bounds)
    return Replan(plan, replanner.last_method, time.perf_counter() - t0, np.asarray(state, dtype=float),
                  tuple(sorted(failed)), bounds)
