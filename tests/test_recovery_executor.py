"""The executor's reaction to thruster failures: controllability, hold, failsafes, second failures."""

from __future__ import annotations

import numpy as np
import pytest
from test_executor import Plans, armed_in_dive, cmd, est_at, make_plan

from odin_fc.messages import CommandKind, Mode, WrenchRequest
from odin_fc.parameters import Parameters


@pytest.fixture
def params() -> Parameters:
    p = Parameters()
    p.set("SETTLE_HOLD_S", 1.0)
    return p


def in_playback(params: Parameters):
    ex = armed_in_dive(params, make_plan(duration=30.0))
    ex.step(1.0, est_at(1.0))
    ex.step(2.1, est_at(2.1))
    assert ex.mode == Mode.PLAYBACK
    return ex


def texts(ex) -> list[str]:
    return [e.text for e in ex.drain_events()]


def test_controllable_failure_holds_and_says_so(params):
    ex = in_playback(params)
    ex.report_faults({6: "thrust: 0.00 N reported, 1.00 N expected"}, 3.0)
    out = ex.step(3.0, est_at(3.0))
    assert ex.mode == Mode.FAULT_HOLD and isinstance(out.request, WrenchRequest)
    assert ex.controllability is not None and ex.controllability.controllable
    events = texts(ex)
    assert any("thruster 6 unusable: thrust" in t and "detected t=3.000 s" in t for t in events)
    assert any("-> FAULT_HOLD" in t and "controllable" in t for t in events)


def test_failure_without_a_pure_direction_still_holds_when_the_survivors_can(params):
    # 1 and 3: no pure sway is left (§2.5), but the hold wrench is: the decision is hold capability,
    # the missing direction is the replanner's business.
    ex = in_playback(params)
    ex.report_faults({1: "silent", 3: "silent"}, 3.0)
    out = ex.step(3.0, est_at(3.0))
    assert ex.mode == Mode.FAULT_HOLD and out.armed
    assert ex.controllability is not None and ex.controllability.can_hold
    assert not ex.controllability.controllable and "no pure" in ex.reason


def test_failure_the_survivors_cannot_hold_surfaces_by_buoyancy_at_once(params):
    ex = in_playback(params)
    ex.report_faults({2: "dead", 5: "dead", 6: "dead"}, 3.0)  # roll and pitch torque rows of 4, 8 equal
    out = ex.step(3.0, est_at(3.0))
    assert ex.mode == Mode.ABORT and not out.armed
    assert "FAILSAFE surface" in ex.reason and "cannot hold" in ex.failsafe_reason
    assert any("FAILSAFE surface" in t for t in texts(ex))


def test_second_failure_during_the_hold_restarts_the_wait_or_surfaces(params):
    ex = in_playback(params)
    ex.report_faults({6: "dead"}, 3.0)
    ex.step(3.0, est_at(3.0))
    ex.report_faults({5: "dead"}, 10.0)  # 5 and 6 still leave the vehicle controllable
    ex.step(10.0, est_at(10.0))
    assert ex.mode == Mode.FAULT_HOLD and ex.mode_since == 10.0
    assert any("failed too" in t and "[5, 6]" in t for t in texts(ex))
    ex.report_faults({2: "dead"}, 12.0)  # 2, 5, 6: not controllable
    ex.step(12.0, est_at(12.0))
    assert ex.mode == Mode.ABORT and "FAILSAFE" in ex.reason


def test_no_replan_within_the_timeout_surfaces_with_the_reason(params):
    params.set("FS_REPLAN_S", 5.0)
    ex = in_playback(params)
    ex.report_faults({6: "dead"}, 3.0)
    for t in np.arange(3.0, 8.0, 0.5):
        ex.step(float(t), est_at(float(t)))
    assert ex.mode == Mode.FAULT_HOLD
    ex.step(8.1, est_at(8.1))
    assert ex.mode == Mode.SURFACE and "no new plan within FS_REPLAN_S" in ex.reason
    out = ex.step(8.2, est_at(8.2))
    assert isinstance(out.request, WrenchRequest) and out.armed  # closed-loop ascent on 7 thrusters
    ex.step(9.0, est_at(9.0, depth=0.1))
    assert ex.mode == Mode.DISARMED


def test_failsafe_hold_keeps_holding_and_tells_once(params):
    params.set("FS_REPLAN_S", 5.0)
    params.set("FS_ACTION", 0)
    ex = in_playback(params)
    ex.report_faults({6: "dead"}, 3.0)
    for t in np.arange(3.0, 12.0, 0.5):
        ex.step(float(t), est_at(float(t)))
    assert ex.mode == Mode.FAULT_HOLD
    assert sum("FAILSAFE hold" in t for t in texts(ex)) == 1
    ex.plans = Plans(make_plan(failed=(6,)))  # a late plan is still welcome
    assert ex.command(cmd(CommandKind.RESUME_PLAYBACK), 12.0).accepted


def test_link_loss_in_the_hold_takes_the_failsafe(params):
    params.set("FS_LINK_S", 3.0)
    params.set("FS_GCS_ENABLE", 0)
    ex = in_playback(params)
    ex.note_link(100.0, 2.5)  # FS_GCS_ENABLE 0: the open-loop playback goes on, with a warning
    assert ex.mode == Mode.PLAYBACK
    params.set("FS_GCS_ENABLE", 2)
    ex.report_faults({6: "dead"}, 3.0)
    ex.step(3.0, est_at(3.0))
    ex.note_link(2.0, 4.0)
    assert ex.mode == Mode.FAULT_HOLD
    ex.note_link(3.5, 5.0)
    assert ex.mode == Mode.SURFACE and "no ground station heard" in ex.reason


def test_plan_origin_is_the_first_playback_start_across_a_resume(params):
    ex = in_playback(params)
    origin = ex.plan_origin()
    assert origin is not None and origin[2] == pytest.approx(1.5)
    ex.report_faults({6: "dead"}, 3.0)
    ex.step(3.0, est_at(3.0, x=0.7))
    ex.plans = Plans(make_plan(failed=(6,)))
    assert ex.command(cmd(CommandKind.RESUME_PLAYBACK), 4.0).accepted
    ex.step(4.02, est_at(4.02, x=0.8))
    assert ex.mode == Mode.PLAYBACK
    assert ex.last_record is not None and ex.last_record.start_state[0] == pytest.approx(0.7)
    np.testing.assert_allclose(ex.plan_origin(), origin)  # the mission frame does not move
