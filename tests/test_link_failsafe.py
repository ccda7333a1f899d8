"""Issue 12 item 7: the link-loss failsafe (FS_GCS_ENABLE after FS_LINK_S) in every armed mode."""

from __future__ import annotations

import numpy as np
import pytest
from test_executor import Plans, armed_in_dive, cmd, est_at, make_plan

from odin_fc.executor.machine import SEV_CRITICAL, Executor
from odin_fc.messages import CommandKind, Mode, WrenchRequest
from odin_fc.parameters import Parameters

CONTINUE, HOLD, SURFACE = 0, 1, 2


@pytest.fixture
def params() -> Parameters:
    p = Parameters()
    p.set("SETTLE_HOLD_S", 1.0)
    p.set("FS_LINK_S", 5.0)
    return p


def reach(params: Parameters, mode: Mode) -> Executor:
    """An executor in ``mode`` at t = 10 (the link always fresh until then)."""
    if mode == Mode.ARMED:
        ex = Executor(params, Plans(make_plan()))
        ex.step(0.0, est_at(0.0, depth=0.0))
        assert ex.command(cmd(CommandKind.ARM), 0.0).accepted
        ex.step(10.0, est_at(10.0, depth=0.0))
        return ex
    ex = armed_in_dive(params, make_plan(duration=30.0))
    if mode == Mode.DIVE:
        ex.step(0.2, est_at(0.2, depth=0.3))
    elif mode == Mode.SETTLE:
        ex.step(1.0, est_at(1.0))
    else:
        ex.step(1.0, est_at(1.0))
        ex.step(2.1, est_at(2.1))  # PLAYBACK
        if mode == Mode.PLAN_END_HOLD:
            ex.step(33.0, est_at(33.0))
        elif mode == Mode.FAULT_HOLD:
            ex.report_faults({6: "dead"}, 3.0)
            ex.step(3.0, est_at(3.0))
    assert ex.mode == mode, ex.mode
    ex.drain_events()
    return ex


def depth_of(ex: Executor) -> float:
    est = ex._estimate
    return 1.5 if est is None else float(est.state[2])


ARMED_MODES = [Mode.ARMED, Mode.DIVE, Mode.SETTLE, Mode.PLAYBACK, Mode.PLAN_END_HOLD, Mode.FAULT_HOLD]


def lose_link(ex: Executor) -> tuple[Mode, list]:
    t = ex._now
    before = ex.mode
    ex.note_link(4.9, t)  # within FS_LINK_S: nothing
    assert ex.mode == before
    ex.note_link(5.1, t + 0.02)
    out = ex.step(t + 0.04, est_at(t + 0.04, depth=depth_of(ex)))
    return ex.mode, [out, ex.drain_events()]


@pytest.mark.parametrize("mode", ARMED_MODES)
def test_surface_action_in_every_armed_mode(params, mode):
    params.set("FS_GCS_ENABLE", SURFACE)
    ex = reach(params, mode)
    ex.note_link(4.9, ex._now)
    assert ex.mode == mode  # not yet: the timeout is FS_LINK_S
    new, (out, events) = lose_link(ex)
    critical = [e for e in events if e.severity == SEV_CRITICAL and "FAILSAFE link lost" in e.text]
    assert critical, [e.text for e in events]
    if mode == Mode.ARMED:
        assert new == Mode.DISARMED and not out.armed
    else:
        assert new == Mode.SURFACE and out.armed and isinstance(out.request, WrenchRequest)
        assert ex.setpoint is not None and ex.setpoint.depth == 0.0


@pytest.mark.parametrize("mode", ARMED_MODES)
def test_hold_action_in_every_armed_mode(params, mode):
    params.set("FS_GCS_ENABLE", HOLD)
    ex = reach(params, mode)
    depth = depth_of(ex)
    new, (out, events) = lose_link(ex)
    assert any(e.severity == SEV_CRITICAL and "FAILSAFE link lost" in e.text for e in events)
    if mode == Mode.ARMED:
        assert new == Mode.DISARMED
    elif mode in (Mode.PLAN_END_HOLD, Mode.FAULT_HOLD):
        assert new == mode  # already holding
    else:
        assert new == Mode.LINK_HOLD and isinstance(out.request, WrenchRequest)
        assert ex.setpoint is not None and ex.setpoint.depth == pytest.approx(depth)  # where it was


@pytest.mark.parametrize("mode", ARMED_MODES)
def test_continue_action_warns_and_goes_on(params, mode):
    params.set("FS_GCS_ENABLE", CONTINUE)
    ex = reach(params, mode)
    new, (_out, events) = lose_link(ex)
    expected = {Mode.SETTLE: (Mode.SETTLE, Mode.PLAYBACK)}.get(mode, (mode,))
    assert new in expected
    assert sum("FAILSAFE link lost" in e.text and e.severity == SEV_CRITICAL for e in events) == 1


def test_failsafe_fires_once_per_loss_and_again_after_the_link_returned(params):
    params.set("FS_GCS_ENABLE", CONTINUE)
    ex = reach(params, Mode.PLAYBACK)
    for t in np.arange(10.0, 12.0, 0.1):
        ex.note_link(6.0 + t, float(t))
    assert sum("FAILSAFE" in e.text for e in ex.drain_events()) == 1
    ex.note_link(0.1, 12.0)
    assert any("heard again" in e.text for e in ex.drain_events())
    ex.note_link(6.0, 18.0)
    assert sum("FAILSAFE" in e.text for e in ex.drain_events()) == 1


def test_no_failsafe_when_disarmed_or_without_a_link(params):
    ex = Executor(params, Plans(make_plan()))
    ex.step(0.0, est_at(0.0))
    ex.note_link(1e9, 1.0)
    ex.note_link(None, 2.0)
    assert ex.mode == Mode.DISARMED and not ex.drain_events()
    ex2 = reach(params, Mode.PLAYBACK)
    ex2.note_link(None, 11.0)  # no link configured at all: nothing to lose
    assert ex2.mode == Mode.PLAYBACK


def test_link_hold_resumes_with_a_new_plan(params):
    params.set("FS_GCS_ENABLE", HOLD)
    ex = reach(params, Mode.PLAYBACK)
    lose_link(ex)
    assert ex.mode == Mode.LINK_HOLD
    ex.note_link(0.1, 11.0)
    assert ex.command(cmd(CommandKind.RESUME_PLAYBACK), 11.0).accepted
    assert ex.mode == Mode.PLAYBACK
