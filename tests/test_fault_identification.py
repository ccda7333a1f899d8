"""Fault identification in the SITL loop (FC + simulator in lockstep, no ground station): stuck and
weak thrusters are identified with their measured thrust or gain, reported in ODIN_THRUSTER_FAULT,
and the vehicle holds on the survivors with the identified model; failures during the dive; the
best-ascent failsafe for a thruster stuck pushing down; the plan-end tolerance warning.

Faults land 2 s into the playback of the manual plan (surge and turn: thrusters 1, 7 at −2.4 and
−3.6 N, 3, 5 at +2.4 and +3.6 N, the verticals at the −0.75 N hold), with sensor noise and 5 % CAN
frame loss. Truth comes from the simulator's fault spec; nothing here reads it on the FC side.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_fc_sitl import ScriptLink, _channels, manual_plan
from test_telemetry_health import Capture

from odin_fc.app import FcConfig, FlightController
from odin_fc.executor import Executor
from odin_fc.link.plan_store import PlanStore
from odin_fc.link.telemetry import LinkCounters, TelemetryStreamer
from odin_fc.messages import (
    CommandKind,
    FaultEvidence,
    Mode,
    OperatorCommand,
    StateEstimate,
    ThrusterFault,
    ThrusterFaultKind,
    ThrustRequest,
)
from odin_fc.model import controllability, default_params
from odin_fc.model.mismatch import ModelMismatch
from odin_fc.parameters import Parameters
from odin_fc.protocol.mavlink import dialect as load_dialect
from sim_bridge.faults import Anchor, FaultEvent, FaultSpec
from sim_bridge.launcher import LaunchConfig, SitlVehicle
from sim_bridge.simulator import SimConfig

D = load_dialect()
P = default_params()


class MavlinkCaptureLink(ScriptLink):
    """A scripted link that also streams the telemetry as MAVLink (the real TelemetryStreamer)."""

    def __init__(self, script) -> None:
        super().__init__(script)
        self.sink = Capture()
        self.streamer = TelemetryStreamer(D.MAVLink(self.sink, 1, 1), D, LinkCounters(), lambda: None,
                                          {"ODIN_THRUSTER_FAULT": 1.0})
        self.faults: list = []  # every ODIN_THRUSTER_FAULT sent

    def publish(self, telemetry) -> None:
        super().publish(telemetry)
        self.streamer.publish(telemetry, telemetry.time)
        self.faults.extend(self.sink.messages("ODIN_THRUSTER_FAULT"))


NO_MISMATCH = ModelMismatch()


def fly(duration: float, faults: list[FaultEvent], seed: int = 3, script=None, params=None,
        mismatch: ModelMismatch = NO_MISMATCH, plan=None, store=None, link=None):
    store = store or PlanStore()
    store.replace(plan if plan is not None else manual_plan())
    link = link or MavlinkCaptureLink(script or [(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    holder: dict[str, FlightController] = {}

    def factory(bus):
        fc = FlightController(FcConfig(), bus=bus, link=link, plans=store)
        for name, value in {"SETTLE_HOLD_S": 1.0, **(params or {})}.items():
            fc.params.set(name, value)
        holder["fc"] = fc
        return fc

    sim = SimConfig(duration=duration, seed=seed, frame_drop=0.05, model_mismatch=mismatch)
    vehicle = SitlVehicle(LaunchConfig(sim=sim, can=f"local:ident-{next(_channels)}", faults=faults),
                          fc_factory=factory)
    summary = vehicle.run()
    assert vehicle.result is not None
    return holder["fc"], link, vehicle.result.truth, summary


def onset(truth, thruster: int) -> float:
    col = truth.fault[: truth.rows, thruster - 1]
    return float(truth.time[: truth.rows][int(np.argmax(col != 0)) - 1])


CASES = [(1, 2.5), (6, 2.5), (7, 2.5), (3, -2.0), (4, -2.0), (5, -2.0)]


@pytest.mark.parametrize(("thruster", "stuck"), CASES)
def test_stuck_thruster_is_identified_with_its_thrust_and_held_on_the_survivors(thruster, stuck):
    fc, link, truth, _ = fly(24.0, [FaultEvent(2.0, thruster, FaultSpec.stuck(stuck), Anchor.PLAYBACK)],
                             seed=thruster)
    f = fc.reporter.published[thruster]
    assert f.kind == ThrusterFaultKind.STUCK, f
    assert abs(f.bias - stuck) <= 0.05 and f.bias_sigma < 0.05, f
    assert f.thrust_min == f.thrust_max == pytest.approx(f.bias)
    assert f.detected_at - onset(truth, thruster) <= 0.3
    assert set(fc.reporter.published) == {thruster}  # no other thruster accused
    # The hold on the survivors, with the stuck thrust as a known disturbance, holds depth and heading.
    assert fc.executor.mode == Mode.FAULT_HOLD and fc.executor.controllability.can_hold
    sp = fc.executor.setpoint
    x = truth.state[truth.rows - 1]
    assert abs(x[2] - sp.depth) < 0.1 and abs(math.remainder(x[5] - sp.yaw, 2 * math.pi)) < math.radians(5)
    # Reported on MAVLink: at detection and at 1 Hz while armed, the fields as the dialect says.
    sent = [m for m in link.faults if m.thruster == thruster]
    assert sent and all(m.kind == D.ODIN_THRUSTER_FAULT_KIND_STUCK for m in sent[-3:])
    last = sent[-1]
    assert last.gain == 0.0 and abs(last.bias - stuck) <= 0.05
    assert last.evidence & (D.ODIN_FAULT_EVIDENCE_THRUST | D.ODIN_FAULT_EVIDENCE_ESC_FLAGS
                            | D.ODIN_FAULT_EVIDENCE_STUCK)
    assert abs(last.detected_usec - f.detected_at * 1e6) < 2
    assert len(sent) >= 3  # detection (+ refinements) + the 1 Hz repeats over the ~5 s of hold


@pytest.mark.parametrize("thruster", [5, 7])
def test_weak_thruster_is_identified_with_its_gain(thruster):
    fc, link, _truth, _ = fly(26.0, [FaultEvent(2.0, thruster, FaultSpec.weak(0.5), Anchor.PLAYBACK)],
                              seed=10 + thruster)
    f = fc.reporter.published[thruster]
    assert f.kind == ThrusterFaultKind.WEAK, f
    assert abs(f.gain - 0.5) <= 0.05 and f.gain_sigma < 0.05, f
    assert f.thrust_min == pytest.approx(0.5 * f.gain / 0.5 * P.thrust_min[thruster - 1])
    assert fc.executor.mode == Mode.FAULT_HOLD
    kinds = [m.kind for m in link.faults if m.thruster == thruster]
    # Identified while the command was steady it may first read as stuck; it is re-published when
    # the hold's command change tells the two apart.
    assert kinds[-1] == D.ODIN_THRUSTER_FAULT_KIND_WEAK
    assert thruster not in fc.executor.unusable()  # still used, through its gain


def test_cleared_fault_is_reported_healthy_after_disarm():
    script = [(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION), (21.0, CommandKind.DISARM)]
    fc, link, _, _ = fly(22.0, [FaultEvent(2.0, 6, FaultSpec.stuck(2.5), Anchor.PLAYBACK)], script=script)
    kinds = [m.kind for m in link.faults if m.thruster == 6]
    assert D.ODIN_THRUSTER_FAULT_KIND_STUCK in kinds and kinds[-1] == D.ODIN_THRUSTER_FAULT_KIND_HEALTHY
    assert fc.reporter.published == {}
    assert any("thruster 6 fault cleared" in e for e in link.events)


def test_dead_thruster_during_the_dive_continues_on_the_survivors_and_holds_for_a_replan():
    # Thruster 6 dies 3 s into the dive (it carries a quarter of the buoyancy hold): the survivors can
    # hold, so the dive goes on; the plan needs 6, so the settle ends in FAULT_HOLD with the plan
    # frame anchored there (the ground station can replan from it) instead of never playing.
    fc, link, _, _ = fly(30.0, [FaultEvent(4.0, 6, FaultSpec.dead())], seed=4)
    modes = [m for _, m in link.modes]
    assert Mode.DIVE in modes and modes[-1] == Mode.FAULT_HOLD and Mode.PLAYBACK not in modes
    assert any("going on with the dive" in e or "going on with the settle" in e for e in link.events)
    assert any("cannot start playback" in e and "plan frame starts here" in e for e in link.events)
    assert fc.executor.plan_origin() is not None
    assert fc.reporter.published[6].kind == ThrusterFaultKind.DEAD


def test_plan_end_outside_tolerance_by_its_own_estimate_warns():
    # A phantom yaw torque (detection off) turns the vehicle ~15 deg off the plan's heading.
    _fc, link, _, _ = fly(30.0, [FaultEvent(0.0, 7, FaultSpec.phantom(1.0, 0.8), Anchor.PLAYBACK)],
                         params={"PHAN_DETECT": 0})
    assert Mode.PLAN_END_HOLD in [m for _, m in link.modes]
    assert any("playback ended outside tolerance by the vehicle's estimate" in e for e in link.events)


def test_healthy_playback_ends_without_the_tolerance_warning():
    _fc, link, _, _ = fly(30.0, [])
    assert Mode.PLAN_END_HOLD in [m for _, m in link.modes]
    assert not any("outside tolerance" in e for e in link.events)


def test_an_uploaded_plan_is_checked_against_the_end_its_knots_give_in_the_onboard_model():
    """Over MAVLink only the knots travel (no trajectory, no target): the vehicle flies them through
    its own model. Compared with zeros instead, every good playback was flagged (the README's
    mission); a real miss is still flagged."""
    from odin_fc.model import default_params
    from odin_fc.protocol.mavlink.plan_items import plan_from_wire, wire_plan

    uploaded = plan_from_wire(wire_plan(manual_plan()), default_params())
    assert uploaded.predicted_states.shape[0] == 0
    _fc, link, _, _ = fly(30.0, [], plan=uploaded)
    assert Mode.PLAN_END_HOLD in [m for _, m in link.modes]
    assert not any("outside tolerance" in e for e in link.events)
    _fc, link, _, _ = fly(30.0, [FaultEvent(0.0, 7, FaultSpec.phantom(1.0, 0.8), Anchor.PLAYBACK)],
                         params={"PHAN_DETECT": 0}, plan=uploaded)
    assert any("playback ended outside tolerance by the vehicle's estimate" in e for e in link.events)


# --- the hold-or-surface decision with a stuck thruster (executor alone) -------------------------


def estimate(t: float, depth: float = 2.0) -> StateEstimate:
    x = np.zeros(12)
    x[2] = depth
    return StateEstimate(t, x, np.full(12, 1e-3))


def stuck(i: int, thrust: float, t: float = 3.0) -> ThrusterFault:
    return ThrusterFault(t, i, ThrusterFaultKind.STUCK, FaultEvidence.THRUST, 0.0, 0.01, thrust, 0.01,
                         thrust, thrust, t, t, f"stuck at {thrust} N")


def dead(i: int, t: float = 3.0) -> ThrusterFault:
    return ThrusterFault(t, i, ThrusterFaultKind.DEAD, FaultEvidence.THRUST, 0.0, 0.01, 0.0, 0.01, 0.0, 0.0,
                         t, t, "dead")


def in_playback(ident_wait: float | None = None) -> Executor:
    """An executor in PLAYBACK; ``ident_wait``: FS_IDENT_S (0 for tests of what follows a cannot-hold
    verdict, which otherwise first waits FS_IDENT_S on a stuck or dead reading just made)."""
    store = PlanStore()
    store.replace(manual_plan())
    params = Parameters()
    if ident_wait is not None:
        params.set("FS_IDENT_S", ident_wait)
    ex = Executor(params, store)
    ex.step(0.0, estimate(0.0))
    for kind in (CommandKind.ARM, CommandKind.START_MISSION):
        assert ex.command(OperatorCommand(0.0, kind)).accepted
    ex.mode = Mode.PLAYBACK  # (the dive and settle are tested elsewhere)
    ex.mission.playback_start = 0.0
    return ex


def test_stuck_thrust_the_survivors_can_cancel_is_held_with_the_disturbance():
    ex = in_playback()
    ex.report_identified([stuck(2, -3.0)], 3.0)
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.FAULT_HOLD and ex.controllability.can_hold
    assert out.faults and out.faults[0].kind == ThrusterFaultKind.STUCK and 2 in out.unusable


def test_thruster_stuck_pushing_down_that_the_survivors_cannot_hold_takes_the_best_ascent():
    # 4 and 6 dead, 2 stuck at -10 N (10 N down, more than the 3 N of buoyancy): off, ODIN would sink.
    ex = in_playback(ident_wait=0.0)
    ex.report_identified([dead(4), dead(6), stuck(2, -10.0)], 3.0)
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.SURFACE and out.armed and isinstance(out.request, ThrustRequest)
    texts = [e.text for e in ex.drain_events()]
    assert any("FAILSAFE ascent" in t and "cannot hold" in t for t in texts)
    gamma = out.request.thrust
    tcm = np.asarray(P.tcm)
    # The survivors push up as hard as they can: 8 at its upper bound (the only vertical left).
    assert gamma[7] == pytest.approx(P.thrust_max[7], abs=1e-6) and gamma[1] == pytest.approx(-10.0)
    net_down = P.net_weight + float(tcm[2] @ gamma)
    assert net_down > 0 and "CANNOT SURFACE" in ex.reason  # 5.8 N up against 10 - 3 N down: still sinks
    # It is kept at the surface too (not disarmed: the stuck thruster would pull it down again).
    out = ex.step(4.0, estimate(4.0, depth=0.0))
    assert ex.mode == Mode.SURFACE and isinstance(out.request, ThrustRequest)


def test_stuck_thruster_the_survivors_cannot_hold_but_buoyancy_beats_surfaces_passively():
    ex = in_playback(ident_wait=0.0)
    ex.report_identified([dead(4), dead(6), stuck(2, -1.0)], 3.0)  # 1 N down < 3 N of buoyancy
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.ABORT and not out.armed
    assert "rises by buoyancy" in ex.reason and "cannot hold" in ex.failsafe_reason


def test_hold_capability_counts_a_stuck_thrust_as_a_disturbance():
    from odin_fc.model.thrusters import hold_capability, thrust_bounds

    lo, hi = thrust_bounds(P)
    assert hold_capability(P) == pytest.approx(1.0)
    lo[1] = hi[1] = -3.0  # 2 stuck pushing 3 N down: the other verticals cancel it
    assert hold_capability(P, bounds=(lo, hi)) == pytest.approx(1.0)
    lo[3] = hi[3] = lo[5] = hi[5] = 0.0  # and 4, 6 dead: 8 alone cannot
    assert hold_capability(P, bounds=(lo, hi)) < 1.0


def test_stuck_down_thruster_the_survivors_cannot_hold_in_sitl_takes_the_best_ascent():
    # In the loop: 4 and 6 die and 2 sticks at -10 N (10 N down) 2 s into the playback.
    faults = [FaultEvent(2.0, 4, FaultSpec.dead(), Anchor.PLAYBACK),
              FaultEvent(2.0, 6, FaultSpec.dead(), Anchor.PLAYBACK),
              FaultEvent(2.0, 2, FaultSpec.stuck(-10.0), Anchor.PLAYBACK)]
    fc, link, truth, _ = fly(24.0, faults, seed=5)
    assert fc.executor.mode == Mode.SURFACE and fc.executor.failsafe_reason
    assert any("FAILSAFE ascent" in e for e in link.events)
    assert fc.command is not None and fc.command.thrust[7] == pytest.approx(P.thrust_max[7], abs=0.01)
    # Still sinking (net 1.2 N down at the best ascent; measured 0.023 m/s), far slower than the
    # ~0.15 m/s of the 7 N net with every thruster off (drag balance 27 v + 898 v^3 = 7).
    x = truth.state[: truth.rows]
    t = truth.time[: truth.rows]
    late = t > t[-1] - 3.0
    rate = np.polyfit(t[late], x[late, 2], 1)[0]
    assert 0.0 < rate < 0.05, rate


def test_a_hold_impossible_even_at_zero_wrench_is_said_in_words_not_as_minus_inf():
    from odin_fc.model.thrusters import thrust_bounds

    lo, hi = thrust_bounds(P, failed=(2, 3))
    lo[0] = hi[0] = -7.9  # 1 stuck: the five left cannot cancel it in every direction
    ctrl = controllability(P, (2, 3), bounds=(lo, hi))
    assert ctrl.hold == -math.inf and not ctrl.can_hold
    assert "-inf" not in ctrl.hold_text() and "stuck thrusts" in ctrl.hold_text()
    assert controllability(P, (6,)).hold_text() == "hold capability 1.00 of the hold wrench"
