"""The failsafe is decided again when what is known about the thrusters changes (Monte Carlo cases
R00121 and R00334 of the 1 000-mission campaign, docs/fault-recovery.md):

- a weak thruster first read as stuck (the command was steady) stays weak once the command has
  moved, however long the command then stays steady;
- the fixed best ascent, taken for a stuck thruster, gives way to a closed-loop ascent when that
  thruster is re-identified weak and the survivors can hold;
- a cannot-hold verdict that rests on a stuck reading made under a steady command (it could be weak)
  waits FS_IDENT_S for the new command to tell, holding closed-loop, instead of surfacing at once;
- after the FC's own passive failsafe (thrusters off, rising by buoyancy), a thruster that sticks
  while off is still detected, and the decision is taken again: off no longer rises enough, so the
  survivors' best ascent; after the operator's ABORT it is only reported.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_fault_identification import dead, estimate, in_playback, stuck

from odin_fc.health.identify import ThrusterIdentifier
from odin_fc.health.monitor import FaultKind, ThrusterHealth
from odin_fc.messages import (
    CommandKind,
    FaultEvidence,
    Mode,
    OperatorCommand,
    ThrusterFault,
    ThrusterFaultKind,
    ThrustRequest,
)
from odin_fc.model import default_params

P = default_params()


def weak(i: int, gain: float, t: float = 3.0) -> ThrusterFault:
    lo, hi = float(P.thrust_min[i - 1]), float(P.thrust_max[i - 1])
    return ThrusterFault(t, i, ThrusterFaultKind.WEAK, FaultEvidence.THRUST, gain, 0.01, 0.0, 0.01,
                         gain * lo, gain * hi, t, t, f"weak gain {gain}")


# --- identification: excitation is summed over the evidence, not averaged -------------------------


def _identifier_with(frames: list[tuple[float, float, float]]) -> ThrusterIdentifier:
    ident = ThrusterIdentifier(P)
    health = ThrusterHealth(frames[0][0], 2, False, FaultKind.THRUST, "thrust: mismatch", frames[0][0],
                            frames[0][0])
    ident.observe(2, *frames[0])
    ident.start(health)
    for frame in frames[1:]:
        ident.observe(2, *frame)
    return ident


def test_a_weak_thruster_stays_weak_while_its_command_then_stays_steady():
    # Gain 0.34: the command steps from -9.9 N to -10.9 N (the ESC lag, 0.1 s, smooths it), then
    # stays there for 60 s (3000 frames at 50 Hz). Averaged per frame, that spread fell below the
    # excitation threshold after a few seconds and the thruster went back to "stuck" (case R00121:
    # after 23 s there, with its command steady at the lower bound).
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 60.0, 0.02)
    expected = -10.9 + np.exp(-t / 0.1)
    reported = 0.34 * expected + rng.normal(0.0, 0.01, t.size)
    ident = _identifier_with(list(zip(t, expected, reported, strict=True)))
    fault = ident.identify(2, float(t[-1]))
    assert fault is not None and fault.kind == ThrusterFaultKind.WEAK
    assert fault.gain == pytest.approx(0.34, abs=0.01)


def test_a_command_that_never_moved_is_still_no_excitation():
    # The same thruster with a steady command from the first frame on: stuck is the safe reading.
    t = np.arange(0.0, 20.0, 0.02)
    expected = np.full(t.size, -10.9)
    reported = 0.34 * expected + np.random.default_rng(2).normal(0.0, 0.01, t.size)
    fault = _identifier_with(list(zip(t, expected, reported, strict=True))).identify(2, 20.0)
    assert fault is not None and fault.kind == ThrusterFaultKind.STUCK
    assert fault.bias == pytest.approx(0.34 * -10.9, abs=0.02)


# --- the best ascent gives way to a closed-loop ascent --------------------------------------------


def test_the_fixed_best_ascent_becomes_closed_loop_when_the_stuck_thruster_turns_out_weak():
    # 4 dead, 2 "stuck" at -3.7 N (read while its command was steady): off, it sinks, the
    # survivors cannot hold: the fixed best ascent. Then 2 is re-identified weak 0.34 (case R00121).
    ex = in_playback(ident_wait=0.0)
    ex.report_identified([dead(4), stuck(2, -3.7)], 3.0)
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.SURFACE and isinstance(out.request, ThrustRequest)
    ex.drain_events()
    ex.report_identified([dead(4), weak(2, 0.34, 3.1)], 3.1)
    if not ex.hold_test().can_hold:
        pytest.fail("the test's premise: 2 weak with 4 dead can hold")
    out = ex.step(3.1, estimate(3.1))
    assert ex.mode == Mode.SURFACE and out.armed
    assert not isinstance(out.request, ThrustRequest), "still the fixed ascent made for a stuck 2"
    assert any("closed-loop ascent" in e.text for e in ex.drain_events())


def test_a_new_fault_during_the_fixed_ascent_makes_a_new_ascent():
    ex = in_playback(ident_wait=0.0)
    ex.report_identified([dead(4), dead(6), stuck(2, -10.0)], 3.0)
    first = ex.step(3.0, estimate(3.0)).request
    assert isinstance(first, ThrustRequest)
    ex.report_identified([dead(4), dead(6), stuck(2, -10.0), dead(3, 4.0)], 4.0)
    out = ex.step(4.0, estimate(4.0))
    assert ex.mode == Mode.SURFACE and isinstance(out.request, ThrustRequest)
    assert out.request.thrust[2] == 0.0 and not np.allclose(out.request.thrust, first.thrust)


# --- thrusters off: the decision is taken again ---------------------------------------------------


def _passive_failsafe():
    ex = in_playback(ident_wait=0.0)
    ex.report_identified([dead(4), dead(6), stuck(2, -0.5)], 3.0)  # 2.5 N up with thrusters off
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.ABORT and not out.armed
    ex.drain_events()
    return ex


def test_a_thruster_stuck_while_off_after_the_passive_failsafe_brings_the_best_ascent():
    ex = _passive_failsafe()
    # 2 is re-identified at -2.9 N: off, 0.1 N up is left (hours to the surface): best ascent.
    ex.report_identified([dead(4), dead(6), stuck(2, -2.9, 5.0)], 5.0)
    out = ex.step(5.0, estimate(5.0))
    assert ex.mode == Mode.SURFACE and out.armed and isinstance(out.request, ThrustRequest)
    assert "FS_PASSIVE_MIN_N" in ex.reason
    tcm = np.asarray(P.tcm)
    assert P.net_weight + float(tcm[2] @ out.request.thrust) < -1.5  # rises with more than buoyancy left


def test_the_passive_failsafe_stays_when_buoyancy_still_rises_enough():
    ex = _passive_failsafe()
    ex.report_identified([dead(4), dead(6), stuck(2, -0.5), dead(3, 5.0)], 5.0)  # horizontal: no change
    ex.step(5.0, estimate(5.0))
    assert ex.mode == Mode.ABORT
    assert any("still rising by buoyancy" in e.text for e in ex.drain_events())


def test_after_the_operators_abort_a_new_fault_is_only_reported():
    ex = in_playback()
    assert ex.command(OperatorCommand(3.0, CommandKind.ABORT)).accepted
    ex.drain_events()
    ex.report_identified([stuck(2, -10.0, 4.0)], 4.0)
    out = ex.step(4.0, estimate(4.0))
    assert ex.mode == Mode.ABORT and not out.armed
    texts = [e.text for e in ex.drain_events()]
    assert any("SINKS" in t for t in texts), texts


def test_passive_thresholds_follow_the_parameter():
    # With FS_PASSIVE_MIN_N = 0 the old rule: off whenever it rises at all.
    ex = in_playback(ident_wait=0.0)
    ex.tunables.set("FS_PASSIVE_MIN_N", 0.0)
    ex.report_identified([dead(4), dead(6), stuck(2, -2.9)], 3.0)
    ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.ABORT
    assert math.isclose(ex.tunables.get("FS_PASSIVE_MIN_N"), 0.0)


# --- in the loop: a thruster that sticks while the thrusters are off (case R00334) ----------------


def test_in_sitl_a_thruster_stuck_while_off_is_found_and_the_survivors_take_the_vehicle_up():
    from test_fault_identification import fly

    from sim_bridge.faults import Anchor, FaultEvent, FaultSpec

    # 7 stuck (horizontal) and 5 weak: the survivors cannot hold, off it rises (3 N): ABORT. Then 6
    # sticks at -2.9 N while off: 0.1 N up is left. Before, the health checks stopped at ABORT
    # (disarmed) and forgot every fault; the vehicle stayed at depth for the rest of the mission.
    faults = [FaultEvent(2.0, 7, FaultSpec.stuck(-8.7), Anchor.PLAYBACK),
              FaultEvent(2.0, 5, FaultSpec.weak(0.6), Anchor.PLAYBACK),
              FaultEvent(8.0, 6, FaultSpec.stuck(-2.9), Anchor.PLAYBACK)]
    fc, link, truth, _ = fly(40.0, faults, seed=4)
    events = "\n".join(link.events)
    assert "PLAYBACK -> ABORT" in events or "FAULT_HOLD -> ABORT" in events, events
    assert "ABORT -> SURFACE" in events, events
    assert fc.executor.mode in (Mode.SURFACE, Mode.DISARMED)
    assert {6, 7} <= set(fc.reporter.published)
    f6 = fc.reporter.published[6]
    assert f6.kind == ThrusterFaultKind.STUCK and f6.bias == pytest.approx(-2.9, abs=0.1)
    # It rises: over the last 10 s the depth falls faster than buoyancy alone would take it
    # (0.1 N up: 27 v + 898 v² = 0.1 gives 3.5 mm/s).
    x = truth.state[: truth.rows]
    t = truth.time[: truth.rows]
    late = t > t[-1] - 10.0
    rate = np.polyfit(t[late], x[late, 2], 1)[0]
    assert rate < -0.02 or x[-1, 2] < 0.3, (rate, x[-1, 2])


# --- a stuck reading under a steady command: wait for the excitation ------------------------------


def steady_stuck(i: int, thrust: float, t: float = 3.0) -> ThrusterFault:
    """Stuck as the identifier reads it when the command never moved: no slope fitted (σ NaN)."""
    return ThrusterFault(t, i, ThrusterFaultKind.STUCK, FaultEvidence.THRUST, 0.0, math.nan, thrust, 0.01,
                         thrust, thrust, t, t, f"stuck at {thrust} N (command steady)")


def test_cannot_hold_on_an_unexcited_stuck_reading_holds_and_goes_on_when_it_turns_out_weak():
    ex = in_playback()
    ex.report_identified([dead(4), steady_stuck(2, -3.7)], 3.0)
    out = ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.FAULT_HOLD and out.armed and not isinstance(out.request, ThrustRequest)
    assert any("FS_IDENT_S" in e.text for e in ex.drain_events())
    ex.report_identified([dead(4), weak(2, 0.34, 3.04)], 3.04)
    for t in (3.1, 3.6, 4.0):  # past the wait: the survivors can hold, nothing else happens
        ex.step(t, estimate(t))
    assert ex.mode == Mode.FAULT_HOLD and not ex.failsafe_reason


def test_an_unexcited_stuck_reading_that_stays_stuck_takes_the_failsafe_after_the_wait():
    ex = in_playback()
    ex.report_identified([dead(4), steady_stuck(2, -3.7)], 3.0)
    ex.step(3.0, estimate(3.0))
    ex.report_identified([dead(4), stuck(2, -3.7, 3.1)], 3.1)  # excited now, and still stuck
    ex.step(3.3, estimate(3.3))
    assert ex.mode == Mode.FAULT_HOLD
    ex.step(3.5, estimate(3.5))
    assert ex.mode == Mode.SURFACE and "FAILSAFE ascent" in ex.reason


@pytest.mark.parametrize("first", ["dead", "stuck"])
def test_a_dead_or_stuck_reading_just_made_waits_and_goes_on_when_it_turns_out_weak(first):
    """Excited or not, a weak thruster under a small command reads dead or stuck from its first
    frames (pool plan, 6 weak 0.19 read dead): the cannot-hold verdict waits FS_IDENT_S."""
    ex = in_playback()
    reading = dead(2) if first == "dead" else stuck(2, -3.7)
    ex.report_identified([dead(4, 2.0), reading], 3.0)  # 4 known for a second: 2 is the new one
    ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.FAULT_HOLD and any("FS_IDENT_S" in e.text for e in ex.drain_events())
    ex.report_identified([dead(4, 2.0), weak(2, 0.34, 3.1)], 3.1)
    for t in (3.2, 3.6, 4.0):
        ex.step(t, estimate(t))
    assert ex.mode == Mode.FAULT_HOLD and not ex.failsafe_reason


def test_a_dead_reading_that_stays_dead_takes_the_failsafe_after_the_wait():
    ex = in_playback()
    ex.report_identified([dead(4, 2.0), dead(2)], 3.0)
    ex.step(3.0, estimate(3.0))
    ex.step(3.3, estimate(3.3))
    assert ex.mode == Mode.FAULT_HOLD
    ex.step(3.6, estimate(3.6))
    assert ex.mode in (Mode.ABORT, Mode.SURFACE) and "cannot hold" in ex.failsafe_reason


def test_without_the_wait_an_unexcited_stuck_reading_surfaces_at_once():
    ex = in_playback()
    ex.tunables.set("FS_IDENT_S", 0.0)
    ex.report_identified([dead(4), steady_stuck(2, -3.7)], 3.0)
    ex.step(3.0, estimate(3.0))
    assert ex.mode == Mode.SURFACE
