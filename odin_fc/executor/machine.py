"""Stage 3: the executor, ODIN's mode state machine.

::

    DISARMED --ARM--> ARMED --START_MISSION--> DIVE --in tolerance--> SETTLE --held SETTLE_HOLD_S-->
    PLAYBACK --plan end--> PLAN_END_HOLD (PLAN_END_ACTION 0) | SURFACE (1) --at the surface--> DISARMED

    any state --ABORT--> ABORT (thrusters to zero, disarmed: ODIN is positively buoyant and rises)
    any state --DISARM--> DISARMED
    DIVE/SETTLE/PLAYBACK --thruster fault--> FAULT_HOLD --RESUME_PLAYBACK (a plan that avoids it)--> PLAYBACK
    FAULT_HOLD --no plan in FS_REPLAN_S--> failsafe (FS_ACTION: hold | SURFACE)
    any armed mode --no GCS heartbeat for FS_LINK_S--> FS_GCS_ENABLE: continue | LINK_HOLD | SURFACE
                                                       (ARMED at the surface: disarmed)
    LINK_HOLD --RESUME_PLAYBACK (a plan from here)--> PLAYBACK
    any armed mode --failure leaves it uncontrollable (§2.5)--> ABORT ("FAILSAFE surface", by buoyancy)

Closed-loop modes (DIVE, SETTLE, the holds, SURFACE) send a :class:`WrenchRequest`; PLAYBACK sends
the plan's thrusts (:class:`ThrustRequest`, open loop, ``Plan.thrust_at``). ARM and START_MISSION
are refused, with a reason, when there is no valid plan, no state estimate, or the plan needs a
thruster that is unusable. Every transition is logged (python logging) and queued as a
:class:`VehicleEvent` for the ground link.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from odin_fc.executor.control import PoseController, Setpoint, wrap
from odin_fc.executor.faults import (
    best_ascent,
    fault_bounds,
    passive_vertical_force,
    plan_conflict,
    plan_excess,
)
from odin_fc.executor.playback import PlaybackRecord, predicted_final_state, start_record
from odin_fc.ground_link import PlanSource
from odin_fc.messages import (
    CommandKind,
    CommandResult,
    ExecutorStatus,
    FaultEvidence,
    Mode,
    OperatorCommand,
    StateEstimate,
    ThrusterFault,
    ThrusterFaultKind,
    ThrustRequest,
    VehicleEvent,
    WrenchRequest,
)
from odin_fc.model import VehicleModel, VehicleParams, controllability, default_params
from odin_fc.model.knots import simulate_knots
from odin_fc.model.params import FloatArray
from odin_fc.model.thrusters import Controllability
from odin_fc.parameters import Parameters
from odin_fc.plan import Plan

log = logging.getLogger(__name__)

# MAV_SEVERITY levels used for events.
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
#: An estimate older than this (s) is no estimate: closed-loop modes abort.
ESTIMATE_TIMEOUT = 1.0

CLOSED_LOOP = frozenset({Mode.DIVE, Mode.SETTLE, Mode.PLAN_END_HOLD, Mode.FAULT_HOLD, Mode.LINK_HOLD,
                         Mode.SURFACE})
#: FS_GCS_ENABLE values (ArduSub's FS_GCS_ENABLE, reduced to what an open-loop plan allows).
FS_GCS_CONTINUE, FS_GCS_HOLD, FS_GCS_SURFACE = 0, 1, 2
_HOLDS = frozenset({Mode.PLAN_END_HOLD, Mode.FAULT_HOLD, Mode.LINK_HOLD})
ARMED_MODES = CLOSED_LOOP | {Mode.ARMED, Mode.PLAYBACK}


@dataclass(frozen=True)
class ExecutorOutput:
    """What the executor hands to the allocator each tick."""

    request: WrenchRequest | ThrustRequest | None
    armed: bool
    unusable: frozenset[int]
    status: ExecutorStatus
    # Identified faults the allocator models (stuck: a known thrust; weak, phantom: scaled command).
    faults: tuple[ThrusterFault, ...] = ()


@dataclass
class _Mission:
    plan: Plan
    started: float  # START_MISSION time
    playback_start: float | None = None
    records: list[PlaybackRecord] = field(default_factory=list)
    # Thrusters faulted (and their kind) when the running playback's plan was stored: it was made
    # knowing them (a replan); the mission's first plan knew none.
    playback_faults: dict[int, ThrusterFaultKind] = field(default_factory=dict)


#: RK4 step (s) of the onboard prediction of an uploaded plan's end.
PLAN_END_DT = 0.02
#: Least vehicle time (s) between two INFO events of one thruster's re-identification that needed
#: no action (a phantom's gain and bias refine once a second).
REFINED_EVENT_S = 10.0


class Executor:
    """The mode state machine; call :meth:`command` for operator commands, :meth:`step` once a tick."""

    def __init__(self, tunables: Parameters, plans: PlanSource, vehicle: VehicleParams | None = None) -> None:
        self.tunables = tunables
        self.plans = plans
        self.vehicle = vehicle or default_params()
        self._model: VehicleModel | None = None  # built at the first plan-end check that needs it
        self.controller = PoseController(tunables, self.vehicle)
        self.mode = Mode.DISARMED
        self.reason = ""
        self.mode_since = 0.0
        self.setpoint: Setpoint | None = None
        self.mission: _Mission | None = None
        self.faulted: set[int] = set()  # thrusters found faulty in flight (1..8)
        self.fault_models: dict[int, ThrusterFault] = {}  # their identification (latest)
        self._ascent: FloatArray | None = None  # delivered thrusts of the best-ascent failsafe
        self.last_record: PlaybackRecord | None = None
        self._settle_since: float | None = None
        self._estimate: StateEstimate | None = None
        self._events: list[VehicleEvent] = []
        self._now = 0.0
        self._id_cache: tuple[Plan, int] | None = None
        self.controllability: Controllability | None = None  # §2.5 test after the last new failure
        self.failsafe_reason = ""  # why the last failsafe was taken ("" none)
        self._failsafe_done = False
        self._passive_failsafe = False  # in ABORT because of _failsafe_passive (not the operator)
        self._ident_wait_until: float | None = None  # cannot-hold verdict waiting (FS_IDENT_S)
        self._link_lost = False  # the link-loss failsafe fired and the link has not come back
        self._refined_said: dict[int, float] = {}  # last INFO event of a quiet re-identification
        # The stored plan as last seen, and the faults (kinds) known when it appeared.
        self._plan_seen: Plan | None = None
        self._plan_knew: dict[int, ThrusterFaultKind] = {}

    # --- public -------------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        """True in the modes where the ESCs are armed."""
        return self.mode in ARMED_MODES

    def unusable(self) -> frozenset[int]:
        """Thrusters commanded 0: THR_UNUSABLE, in-flight faults not usable through a model (dead,
        stuck, silent, unknown), the plan's failed."""
        s = set(self.tunables.unusable_mask()) | {i for i in self.faulted if not self._commanded(i)}
        if self.mission is not None:
            s |= set(self.mission.plan.failed)
        return frozenset(s)

    def pinned(self) -> frozenset[int]:
        """Thrusters that deliver nothing known: THR_UNUSABLE and faults other than stuck/weak/phantom."""
        s = set(self.tunables.unusable_mask())
        for i in self.faulted:
            f = self.fault_models.get(i)
            if f is None or not (f.commanded or f.kind == ThrusterFaultKind.STUCK):
                s.add(i)
        return frozenset(s)

    def modelled(self) -> tuple[ThrusterFault, ...]:
        """Identified faults with a known delivery (stuck, weak, phantom), for the allocator."""
        return tuple(f for i, f in sorted(self.fault_models.items())
                     if i in self.faulted and (f.commanded or f.kind == ThrusterFaultKind.STUCK))

    def _commanded(self, i: int) -> bool:
        f = self.fault_models.get(i)
        return f is not None and f.commanded

    def plan_origin(self) -> FloatArray | None:
        """Earth-frame estimate at the mission's first playback start: the origin of the frame the
        mission's target is expressed in (a replanned plan is anchored at its own start, but the
        ground station replans towards the original target, so it reads the state in this frame)."""
        m = self.mission
        if m is None or not m.records:
            return None
        return m.records[0].start_state

    def drain_events(self) -> list[VehicleEvent]:
        """Events since the last call (for the ground link)."""
        ev, self._events = self._events, []
        return ev

    def command(self, cmd: OperatorCommand, now: float | None = None) -> CommandResult:
        """Handle one operator command; the result says whether it was accepted, and if not, why."""
        now = self._now if now is None else now
        handler = {
            CommandKind.ARM: self._cmd_arm,
            CommandKind.DISARM: self._cmd_disarm,
            CommandKind.START_MISSION: self._cmd_start,
            CommandKind.ABORT: self._cmd_abort,
            CommandKind.RESUME_PLAYBACK: self._cmd_resume,
            CommandKind.SURFACE: self._cmd_surface,
        }.get(cmd.kind)
        result = CommandResult(False, f"unknown command {cmd.kind!r}") if handler is None else handler(now)
        log.info("command %s from %s at t=%.2f: %s%s", cmd.kind.name, cmd.source, now,
                 "accepted" if result.accepted else "refused",
                 f" ({result.reason})" if result.reason else "")
        if not result.accepted:
            self._event(now, SEV_WARNING, f"{cmd.kind.name} refused: {result.reason}")
        return result

    def report_faults(self, faults: dict[int, str], now: float) -> None:
        """Thrusters (1..8) found faulty, with a reason, not identified: treated as unusable (UNKNOWN)."""
        nan = math.nan
        self.report_identified([
            self.fault_models.get(i) or ThrusterFault(now, i, ThrusterFaultKind.UNKNOWN, FaultEvidence.NONE,
                                                      nan, nan, nan, nan, 0.0, 0.0, now, now, r)
            for i, r in faults.items()], now)

    def report_identified(self, faults: Iterable[ThrusterFault], now: float) -> None:
        """The identification of every faulty thruster; new ones and changed ones are acted on.

        Then the §2.5 hold test (``hold_capability`` with the identified bounds: a stuck thrust is a
        disturbance the survivors must cancel, a weak thruster has its bounds scaled): if the
        survivors can hold, the vehicle leaves open-loop playback and holds depth and attitude
        (FAULT_HOLD) until a plan for the identified thrusters arrives (RESUME_PLAYBACK); during the
        dive or the settle it goes on with the survivors. If they cannot hold, the failsafe: off and
        rise by buoyancy when that rises, else the survivors' best ascent (:meth:`_cannot_hold`).
        """
        if not (self.armed or self.mode == Mode.ABORT) or self.tunables.get("FAULT_DETECT") < 0.5:
            return
        by_thruster = {f.thruster: f for f in faults}
        # A model-based (phantom) identification that is no longer reported was moved to another
        # thruster of the same torque signature (odin_fc.health.phantom re-isolation): this one is
        # healthy again, the other one is news below.
        for i in sorted(self.faulted):
            old = self.fault_models.get(i)
            if i not in by_thruster and old is not None and old.kind == ThrusterFaultKind.PHANTOM:
                self.faulted.discard(i)
                del self.fault_models[i]
                self._event(now, SEV_WARNING, f"thruster {i}: phantom identification withdrawn (re-isolated "
                            "to another thruster): used as healthy again")
        new = {i: f for i, f in by_thruster.items() if i not in self.faulted}
        changed = {i: f for i, f in by_thruster.items() if i in self.faulted and self._changed(i, f)}
        # Same kind, new numbers: a refinement (a kind change is news like a new fault).
        refined = {i for i, f in changed.items()
                   if (old := self.fault_models.get(i)) is not None and old.kind == f.kind}
        for i, f in by_thruster.items():
            self.fault_models[i] = f
        if not new and not changed:
            return
        plan_failed = set(self.mission.plan.failed) if self.mission else set()
        self.faulted |= set(new)
        for i, f in sorted(new.items()):
            # The vehicle time in the text: the ground measures detection latency with it.
            verb = "degraded" if f.commanded else "unusable"
            self._event(now, SEV_CRITICAL, f"thruster {i} {verb}: {f.reason} (detected t={now:.3f} s)")
        ctrl = self.hold_test()
        self.controllability = ctrl
        if self.mode == Mode.ARMED:
            return
        if self.mode == Mode.ABORT:
            self._abort_outlook(now, ctrl)
            return
        if not ctrl.can_hold:
            if not self._await_excitation(now):
                self._cannot_hold(now, ctrl)
            return
        self._ident_wait_until = None
        if self.mode == Mode.SURFACE and self._ascent is not None:
            # The open-loop ascent was made for faults that are no longer the whole story (a stuck
            # thruster re-identified weak): the survivors can hold now, so surface closed-loop.
            self._ascent = None
            self._surface(now, f"FAILSAFE surface: {ctrl.reason()} with thrusters {self._fault_summary()}; "
                          "the survivors can hold: closed-loop ascent instead of the fixed best ascent")
            return
        what = self._fault_summary()
        quiet = self._quiet_refinements(refined, now)
        stuck_failed = plan_failed - {i for i in by_thruster if self._stuck(i)}
        relevant = (set(new) | set(changed) - quiet) - stuck_failed
        if relevant and self.mode == Mode.PLAYBACK:
            # A thruster the running plan relies on: the open-loop plan is now wrong, hold instead.
            self._finish_playback(now, completed=False)
            self._failsafe_done = False
            self._enter_hold(Mode.FAULT_HOLD, now, f"thruster(s) {sorted(relevant)} failed ({what}); "
                             f"{ctrl.reason()}; the survivors can hold ({self._margins(ctrl)}); upload a "
                             "plan for them and RESUME_PLAYBACK, or ABORT")
        elif relevant and self.mode in (Mode.DIVE, Mode.SETTLE):
            # No plan frame yet: dive and settle on the survivors; playback then needs a replan
            # (FAULT_HOLD at the end of the settle, with the plan frame anchored there).
            self._event(now, SEV_WARNING, f"{self.mode.name}: thruster(s) {sorted(relevant)} failed "
                        f"({what}); the survivors can hold: going on with the {self.mode.name.lower()}")
        elif relevant and self.mode == Mode.FAULT_HOLD:
            # A second failure (or a new identification) while waiting: the replan being made is stale.
            self.mode_since = now
            self._failsafe_done = False
            self._event(now, SEV_WARNING, f"FAULT_HOLD: thruster(s) {sorted(relevant)} failed too or "
                        f"re-identified ({what}); {ctrl.reason()}; the replan must leave out "
                        f"{sorted(self.pinned())} and use the identified thrusters")

    def _quiet_refinements(self, refined: set[int], now: float) -> set[int]:
        """The refinements that need no action (an INFO event, rate-limited): the allocator and the
        plan mapping use the new model from this tick on.

        In PLAYBACK: a thruster faulted with the same kind when the plan was stored (it was made for
        that fault: a replan; the mission's first plan, flown after a fault found in the dive, was not),
        when the rest of the plan asks at most PLAN_REFINE_NS (N·s) beyond the new bounds of any
        thruster (what the allocator clips; more, and the plan is infeasible now: news). In
        the holds, the dive and the settle: always (the closed loop uses the new model, the RESUME
        and playback-start checks the newest bounds; restarting FAULT_HOLD's replan timer on every
        refinement would postpone its failsafe for ever).
        """
        m = self.mission
        if self.mode == Mode.PLAYBACK:
            if m is None or m.playback_start is None:
                return set()
            models = {i: f for i, f in self.fault_models.items()
                      if i in self.faulted and (f.commanded or f.kind == ThrusterFaultKind.STUCK)}
            excess = plan_excess(m.plan, models, now - m.playback_start)
            limit = self.tunables.get("PLAN_REFINE_NS")
            if set(self.pinned()) - set(m.plan.failed) or any(v > limit for v in excess.values()):
                return set()
            quiet = {i for i in refined if m.playback_faults.get(i) == self.fault_models[i].kind}
        else:
            quiet = set(refined)
        for i in sorted(quiet):
            if now - self._refined_said.get(i, -math.inf) < REFINED_EVENT_S:
                continue
            self._refined_said[i] = now
            f = self.fault_models[i]
            go_on = (f"the plan's remaining thrusts fit them: {self.mode.name} goes on"
                     if self.mode == Mode.PLAYBACK else f"{self.mode.name} goes on")
            self._event(now, SEV_INFO, f"thruster {i} re-identified: gain {f.gain:.3f}, bias "
                        f"{f.bias:+.2f} N, bounds [{f.thrust_min:.2f}, {f.thrust_max:.2f}] N; {go_on}, "
                        "commands through the new model")
        return quiet

    def hold_test(self, plan: Plan | None = None) -> Controllability:
        """§2.5 test with the identified bounds (stuck thrusts as disturbances), flying ``plan``
        (default: the mission's)."""
        lo, hi = self.fault_bounds(plan)
        return controllability(self.vehicle, sorted(self.pinned()),
                               threshold=self.tunables.get("FS_CTRL_MARGIN"), bounds=(lo, hi))

    def fault_bounds(self, plan: Plan | None = None) -> tuple[FloatArray, FloatArray]:
        """Delivered-thrust bounds of the eight thrusters with the identified faults, as the allocator
        may use them: the failed thrusters of ``plan`` (default: the mission's) are commanded 0 in
        every mode (:meth:`unusable`), so they count only with what they deliver at zero command (a
        stuck thrust, a phantom's bias, else nothing). The hold test and the failsafe ascent judge these."""
        models = {i: f for i, f in self.fault_models.items() if i in self.faulted}
        lo, hi = fault_bounds(self.vehicle, models, self.pinned())
        if plan is None and self.mission is not None:
            plan = self.mission.plan
        for i in plan.failed if plan is not None else ():
            model = models.get(i)
            lo[i - 1] = hi[i - 1] = model.delivered(0.0) if model is not None else 0.0
        return lo, hi

    def _stuck(self, i: int) -> bool:
        f = self.fault_models.get(i)
        return f is not None and f.kind == ThrusterFaultKind.STUCK

    def _changed(self, i: int, f: ThrusterFault) -> bool:
        old = self.fault_models.get(i)
        if old is None or old.kind != f.kind:
            return True
        # A refined estimate is not news for the hold decision unless the bounds moved noticeably.
        return abs(old.thrust_min - f.thrust_min) > 0.2 or abs(old.thrust_max - f.thrust_max) > 0.2

    def _fault_summary(self) -> str:
        parts = []
        for i in sorted(self.faulted):
            f = self.fault_models.get(i)
            if f is None or f.kind == ThrusterFaultKind.UNKNOWN:
                parts.append(f"{i} unknown")
            elif f.kind == ThrusterFaultKind.STUCK:
                parts.append(f"{i} stuck at {f.bias:.2f} N")
            elif f.commanded:
                parts.append(f"{i} {f.kind.name.lower()} gain {f.gain:.2f}")
            else:
                parts.append(f"{i} {f.kind.name.lower()}")
        return ", ".join(parts)

    @staticmethod
    def _margins(ctrl: Controllability) -> str:
        missing = ctrl.missing_directions()
        if not missing:
            return "every pure direction left"
        return f"no pure {', '.join(missing)}: the replan decides"

    def _ambiguous_inert(self, now: float, wait: float) -> list[int]:
        """Thrusters read stuck or dead that may still turn out weak: read under a steady command (no
        slope fitted), or detected less than ``wait`` s ago (a weak thruster under a small command
        reads as either from its first frames, and is re-identified a few frames later)."""
        out = []
        for i in sorted(self.faulted):
            f = self.fault_models.get(i)
            if f is None or f.kind not in (ThrusterFaultKind.STUCK, ThrusterFaultKind.DEAD):
                continue
            if (f.kind == ThrusterFaultKind.STUCK and math.isnan(f.gain_sigma)) or now - f.detected_at < wait:
                out.append(i)
        return out

    def _await_excitation(self, now: float) -> bool:
        """True while the cannot-hold verdict waits (FS_IDENT_S) on a stuck or dead reading that may be weak.

        A weak thruster under a steady or small command looks stuck or dead (odin_fc.health.identify);
        being read so it is commanded 0, and that change tells them apart within a few status frames.
        Surfacing at once gave the mission up for a thruster the survivors could use (the Monte
        Carlo's most common needless surfacing; with the pool plan's 2 and 3 failed, a weak 6 first
        read dead). Meanwhile the vehicle holds closed-loop.
        """
        if self._ident_wait_until is not None:
            return now < self._ident_wait_until
        wait = self.tunables.get("FS_IDENT_S")
        ambiguous = self._ambiguous_inert(now, wait)
        if not ambiguous or wait <= 0.0 or self.mode not in _HOLDS | {Mode.PLAYBACK, Mode.DIVE, Mode.SETTLE}:
            return False
        self._ident_wait_until = now + wait
        why = (f"the survivors cannot hold if thruster(s) {ambiguous} are stuck or dead as first read, but "
               f"they could be weak: holding up to FS_IDENT_S = {wait:g} s while the new command tells")
        if self.mode == Mode.PLAYBACK:
            self._finish_playback(now, completed=False)
            self._enter_hold(Mode.FAULT_HOLD, now, why)
        else:
            self._event(now, SEV_WARNING, f"{self.mode.name}: {why}")
        return True

    def _cannot_hold(self, now: float, ctrl: Controllability) -> None:
        """The survivors cannot hold depth and attitude: surface by buoyancy if that rises with at
        least FS_PASSIVE_MIN_N, else the survivors' best ascent when it rises more (a thruster stuck
        pushing down: with 0.1 N up a passive ascent takes hours, ODIN's damping is quadratic)."""
        what = self._fault_summary()
        why = f"cannot hold with thrusters {what} ({ctrl.hold_text()})"
        lo, hi = self.fault_bounds()
        passive = passive_vertical_force(self.vehicle, lo, hi)
        off = f"{why}; thrusters off, the vehicle rises by buoyancy (net {-passive:.2f} N up)"
        if passive <= -self.tunables.get("FS_PASSIVE_MIN_N"):
            self._failsafe_passive(now, off)
            return
        start = self._estimate.state if self._estimate is not None else None
        gamma, net = best_ascent(self.vehicle, lo, hi, start)  # flown in the model from where it is
        if passive < 0.0 and net >= passive:  # the survivors rise no faster than buoyancy alone
            self._failsafe_passive(now, off)
            return
        self._finish_playback(now, completed=False)
        self._ascent = gamma
        self.failsafe_reason = why
        self._failsafe_done = True
        outlook = (f"rising with net {-net:.2f} N up" if net < 0.0
                   else f"CANNOT SURFACE: still sinking with net {net:.2f} N down at the best ascent")
        self.setpoint = None
        not_off = (f"off, it would rise with only {-passive:.2f} N (< FS_PASSIVE_MIN_N)" if passive < 0.0
                   else f"off, the stuck thrust would sink the vehicle (net {passive:.2f} N down)")
        self._set_mode(Mode.SURFACE, now, f"FAILSAFE ascent: {why}; {not_off}; survivors at their best "
                       f"ascent, {outlook}", SEV_CRITICAL)

    def _abort_outlook(self, now: float, ctrl: Controllability) -> None:
        """A thruster failed (or was re-identified) while the thrusters are off in ABORT: a stuck one
        pushes anyway. After the FC's own passive failsafe the decision is taken again with what is
        known now; after the operator's ABORT it is only reported (the operator decides)."""
        lo, hi = self.fault_bounds()
        passive = passive_vertical_force(self.vehicle, lo, hi)
        state = (f"thrusters off, net {-passive:.2f} N up" if passive < 0.0
                 else f"thrusters off, the vehicle SINKS with net {passive:.2f} N")
        if not self._passive_failsafe:
            self._event(now, SEV_CRITICAL, f"ABORT: thrusters {self._fault_summary()} ({state})")
            return
        if passive <= -self.tunables.get("FS_PASSIVE_MIN_N"):
            self._event(now, SEV_WARNING, f"ABORT: thrusters {self._fault_summary()}; {state}: still "
                        "rising by buoyancy")
            return
        if ctrl.can_hold:
            self.controller.reset()  # its integrators stood still while the thrusters were off
            self._surface(now, f"FAILSAFE surface: {state} with thrusters {self._fault_summary()}, "
                          f"but the survivors can hold: closed-loop ascent")
            return
        self._cannot_hold(now, ctrl)

    def note_link(self, silence: float | None, now: float) -> None:
        """Seconds since a ground station's last heartbeat (None: no link at all); once a tick.

        Silent for more than FS_LINK_S while armed: the link-loss failsafe FS_GCS_ENABLE, once per
        loss (continue with a warning, hold depth and attitude, or surface); announced CRITICAL.
        """
        if silence is None:
            return
        limit = self.tunables.get("FS_LINK_S")
        if silence <= limit:
            if self._link_lost:
                self._link_lost = False
                self._event(now, SEV_WARNING, f"ground station heard again; staying in {self.mode.name} "
                            "until the operator acts")
            return
        if self._link_lost or not self.armed:
            return
        self._link_lost = True
        self._link_failsafe(now, f"no ground station heard for {silence:.1f} s (FS_LINK_S {limit:g} s)")

    def _link_failsafe(self, now: float, why: str) -> None:
        action = int(self.tunables.get("FS_GCS_ENABLE"))
        self.failsafe_reason = why
        mode = self.mode
        if action == FS_GCS_CONTINUE or mode in (Mode.SURFACE, Mode.ABORT):
            what = {Mode.SURFACE: "surfacing already", Mode.ABORT: "thrusters already off"}.get(
                mode, f"continuing {mode.name} (FS_GCS_ENABLE 0)")
            self._event(now, SEV_CRITICAL, f"FAILSAFE link lost: {why}; {what}")
            return
        if mode == Mode.ARMED:  # at the surface, thrusters idle: nothing to hold
            self._set_mode(Mode.DISARMED, now, f"FAILSAFE link lost: {why}; disarmed at the surface",
                           SEV_CRITICAL)
            return
        if action == FS_GCS_HOLD:
            if mode in _HOLDS:
                self._event(now, SEV_CRITICAL, f"FAILSAFE link lost: {why}; holding ({mode.name})")
                return
            self._finish_playback(now, completed=False)
            self._enter_hold(Mode.LINK_HOLD, now, f"FAILSAFE link lost: {why}; holding depth and attitude",
                             SEV_CRITICAL)
            return
        self._finish_playback(now, completed=False)
        self._surface(now, f"FAILSAFE link lost: {why}; surfacing")

    def _note_plan(self) -> None:
        """A newly stored plan was made knowing the faults reported so far (the ground replans from
        the vehicle's ODIN_THRUSTER_FAULT): remember which, with their kind."""
        plan = self.plans.current()
        if plan is not self._plan_seen:
            self._plan_seen = plan
            self._plan_knew = {i: f.kind for i, f in self.fault_models.items() if i in self.faulted}

    def step(self, now: float, est: StateEstimate | None) -> ExecutorOutput:
        """Advance the state machine to ``now`` and produce this tick's request."""
        self._now = now
        self._note_plan()
        if est is not None:
            self._estimate = est
        est = self._estimate
        stale = est is None or now - est.time > ESTIMATE_TIMEOUT
        if self.mode in CLOSED_LOOP and stale:
            self._abort(now, "no state estimate (sensors silent)")
        request: WrenchRequest | ThrustRequest | None = None
        if self.mode in (Mode.DIVE, Mode.SETTLE) and est is not None:
            self._check_settle(now, est)
        if self.mode == Mode.PLAYBACK and est is not None:
            request = self._playback(now, est)
        if self._ident_wait_until is not None and now >= self._ident_wait_until:
            self._ident_wait_until = None
            ctrl = self.hold_test()
            if not ctrl.can_hold and self.mode in ARMED_MODES - {Mode.SURFACE}:
                self._cannot_hold(now, ctrl)  # still read stuck after the command changed: it is
        if self.mode == Mode.FAULT_HOLD and now - self.mode_since > self.tunables.get("FS_REPLAN_S"):
            self._failsafe(now, f"no new plan within FS_REPLAN_S = {self.tunables.get('FS_REPLAN_S'):g} s")
        surfaced = est is not None and est.state[2] <= self.tunables.get("SURFACE_DEPTH")
        if self.mode == Mode.SURFACE and surfaced and self._ascent is None:
            assert est is not None
            self._set_mode(Mode.DISARMED, now, f"surfaced (depth {est.state[2]:.2f} m)")
        if self.mode == Mode.SURFACE and self._ascent is not None:
            # Best ascent: kept at the surface too (off, the stuck thruster would pull it down again).
            request = ThrustRequest(now, self._ascent.copy())
            self.controller.freeze()
        elif self.mode in CLOSED_LOOP and est is not None and self.setpoint is not None:
            request = self.controller.update(est, self.setpoint)
        else:
            self.controller.freeze()  # open loop or idle: integrators wait, no dt jump on return
        status = ExecutorStatus(
            time=now,
            mode=self.mode,
            plan_id=self._plan_id(self.mission.plan if self.mission else self.plans.current()),
            plan_progress=self._progress(now),
            reason=self.reason,
        )
        return ExecutorOutput(request, self.armed, self.unusable(), status, self.modelled())

    # --- commands -----------------------------------------------------------------------------

    def _plan_problem(self) -> tuple[Plan | None, str]:
        plan = self.plans.current()
        if plan is None:
            return None, "no valid plan stored (upload one first)"
        models = {i: f for i, f in self.fault_models.items()
                  if i in self.faulted and (f.commanded or f.kind == ThrusterFaultKind.STUCK)}
        why = plan_conflict(plan, models, self.pinned(), clip_ns=self.tunables.get("PLAN_REFINE_NS"))
        if why:
            return None, why
        return plan, ""

    def _cmd_arm(self, now: float) -> CommandResult:
        if self.mode == Mode.ARMED:
            return CommandResult(True, "already armed")
        if self.mode != Mode.DISARMED:
            return CommandResult(False, f"cannot arm in {self.mode.name} (disarm first)")
        plan, why = self._plan_problem()
        if plan is None:
            return CommandResult(False, why)
        if self._estimate is None or now - self._estimate.time > ESTIMATE_TIMEOUT:
            return CommandResult(False, "no state estimate (are the depth and attitude sensors on the bus?)")
        self._set_mode(Mode.ARMED, now, f"armed with plan {plan.plan_id:#010x}")
        return CommandResult(True)

    def _cmd_disarm(self, now: float) -> CommandResult:
        if self.mode == Mode.DISARMED:
            return CommandResult(True, "already disarmed")
        self._finish_playback(now, completed=False)
        self._set_mode(Mode.DISARMED, now, "disarmed by the operator")
        return CommandResult(True)

    def _cmd_start(self, now: float) -> CommandResult:
        if self.mode != Mode.ARMED:
            return CommandResult(False, f"START_MISSION needs ARMED, the vehicle is {self.mode.name}")
        plan, why = self._plan_problem()
        if plan is None:
            return CommandResult(False, why)
        est = self._estimate
        if est is None or now - est.time > ESTIMATE_TIMEOUT:
            return CommandResult(False, "no state estimate (sensors silent)")
        ctrl = self.hold_test(plan)  # with the plan's failed thrusters commanded 0, as in the dive
        if not ctrl.can_hold:
            return CommandResult(False, f"the dive and settle are closed-loop, and without thrusters "
                                 f"{sorted(set(plan.failed) | self.pinned())} (failed in the plan or on the "
                                 f"vehicle) the others cannot hold depth and attitude ({ctrl.hold_text()})")
        self.mission = _Mission(plan=plan, started=now)
        self.controller.reset()
        self.setpoint = Setpoint(depth=self.tunables.get("DIVE_DEPTH"), yaw=float(est.state[5]))
        self._settle_since = None
        self._set_mode(Mode.DIVE, now, f"diving to {self.setpoint.depth:.2f} m, heading "
                       f"{math.degrees(self.setpoint.yaw):.1f} deg, plan {plan.plan_id:#010x}")
        return CommandResult(True)

    def _cmd_abort(self, now: float) -> CommandResult:
        if self.mode == Mode.DISARMED:
            return CommandResult(True, "already disarmed: thrusters are at zero")
        self._abort(now, "aborted by the operator")
        return CommandResult(True)

    def _cmd_surface(self, now: float) -> CommandResult:
        """The operator gives the mission up: closed-loop ascent (or the failsafe's best ascent
        when the survivors cannot hold, which is already under way then)."""
        if self.mode == Mode.DISARMED:
            return CommandResult(False, "disarmed: nothing to surface")
        if self.mode == Mode.ABORT:
            return CommandResult(False, "ABORT: the thrusters stay off, the vehicle rises by buoyancy")
        if self.mode == Mode.SURFACE:
            return CommandResult(True, "surfacing already")
        if self.faulted and not self.hold_test().can_hold:
            self._cannot_hold(now, self.hold_test())
            return CommandResult(True, "the survivors cannot hold: failsafe ascent")
        self._finish_playback(now, completed=False)
        self._surface(now, "SURFACE: requested by the operator, the mission is given up")
        return CommandResult(True)

    def _cmd_resume(self, now: float) -> CommandResult:
        if self.mode not in (Mode.FAULT_HOLD, Mode.LINK_HOLD, Mode.PLAN_END_HOLD):
            return CommandResult(False, "RESUME_PLAYBACK needs FAULT_HOLD, LINK_HOLD or PLAN_END_HOLD, the "
                                 f"vehicle is {self.mode.name}")
        plan, why = self._plan_problem()
        if plan is None:
            return CommandResult(False, why)
        if self.mode == Mode.PLAN_END_HOLD and self.mission is not None and plan is self.mission.plan:
            # At the plan end only a new plan from here (a closing replan) is flown: the finished one
            # would be played again from the wrong place.
            return CommandResult(False, "the stored plan was flown to its end already: upload a new plan "
                                 "from here first")
        est = self._estimate
        if est is None:
            return CommandResult(False, "no state estimate")
        old = self.mission
        self.mission = _Mission(plan=plan, started=old.started if old else now,
                                records=old.records if old else [])
        self._start_playback(now, est)
        return CommandResult(True)

    # --- mission logic ------------------------------------------------------------------------

    def _in_tolerance(self, est: StateEstimate, sp: Setpoint) -> bool:
        """Inside every settle tolerance, with 2σ of the estimate's own uncertainty as margin.

        The margin makes "inside" mean "confidently inside": the vehicle, not only its estimate,
        is within ±SETTLE_TOL_Z and ±SETTLE_TOL_ANG when the hold timer runs.
        """
        g = self.tunables.get
        x, sig = est.state, est.sigma
        tol_ang = math.radians(g("SETTLE_TOL_ANG"))
        tol_vel = g("SETTLE_TOL_VEL")
        return bool(
            abs(x[2] - sp.depth) + 2.0 * sig[2] <= g("SETTLE_TOL_Z")
            and abs(wrap(x[3] - sp.roll)) + 2.0 * sig[3] <= tol_ang
            and abs(wrap(x[4] - sp.pitch)) + 2.0 * sig[4] <= tol_ang
            and abs(wrap(x[5] - sp.yaw)) + 2.0 * sig[5] <= tol_ang
            and float(np.linalg.norm(x[6:9])) <= tol_vel
            and float(np.linalg.norm(x[9:12])) <= tol_vel
        )

    def _check_settle(self, now: float, est: StateEstimate) -> None:
        assert self.setpoint is not None and self.mission is not None
        if now - self.mission.started > self.tunables.get("DIVE_TIMEOUT_S"):
            self._abort(now, f"dive/settle not done after {self.tunables.get('DIVE_TIMEOUT_S'):.0f} s")
            return
        inside = self._in_tolerance(est, self.setpoint)
        if self.mode == Mode.DIVE:
            if inside:
                self._settle_since = now
                self._set_mode(Mode.SETTLE, now, f"at {est.state[2]:.3f} m: settling for "
                               f"{self.tunables.get('SETTLE_HOLD_S'):.1f} s")
            return
        if not inside:
            if self._settle_since is not None:
                log.debug("settle: out of tolerance at t=%.2f, hold timer restarted", now)
            self._settle_since = None
            return
        if self._settle_since is None:
            self._settle_since = now
        if now - self._settle_since >= self.tunables.get("SETTLE_HOLD_S"):
            _, why = self._plan_problem()
            if why:
                # A failure during the dive: the plan frame starts here (a record of no playback), so
                # the ground station can replan from this pose to the mission's target.
                self.mission.records.append(replace(start_record(self.mission.plan, est), end_time=now,
                                                    end_state=np.array(est.state)))
                self._enter_hold(Mode.FAULT_HOLD, now, f"cannot start playback: {why}; the plan frame starts "
                                 "here: upload a plan for the identified thrusters and RESUME_PLAYBACK")
                return
            self._start_playback(now, est)

    def _start_playback(self, now: float, est: StateEstimate) -> None:
        assert self.mission is not None
        self.mission.playback_start = now
        self._note_plan()
        self.mission.playback_faults = dict(self._plan_knew) if self.mission.plan is self._plan_seen else {}
        record = start_record(self.mission.plan, est)
        self.mission.records.append(record)
        self.last_record = record
        x = est.state
        self._set_mode(Mode.PLAYBACK, now, (
            f"playback of plan {self.mission.plan.plan_id:#010x} ({self.mission.plan.duration:.1f} s) from "
            f"depth {x[2]:.3f} m, roll {math.degrees(x[3]):.2f}, pitch {math.degrees(x[4]):.2f}, "
            f"yaw {math.degrees(x[5]):.2f} deg"))

    def _playback(self, now: float, est: StateEstimate) -> ThrustRequest | None:
        assert self.mission is not None and self.mission.playback_start is not None
        t = now - self.mission.playback_start
        plan = self.mission.plan
        if t < plan.duration:
            return ThrustRequest(now, plan.thrust_at(t))
        self._finish_playback(now, completed=True, est=est)
        if self.tunables.get("PLAN_END_ACTION") >= 0.5:
            self.setpoint = Setpoint(depth=0.0, yaw=float(est.state[5]))
            self._set_mode(Mode.SURFACE, now, "plan finished: surfacing")
        else:
            self._enter_hold(Mode.PLAN_END_HOLD, now, "plan finished: holding depth and attitude")
        return None

    def _finish_playback(self, now: float, completed: bool, est: StateEstimate | None = None) -> None:
        if self.mode != Mode.PLAYBACK or self.mission is None or not self.mission.records:
            return
        est = est or self._estimate
        rec = self.mission.records[-1]
        rec = replace(rec, end_time=now, end_state=None if est is None else np.array(est.state),
                      completed=completed)
        self.mission.records[-1] = rec
        self.last_record = rec
        rel = rec.relative_final
        pred = rec.predicted_end(self.mission.plan)
        text = f"playback {'done' if completed else 'interrupted'} after {now - rec.start_time:.1f} s"
        if rel is not None:
            text += (f": relative pose x {rel[0]:.2f} y {rel[1]:.2f} (dead-reckoned) z {rel[2]:.3f} m, "
                     f"yaw {math.degrees(rel[5]):.1f} deg")
        # An uploaded plan carries knots only: without its trajectory there is no prediction to compare.
        has_prediction = self.mission.plan.predicted_states.shape[0] > 0
        if rel is not None and pred is not None and has_prediction:
            text += (f"; plan predicted x {pred[0]:.2f} y {pred[1]:.2f} z {pred[2]:.3f} "
                     f"yaw {math.degrees(pred[5]):.1f}; depth error {rel[2] - pred[2]:+.3f} m")
        self._event(now, SEV_INFO, text)
        if completed and rel is not None:
            plan = self.mission.plan
            # An uploaded plan carries its knots only (no trajectory, no target): the vehicle flies
            # them through its own model (once, at the end of playback: ~20-90 ms).
            end = predicted_final_state(plan) if has_prediction else self._modelled_end(plan)
            self._check_plan_end(now, rel, end)

    def _modelled_end(self, plan: Plan) -> FloatArray:
        """Where ``plan``'s knots take the vehicle from rest at the plan origin, by the onboard model."""
        if self._model is None:
            self._model = VehicleModel(self.vehicle)
        return simulate_knots(self._model, np.zeros(12), plan.knot_times, plan.knot_thrusts, PLAN_END_DT)

    def _check_plan_end(self, now: float, rel: FloatArray, target: FloatArray) -> None:
        """WARNING when the playback ended outside PLAN_END_TOL_Z / _ANG of the plan's end, by the
        vehicle's own estimate (depth and attitude are measured; x, y are dead-reckoned and also told)."""
        g = self.tunables.get
        tol_z, tol_ang = g("PLAN_END_TOL_Z"), g("PLAN_END_TOL_ANG")
        dz = float(rel[2] - target[2])
        dang = [math.degrees(wrap(float(rel[k] - target[k]))) for k in (3, 4, 5)]
        dxy = math.hypot(float(rel[0] - target[0]), float(rel[1] - target[1]))
        if abs(dz) <= tol_z and max(abs(a) for a in dang) <= tol_ang:
            return
        self._event(now, SEV_WARNING, (
            f"playback ended outside tolerance by the vehicle's estimate: depth {dz:+.3f} m "
            f"(PLAN_END_TOL_Z {tol_z:g}), roll/pitch/yaw {dang[0]:+.1f}/{dang[1]:+.1f}/{dang[2]:+.1f} deg "
            f"(PLAN_END_TOL_ANG {tol_ang:g}); horizontal {dxy:.2f} m (dead-reckoned)"))

    def _enter_hold(self, mode: Mode, now: float, reason: str, severity: int | None = None) -> None:
        est = self._estimate
        if est is not None:
            self.setpoint = Setpoint(depth=float(est.state[2]), yaw=float(est.state[5]))
        self._set_mode(mode, now, reason, severity)

    def _surface(self, now: float, reason: str) -> None:
        """Closed-loop ascent to depth 0 at the present heading (SURFACE disarms at the top)."""
        est = self._estimate
        self.setpoint = Setpoint(depth=0.0, yaw=float(est.state[5]) if est is not None else 0.0)
        self._set_mode(Mode.SURFACE, now, reason, SEV_CRITICAL)

    def _failsafe(self, now: float, why: str) -> None:
        """The configured failsafe (FS_ACTION) for a recovery that cannot go on: hold or surface."""
        if self._failsafe_done:
            return
        self._failsafe_done = True
        self.failsafe_reason = why
        if self.tunables.get("FS_ACTION") >= 0.5:
            self._surface(now, f"FAILSAFE surface: {why}")
        else:
            self._event(now, SEV_CRITICAL, f"FAILSAFE hold: {why}; holding depth and attitude "
                        "until the operator acts")

    def _failsafe_passive(self, now: float, why: str) -> None:
        """Not controllable: every thruster off; ODIN is positively buoyant and rises on its own."""
        self.failsafe_reason = why
        self._failsafe_done = True
        self._abort(now, f"FAILSAFE surface: {why}")
        self._passive_failsafe = True  # the FC's own decision: taken again if a fault changes it

    def _abort(self, now: float, reason: str) -> None:
        self._finish_playback(now, completed=False)
        self._set_mode(Mode.ABORT, now, f"ABORT: {reason}; thrusters at zero, rising by buoyancy")

    def _set_mode(self, mode: Mode, now: float, reason: str, severity: int | None = None) -> None:
        old = self.mode
        self.mode = mode
        self.reason = reason
        self.mode_since = now
        self._passive_failsafe = False
        if mode in (Mode.DISARMED, Mode.ABORT):
            self.setpoint = None
            self._ascent = None
            if mode == Mode.DISARMED:
                self.mission = None
                self.fault_models.clear()
                self._plan_knew = {}  # the stored plan knows nothing of the next mission's faults
                if self.faulted:
                    # Disarmed at the surface the operator can inspect; a persisting fault is found again.
                    self._event(now, SEV_WARNING, f"thruster fault marks cleared: {sorted(self.faulted)}")
                    self.faulted.clear()
        if severity is None:
            severity = SEV_CRITICAL if mode == Mode.ABORT else (
                SEV_WARNING if mode == Mode.FAULT_HOLD else SEV_NOTICE)
        self._event(now, severity, f"{old.name} -> {mode.name}: {reason}")

    def _event(self, now: float, severity: int, text: str) -> None:
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "t=%.2f %s", now, text)
        self._events.append(VehicleEvent(now, severity, text))

    def _progress(self, now: float) -> float:
        m = self.mission
        if m is None or m.playback_start is None:
            return 0.0
        if self.mode == Mode.PLAYBACK:
            return max(0.0, now - m.playback_start)
        return m.plan.duration if self.last_record and self.last_record.completed else 0.0

    def _plan_id(self, plan: Plan | None) -> int | None:
        """``plan.plan_id`` (a SHA-256 over the knots), computed once per plan, not every tick."""
        if plan is None:
            return None
        cached = self._id_cache
        if cached is None or cached[0] is not plan:
            cached = self._id_cache = (plan, plan.plan_id)
        return cached[1]
