"""The executor's mode state machine: arming rules, phases, abort, plan end, faults, events."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from odin_fc.executor import Executor, relative_state
from odin_fc.messages import CommandKind, Mode, OperatorCommand, StateEstimate, ThrustRequest, WrenchRequest
from odin_fc.parameters import Parameters
from odin_fc.plan import Plan


class Plans:
    def __init__(self, plan: Plan | None) -> None:
        self.plan = plan

    def current(self) -> Plan | None:
        return self.plan


def make_plan(failed: tuple[int, ...] = (), duration: float = 4.0) -> Plan:
    g0 = np.array([1.0, -0.5, -1.0, -0.5, 1.0, -0.5, -1.0, -0.5])
    g1 = np.array([2.0, -1.0, -2.0, -1.0, 2.0, -1.0, -2.0, -1.0])
    thrust = np.vstack([g0, g1])
    for f in failed:
        thrust[:, f - 1] = 0.0
    xt = np.zeros(12)
    xt[:3] = (1.0, 0.5, 0.1)
    return Plan(knot_times=np.array([0.0, duration]), knot_thrusts=thrust, criterion="manual",
                x0=np.zeros(12), xT=xt, failed=failed)


def est_at(t: float, depth: float = 1.5, yaw: float = 0.0, roll: float = 0.0,
           x: float = 0.0) -> StateEstimate:
    s = np.zeros(12)
    s[0], s[2], s[3], s[5] = x, depth, roll, yaw
    return StateEstimate(t, s, np.full(12, 0.01))


def cmd(kind: CommandKind, t: float = 0.0) -> OperatorCommand:
    return OperatorCommand(t, kind, "test")


@pytest.fixture
def params() -> Parameters:
    p = Parameters()
    p.set("SETTLE_HOLD_S", 1.0)
    return p


def armed_in_dive(params: Parameters, plan: Plan | None = None) -> Executor:
    ex = Executor(params, Plans(plan or make_plan()))
    ex.step(0.0, est_at(0.0, depth=0.0))
    assert ex.command(cmd(CommandKind.ARM), 0.0).accepted
    assert ex.command(cmd(CommandKind.START_MISSION), 0.1).accepted
    return ex


def test_refuses_to_arm_without_a_plan_or_an_estimate(params):
    ex = Executor(params, Plans(None))
    ex.step(0.0, est_at(0.0))
    r = ex.command(cmd(CommandKind.ARM), 0.0)
    assert not r.accepted and "no valid plan" in r.reason
    assert ex.mode == Mode.DISARMED
    ex2 = Executor(params, Plans(make_plan()))
    r = ex2.command(cmd(CommandKind.ARM), 0.0)
    assert not r.accepted and "no state estimate" in r.reason
    assert any("ARM refused" in e.text for e in ex2.drain_events())


def test_refuses_a_plan_that_needs_an_unusable_thruster(params):
    params.set("THR_UNUSABLE", 1 << 2)  # thruster 3
    ex = Executor(params, Plans(make_plan()))
    ex.step(0.0, est_at(0.0))
    r = ex.command(cmd(CommandKind.ARM), 0.0)
    assert not r.accepted and "[3]" in r.reason
    ex.plans = Plans(make_plan(failed=(2, 3)))
    assert ex.command(cmd(CommandKind.ARM), 0.0).accepted
    assert ex.unusable() == frozenset({3})


def test_start_needs_arming(params):
    ex = Executor(params, Plans(make_plan()))
    ex.step(0.0, est_at(0.0))
    r = ex.command(cmd(CommandKind.START_MISSION), 0.0)
    assert not r.accepted and "needs ARMED" in r.reason


def test_full_mission_sequence_with_logged_transitions(params, caplog):
    caplog.set_level(logging.INFO, logger="odin_fc.executor.machine")
    plan = make_plan()
    ex = armed_in_dive(params, plan)
    assert ex.mode == Mode.DIVE and ex.armed
    out = ex.step(0.2, est_at(0.2, depth=0.3))
    assert isinstance(out.request, WrenchRequest)
    assert out.request.wrench[2] > 3.0  # pushes down harder than the buoyancy hold
    # Inside the tolerances: SETTLE, then PLAYBACK after SETTLE_HOLD_S.
    ex.step(5.0, est_at(5.0, depth=1.52))
    assert ex.mode == Mode.SETTLE
    ex.step(5.5, est_at(5.5, depth=1.49))
    ex.step(5.8, est_at(5.8, depth=1.60))  # out of tolerance: the hold timer restarts
    ex.step(6.5, est_at(6.5, depth=1.50))
    assert ex.mode == Mode.SETTLE
    out = ex.step(7.6, est_at(7.6, depth=1.50, yaw=0.01, x=2.0))
    assert ex.mode == Mode.PLAYBACK
    assert isinstance(out.request, ThrustRequest)
    np.testing.assert_allclose(out.request.thrust, plan.thrust_at(0.0))
    # The start pose is recorded (the plan frame's origin).
    assert ex.last_record is not None and ex.last_record.start_state[0] == 2.0
    out = ex.step(9.6, est_at(9.6, depth=1.50, yaw=0.3, x=2.0))  # open loop: no tolerance applies
    np.testing.assert_allclose(out.request.thrust, plan.thrust_at(2.0))
    assert out.status.plan_progress == pytest.approx(2.0)
    out = ex.step(11.6, est_at(11.6, depth=1.6, yaw=0.3, x=3.0))
    assert ex.mode == Mode.PLAN_END_HOLD and isinstance(out.request, WrenchRequest)
    rec = ex.last_record
    assert rec.completed and rec.end_time == pytest.approx(11.6)
    rel = rec.relative_final
    assert rel[0] == pytest.approx(math.cos(0.01)) and rel[1] == pytest.approx(-math.sin(0.01))
    assert rel[2] == pytest.approx(0.1) and rel[5] == pytest.approx(0.29)
    np.testing.assert_allclose(rec.final_error(plan)[:3], rel[:3] - plan.xT[:3])
    texts = [e.text for e in ex.drain_events()]
    for a, b in (("DISARMED", "ARMED"), ("ARMED", "DIVE"), ("DIVE", "SETTLE"), ("SETTLE", "PLAYBACK"),
                 ("PLAYBACK", "PLAN_END_HOLD")):
        assert any(t.startswith(f"{a} -> {b}") for t in texts), (a, b, texts)
    assert "PLAYBACK -> PLAN_END_HOLD" in caplog.text


def test_plan_end_can_surface_then_disarm(params):
    params.set("PLAN_END_ACTION", 1)
    ex = armed_in_dive(params)
    ex.step(1.0, est_at(1.0))
    ex.step(2.1, est_at(2.1))
    assert ex.mode == Mode.PLAYBACK
    ex.step(6.2, est_at(6.2))
    assert ex.mode == Mode.SURFACE
    out = ex.step(6.3, est_at(6.3, depth=1.4))
    assert out.request is not None and out.request.wrench[2] < 3.0  # less than hold: goes up
    ex.step(20.0, est_at(20.0, depth=0.1))
    assert ex.mode == Mode.DISARMED and not ex.armed


def executor_in(params: Parameters, phase: str) -> tuple[Executor, float]:
    """An executor with the test plan, armed (and started, unless ``phase`` is ARMED) and stepped
    at depth until it is in ``phase``; and the time of its last step."""
    ex = Executor(params, Plans(make_plan()))
    ex.step(0.0, est_at(0.0))
    ex.command(cmd(CommandKind.ARM), 0.0)
    t = 0.0
    if phase != "ARMED":
        ex.command(cmd(CommandKind.START_MISSION), 0.0)
        for t in (0.5, 1.0, 2.1, 6.5):
            if ex.mode.name == phase:
                break
            ex.step(t, est_at(t))
    assert ex.mode.name == phase
    return ex, t


@pytest.mark.parametrize("phase", ["ARMED", "DIVE", "SETTLE", "PLAYBACK", "PLAN_END_HOLD"])
def test_abort_from_any_state_zeroes_and_disarms(params, phase):
    ex, t = executor_in(params, phase)
    assert ex.command(cmd(CommandKind.ABORT), t).accepted
    out = ex.step(t + 0.02, est_at(t + 0.02))
    assert ex.mode == Mode.ABORT and not out.armed and out.request is None
    assert not ex.command(cmd(CommandKind.ARM), t).accepted  # disarm first
    assert ex.command(cmd(CommandKind.DISARM), t).accepted and ex.mode == Mode.DISARMED


def test_lost_estimate_aborts_closed_loop(params):
    ex = armed_in_dive(params)
    ex.step(0.5, est_at(0.5, depth=0.5))
    ex.step(2.0, None)
    assert ex.mode == Mode.ABORT and "no state estimate" in ex.reason


def test_dive_timeout_aborts(params):
    params.set("DIVE_TIMEOUT_S", 5.0)
    ex = armed_in_dive(params)
    for t in np.arange(0.2, 6.0, 0.2):
        ex.step(float(t), est_at(float(t), depth=0.5))  # never reaches the dive depth
    assert ex.mode == Mode.ABORT and "not done after 5 s" in ex.reason


def test_thruster_fault_in_playback_holds_then_resumes_with_a_replan(params):
    ex = armed_in_dive(params)
    ex.step(1.0, est_at(1.0))
    ex.step(2.1, est_at(2.1))
    assert ex.mode == Mode.PLAYBACK
    ex.report_faults({5: "ESC reports mismatch"}, 3.0)
    out = ex.step(3.0, est_at(3.0))
    assert ex.mode == Mode.FAULT_HOLD and isinstance(out.request, WrenchRequest)
    assert 5 in out.unusable
    assert ex.last_record is not None and not ex.last_record.completed
    # The old plan still uses thruster 5: refused, with the reason.
    r = ex.command(cmd(CommandKind.RESUME_PLAYBACK), 3.5)
    assert not r.accepted and "[5]" in r.reason
    ex.plans = Plans(make_plan(failed=(5,)))
    assert ex.command(cmd(CommandKind.RESUME_PLAYBACK), 4.0).accepted
    out = ex.step(4.02, est_at(4.02))
    assert ex.mode == Mode.PLAYBACK and out.request.thrust[4] == 0.0


@pytest.mark.parametrize("plan_failed, holds", [((), True), ((2, 3), False)])
def test_the_hold_test_counts_only_thrusters_the_allocator_may_use(params, plan_failed, holds):
    """The stored plan's failed thrusters are commanded 0 in every mode: with 2 and 3 failed in the
    plan and 6 failing now, the survivors cannot hold (capability 0), so the vehicle surfaces at once
    instead of a FAULT_HOLD it cannot keep (seen in a pool-plan campaign; 6 alone can be held)."""
    ex = armed_in_dive(params, make_plan(failed=plan_failed))
    ex.step(1.0, est_at(1.0))
    ex.step(2.1, est_at(2.1))
    assert ex.mode == Mode.PLAYBACK
    ex.report_faults({6: "ESC reports mismatch"}, 3.0)
    out = ex.step(3.0, est_at(3.0))
    assert ex.hold_test().can_hold is holds
    if holds:
        assert ex.mode == Mode.FAULT_HOLD
    else:
        assert ex.mode in (Mode.ABORT, Mode.SURFACE) and "cannot hold" in ex.reason, ex.reason
    assert set(plan_failed) | {6} <= set(out.unusable)


def test_start_is_refused_when_the_plans_failed_thrusters_leave_no_hold(params):
    """A plan made for 6, 7 and 8 failed cannot be flown from a dive: the others cannot hold depth
    and attitude (capability 0), so START says so instead of diving out of control."""
    ex = Executor(params, Plans(make_plan(failed=(6, 7, 8))))
    ex.step(0.0, est_at(0.0, depth=0.0))
    assert ex.command(cmd(CommandKind.ARM), 0.0).accepted
    r = ex.command(cmd(CommandKind.START_MISSION), 0.1)
    assert not r.accepted and "[6, 7, 8]" in r.reason and "cannot hold" in r.reason, r.reason
    assert ex.mode == Mode.ARMED and ex.mission is None
    ex.plans = Plans(make_plan(failed=(2, 3)))  # the pool experiment's set holds
    assert ex.command(cmd(CommandKind.START_MISSION), 0.2).accepted and ex.mode == Mode.DIVE


def test_relative_state_rotates_into_the_start_heading():
    start = np.zeros(12)
    start[:3] = (10.0, 5.0, 1.5)
    start[5] = math.pi / 2
    now = start.copy()
    now[:3] = (10.0, 7.0, 2.0)  # 2 m north of the start, heading north: 2 m ahead in the plan frame
    now[5] = -math.pi + 0.1 + math.pi / 2 + math.pi  # same heading + 0.1, written across the seam
    rel = relative_state(start, now)
    np.testing.assert_allclose(rel[:3], [2.0, 0.0, 0.5], atol=1e-12)
    assert rel[5] == pytest.approx(0.1)


def test_interrupted_playback_is_compared_with_the_prediction_at_that_moment():
    from odin_fc.executor import PlaybackRecord, predicted_state_at

    times = np.array([0.0, 2.0, 4.0])
    states = np.zeros((3, 12))
    states[:, 0] = (0.0, 1.0, 3.0)
    plan = make_plan()
    plan = Plan(knot_times=plan.knot_times, knot_thrusts=plan.knot_thrusts, criterion="manual",
                x0=plan.x0, xT=plan.xT, predicted_times=times, predicted_states=states)
    p = predicted_state_at(plan, 1.0)
    assert p is not None and p[0] == pytest.approx(0.5)
    end = np.zeros(12)
    end[0] = 0.7
    rec = PlaybackRecord(plan.plan_id, 10.0, np.zeros(12), end_time=11.0, end_state=end, completed=False)
    err = rec.final_error(plan)
    assert err is not None and err[0] == pytest.approx(0.2)
    # A plan without a trajectory has nothing to compare an interrupted playback with.
    assert predicted_state_at(make_plan(), 1.0) is None
    assert predicted_state_at(make_plan(), 5.0) is not None


@pytest.mark.parametrize("phase", ["DIVE", "SETTLE", "PLAYBACK"])
def test_operator_surface_gives_the_mission_up_with_a_closed_loop_ascent(params, phase):
    ex, t = executor_in(params, phase)
    assert ex.command(cmd(CommandKind.SURFACE), t).accepted
    out = ex.step(t + 0.02, est_at(t + 0.02))
    assert ex.mode == Mode.SURFACE and out.armed and out.request is not None
    assert out.request.wrench[2] < 3.0  # less than the hold's: it goes up, closed loop
    assert ex.command(cmd(CommandKind.SURFACE), t + 0.04).accepted  # asked again: surfacing already
    ex.step(t + 20.0, est_at(t + 20.0, depth=0.05))
    assert ex.mode == Mode.DISARMED


def test_operator_surface_is_refused_disarmed_and_after_an_abort(params):
    ex = Executor(params, Plans(make_plan()))
    ex.step(0.0, est_at(0.0))
    assert not ex.command(cmd(CommandKind.SURFACE), 0.0).accepted
    ex.command(cmd(CommandKind.ARM), 0.0)
    ex.command(cmd(CommandKind.ABORT), 0.0)
    result = ex.command(cmd(CommandKind.SURFACE), 0.1)
    assert not result.accepted and "buoyancy" in result.reason and ex.mode == Mode.ABORT


def test_plan_end_hold_resumes_only_a_new_plan(params):
    """A closing replan (ground station: the vehicle's estimate ended off the target) is flown from
    PLAN_END_HOLD; the finished plan itself is not played again from the wrong place."""
    ex, t = executor_in(params, "PLAN_END_HOLD")
    r = ex.command(cmd(CommandKind.RESUME_PLAYBACK), t + 0.1)
    assert not r.accepted and "flown to its end" in r.reason
    closing = make_plan(duration=2.0)
    ex.plans = Plans(closing)
    assert ex.command(cmd(CommandKind.RESUME_PLAYBACK), t + 0.2).accepted
    out = ex.step(t + 0.22, est_at(t + 0.22, x=0.4))
    assert ex.mode == Mode.PLAYBACK and ex.mission is not None and ex.mission.plan is closing
    assert isinstance(out.request, ThrustRequest)
    assert ex.last_record is not None and ex.last_record.start_state[0] == 0.0  # anchored where it resumed
    ex.step(t + 2.5, est_at(t + 2.5))
    assert ex.mode == Mode.PLAN_END_HOLD
