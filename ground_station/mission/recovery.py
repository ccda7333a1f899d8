"""The ground side of a thruster-failure recovery: vehicle in FAULT_HOLD → replan → upload → resume.

Called by the mission runner when the vehicle reports FAULT_HOLD. Steps:

1. wait until the hold has (nearly) stopped the vehicle and take its ODOMETRY state, and the
   faulty thrusters the vehicle reported: its identification of each (ODIN_THRUSTER_FAULT: dead,
   stuck at s, weak g, ...), the ESC_INFO failure flags of any it has not identified, and the
   plan's own failed set;
2. replan from that state to the mission's target with every thruster within its delivered-thrust
   bounds (dead [0, 0], stuck [s, s], weak g x Table II; ground_station/mission/faults.py), in a
   worker, so the link keeps its heartbeat while the solver runs;
3. upload the plan (the vehicle validates it and keeps the old one on any failure);
4. if the failed set or an identification changed meanwhile (a second failure, a refined
   estimate), start again; else RESUME_PLAYBACK.

Every step is timed on the mission's clock and written into a :class:`RecoveryRecord`. In the SITL
lockstep (``latency`` given) the vehicle does not run while the solver does; afterwards it runs the
modelled latency, so the vehicle sees a replan of a defined length whatever the machine's speed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground_station.link.connection import GroundConnection
from ground_station.link.operations import resume
from ground_station.link.transfer import PlanRejectedError, upload_plan
from ground_station.mission.faults import ThrusterFault, replan_constraints
from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.replan import Bounds, Replan, ReplanError, Replanner, replan
from odin_fc.model import VehicleParams, default_params
from odin_fc.model.params import FloatArray
from odin_fc.protocol.modes import Mode


@dataclass
class RecoveryRecord:
    """One recovery, for the report."""

    hold_time: float  # vehicle time the vehicle entered FAULT_HOLD
    failed: tuple[int, ...] = ()
    faults: tuple[ThrusterFault, ...] = ()  # the vehicle's identifications the replan used
    bounds: Bounds | None = None  # delivered-thrust bounds of the replan (None: failed at 0 N)
    state: FloatArray | None = None  # mission frame, the state the replan starts from
    state_time: float | None = None
    method: str = ""
    replan_seconds: float | None = None  # mission clock: as the vehicle saw it (lockstep: the latency)
    upload_seconds: float | None = None  # mission clock
    total_seconds: float | None = None  # mission clock, from the replan's start to RESUME accepted
    solve_wall_seconds: float | None = None  # wall s the solver took (machine-dependent)
    resume_time: float | None = None  # vehicle time playback of the new plan began
    replan: Replan | None = None
    attempts: int = 0
    error: str = ""
    # "fault": after a FAULT_HOLD; "closing": from PLAN_END_HOLD, the vehicle's own estimate ended
    # outside the target (MissionRunner's closing replan).
    kind: str = "fault"
    notes: list[str] = field(default_factory=list)

    @property
    def succeeded(self) -> bool:
        """True when the vehicle resumed with a new plan."""
        return self.resume_time is not None


def _differs(a: tuple, b: tuple) -> bool:
    """Whether two situations (failed set, fault kind per thruster) call for different plans.

    A refined estimate of a known fault (a bias or gain moving by its noise, the 1 Hz reports) is
    not one: plans are in delivered thrust, which the vehicle maps to commands with its newest
    identification, and it refuses RESUME (another attempt follows) when the plan no longer fits
    the bounds. Replanning on every refinement made a mission with a drifting phantom estimate
    replan forever (Monte Carlo, 862 vehicle s).
    """
    return bool(a != b)


#: Wall seconds between the lockstep keep-alives while a replan is solved (the simulator gives a
#: gated run up after ``--gate-timeout``, 600 s by default, without hearing from us).
KEEPALIVE_S = 5.0


class Recovery:
    """Runs one recovery on an open connection; ``pump(seconds)`` keeps telemetry flowing."""

    def __init__(self, gc: GroundConnection, monitor: TelemetryMonitor, replanner: Replanner,
                 target: FloatArray, plan_failed: tuple[int, ...], pump: Callable[[float], None],
                 params: VehicleParams | None = None, status: Callable[[str], None] | None = None,
                 state_wait: float = 5.0, max_attempts: int = 3, settle_speed: float = 0.02,
                 settle_time: float = 20.0, latency: Callable[[float], float] | None = None,
                 clock: Callable[[], float] = time.monotonic, hold: Mode = Mode.FAULT_HOLD) -> None:
        self.gc = gc
        self.monitor = monitor
        self.replanner = replanner
        self.target = np.asarray(target, dtype=float)
        self.plan_failed = tuple(plan_failed)
        self.pump = pump
        self.params = params
        self.status = status or (lambda _s: None)
        self.state_wait = state_wait
        self.max_attempts = max_attempts
        self.settle_speed = settle_speed  # m/s and rad/s: the hold has stopped the vehicle
        self.settle_time = settle_time  # vehicle s: take the state after this long in the hold anyway
        self.latency = latency  # lockstep: solve wall s -> vehicle s the replan takes
        self.clock = clock  # the mission's clock (vehicle s in lockstep)
        self.hold = hold  # the hold the vehicle waits in (PLAN_END_HOLD for a closing replan)

    def _constraints(self) -> tuple[tuple[int, ...], Bounds | None]:
        """(failed set, bounds) from the vehicle's reports (mission.faults.replan_constraints)."""
        return replan_constraints(self.params or default_params(), self.monitor.faults.values(),
                                  self.monitor.unusable, self.plan_failed)

    def _failed_now(self) -> tuple[int, ...]:
        return self._constraints()[0]

    def _faults_now(self) -> tuple[ThrusterFault, ...]:
        return tuple(self.monitor.faults[i] for i in sorted(self.monitor.faults))

    def _bounds_now(self) -> Bounds | None:
        return self._constraints()[1]

    def _situation(self) -> tuple:
        """What decides which plan is needed: the failed set and each reported fault's kind."""
        kinds = tuple((f.thruster, f.kind) for f in self._faults_now())
        return self._failed_now(), kinds

    def _fresh_state(self, since: float) -> tuple[float, FloatArray] | None:
        """The newest ODOMETRY once the hold has nearly stopped the vehicle (or after ``settle_time``).

        Why wait: the replan starts playing where the vehicle is at RESUME, not where it was when the
        solve began; in the hold the vehicle brakes, so a state taken while it still moves would be
        stale by the time the plan starts. Taking it when the hold has (nearly) stopped the vehicle
        makes the two agree; whatever velocity is left is part of the replan's x0.
        """
        deadline = self.clock() + self.state_wait
        while True:
            odo = self.monitor.odometry
            if odo is not None and odo[0] >= since:
                steady = (float(np.linalg.norm(odo[1][6:9])) <= self.settle_speed
                          and float(np.linalg.norm(odo[1][9:12])) <= self.settle_speed)
                if steady or odo[0] - since >= self.settle_time:
                    return odo
            elif self.clock() > deadline:
                return odo
            if not self.monitor.mode_is(self.hold):
                return odo
            self.pump(0.02)

    def _solve(self, state: FloatArray, failed: tuple[int, ...], bounds: Bounds | None = None) -> Replan:
        """Replan; the vehicle meanwhile runs the modelled latency (lockstep) or the real time."""
        box: dict[str, Any] = {}

        def work() -> None:
            try:
                box["result"] = replan(self.replanner, state, self.target, failed, self.params, bounds)
            except Exception as exc:  # handed back to the caller below
                box["error"] = exc

        began = time.monotonic()
        worker = threading.Thread(target=work, name="replan", daemon=True)
        worker.start()
        if self.latency is not None:
            # Lockstep: the vehicle is stopped while we solve (no grant). A solve may take minutes
            # on a loaded machine: the keep-alive tells the simulator we are still here, so it does
            # not give the run up as abandoned; no vehicle time passes, so the run stays the same.
            while worker.is_alive():
                worker.join(KEEPALIVE_S)
                if worker.is_alive():
                    self.gc.clock.keepalive()
        else:
            while worker.is_alive():
                self.pump(0.05)
        if "error" in box:
            raise box["error"]
        if self.latency is not None:
            # then the vehicle runs as long as the replan is modelled to take (heartbeat in the pump)
            self.pump(self.latency(time.monotonic() - began))
        return box["result"]

    def run(self, hold_time: float) -> RecoveryRecord:
        """Replan, upload and resume; the record says what happened (never raises for a bad outcome)."""
        rec = RecoveryRecord(hold_time=hold_time,
                             kind="closing" if self.hold == Mode.PLAN_END_HOLD else "fault")
        began = None
        while rec.attempts < self.max_attempts:
            rec.attempts += 1
            if not self.monitor.mode_is(self.hold):
                rec.error = f"the vehicle left {self.hold.name} before the replan was ready"
                return rec
            odo = self._fresh_state(hold_time)
            if odo is None:
                rec.error = "no ODOMETRY from the vehicle: cannot replan"
                return rec
            rec.state_time, rec.state = odo[0], odo[1]
            situation = self._situation()
            failed, bounds, faults = situation[0], self._bounds_now(), self._faults_now()
            rec.failed, rec.bounds, rec.faults = failed, bounds, faults
            what = "; ".join(f.describe() for f in faults) if faults else f"without thrusters {list(failed)}"
            self.status(f"replanning: {what} ({self.replanner.name})")
            solve_began = self.clock()
            began = solve_began if began is None else began
            wall = time.monotonic()
            try:
                result = self._solve(rec.state, failed, bounds)
            except ReplanError as exc:
                rec.error = f"replan failed: {exc}"
                return rec
            rec.solve_wall_seconds = time.monotonic() - wall
            rec.replan, rec.method = result, result.method
            rec.replan_seconds = self.clock() - solve_began
            self.status(f"uploading the new plan ({result.plan.n_knots} knots)")
            try:
                up = upload_plan(self.gc, result.plan)
            except PlanRejectedError as exc:
                rec.error = f"the vehicle rejected the new plan: {exc}"
                return rec
            rec.upload_seconds = up.seconds
            if _differs(self._situation(), situation):
                grown = sorted(set(self._failed_now()) - set(failed))
                rec.notes.append(f"thrusters {grown} failed during the replan: replanning again" if grown else
                                 "the vehicle changed a fault's kind during the replan: replanning again")
                continue
            outcome = resume(self.gc)
            if outcome.accepted:
                rec.total_seconds = self.clock() - (began if began is not None else rec.hold_time)
                # The vehicle's playback event has its own time; until it arrives use the telemetry clock.
                rec.resume_time = self.monitor.vehicle_time
                return rec
            rec.notes.append(f"RESUME refused: {outcome.result_name} {outcome.reason}")
            self.pump(0.2)
        rec.error = f"no resume after {rec.attempts} attempts: " + "; ".join(rec.notes)
        return rec
