"""Fault injection end to end: each fault shows in the ESC status frames on the bus and in the truth."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_sim_fcstub import hold, run_with_stub

from odin_fc.protocol.can import EscFault
from sim_bridge.faults import FAULT_CODES, FaultError, FaultInjector, FaultKind, FaultSpec, parse_fault

THRUST = np.array([1.0, -2.0, 1.0, -2.0, 1.0, -2.0, 1.0, -2.0])
T_FAULT = 1.0


def _run(spec: FaultSpec, thruster: int = 6, duration: float = 2.0):
    inj = FaultInjector()
    inj.schedule(T_FAULT, thruster, spec)
    result, fc = run_with_stub(hold(THRUST), duration=duration, faults=inj)
    return result, fc, result.truth.arrays()


def _status_before_after(fc, thruster):
    frames = fc.status(thruster)
    before = [s for t, s in frames if 0.6 < t < T_FAULT]
    after = [s for t, s in frames if t > T_FAULT + 0.5]
    return before, after


@pytest.mark.parametrize(
    ("spec", "truth_thrust", "status_thrust", "flag"),
    [
        (FaultSpec.dead(), 0.0, 0.0, True),
        (FaultSpec.stuck(3.0), 3.0, 3.0, True),
        (FaultSpec.weak(0.25), -0.5, -0.5, True),
        (FaultSpec.phantom(1.5, 0.4), -2.6, -2.0, False),
    ],
    ids=["dead", "stuck", "weak", "phantom"],
)
def test_fault_shows_in_status_frames_and_truth(spec, truth_thrust, status_thrust, flag):
    result, fc, truth = _run(spec)
    i = 5  # thruster 6
    t = truth["time"]
    before, after = (t > 0.6) & (t <= T_FAULT), t > T_FAULT + 0.5
    # Truth: healthy before, faulty after; fault code recorded.
    np.testing.assert_allclose(truth["thrust"][before, i], -2.0, atol=0.05)
    np.testing.assert_allclose(truth["thrust"][after, i], truth_thrust, atol=0.01)
    assert set(truth["fault"][after, i]) == {FAULT_CODES[spec.kind]}
    assert set(truth["fault"][before, i]) == {0}
    # Other thrusters unaffected.
    np.testing.assert_allclose(truth["thrust"][after, 4], 1.0, atol=0.01)
    # Current in the truth follows the law of what the motor really does.
    expected_current = result.truth.current[after, i]
    if spec.kind is FaultKind.PHANTOM:
        np.testing.assert_allclose(expected_current, 0.4433 * 2.0, atol=0.01)
    else:
        law = 0.4433 * -truth_thrust if truth_thrust <= 0 else 0.2561 * truth_thrust
        np.testing.assert_allclose(expected_current, law, atol=0.01)
    # Status frames on the bus.
    s_before, s_after = _status_before_after(fc, 6)
    assert s_before and s_after
    assert all(abs(s["Thrust"] + 2.0) < 0.05 and not s["FaultFlags"] & EscFault.MISMATCH for s in s_before)
    assert all(abs(s["Thrust"] - status_thrust) < 0.01 for s in s_after)
    assert all(bool(s["FaultFlags"] & EscFault.MISMATCH) is flag for s in s_after)
    assert result.summary["faults"] == [f"6:{spec.describe()}@{T_FAULT:g}"]


def test_silent_esc_stops_sending_status_but_keeps_working():
    _, fc, truth = _run(FaultSpec.silent())
    frames = fc.status(6)
    assert any(t < T_FAULT for t, _ in frames)
    assert not any(t > T_FAULT for t, _ in frames)
    assert any(t > T_FAULT for t, _ in fc.status(5))  # the others still talk
    after = truth["time"] > T_FAULT
    np.testing.assert_allclose(truth["thrust"][after, 5], -2.0, atol=0.01)
    assert set(truth["fault"][after, 5]) == {FAULT_CODES[FaultKind.SILENT]}


def test_fault_can_be_cleared():
    inj = FaultInjector()
    inj.schedule(0.5, 3, FaultSpec.dead())
    inj.schedule(1.0, 3, None)
    result, fc = run_with_stub(hold(THRUST), duration=2.0, faults=inj)
    truth = result.truth.arrays()
    t = truth["time"]
    dead = (t > 0.55) & (t <= 1.0)
    healed = t > 1.7
    np.testing.assert_allclose(truth["thrust"][dead, 2], 0.0)
    np.testing.assert_allclose(truth["thrust"][healed, 2], 1.0, atol=0.01)
    assert [s for tt, s in fc.status(3) if tt > 1.7][-1]["FaultFlags"] & EscFault.MISMATCH == 0
    assert result.summary["faults"] == ["3:dead@0.5", "3:clear@1"]


def test_inject_during_a_run_from_another_thread():
    inj = FaultInjector()
    fired = threading.Event()

    def script(t):
        if t >= 0.5 and not fired.is_set():
            fired.set()
            inj.inject(8, FaultSpec.dead())  # as a MAVLink handler would, mid-run
        return THRUST, True

    result, _ = run_with_stub(script, duration=1.5, faults=inj)
    truth = result.truth.arrays()
    late = truth["time"] > 0.6
    np.testing.assert_allclose(truth["thrust"][late, 7], 0.0)
    assert inj.active(8) == FaultSpec.dead()


def test_parse_fault_syntax():
    assert parse_fault("6:dead@12").describe() == "6:dead@12"
    e = parse_fault("3:stuck=2.5@10")
    assert e.thruster == 3 and e.spec == FaultSpec.stuck(2.5) and e.time == 10
    assert parse_fault("2:weak=0.5").time == 0.0
    assert parse_fault("4:phantom=0.8,0.3@1").spec == FaultSpec.phantom(0.8, 0.3)
    assert parse_fault("5:silent@20").spec.kind is FaultKind.SILENT
    assert parse_fault("6:clear@30").spec is None


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("dead@3", "THRUSTER:KIND"),
        ("9:dead", r"1\.\.8"),
        ("x:dead", "thruster"),
        ("1:broken", "unknown kind"),
        ("1:stuck", "takes 1 argument"),
        ("1:weak=1.5", "gain must be in"),
        ("1:dead@soon", "seconds"),
        ("1:stuck=a", "numbers"),
        ("1:dead@-1", ">= 0"),
    ],
)
def test_parse_fault_errors_are_named(text, words):
    with pytest.raises(FaultError, match=words):
        parse_fault(text)


def test_injector_rejects_bad_thruster():
    inj = FaultInjector()
    with pytest.raises(FaultError, match=r"1\.\.8"):
        inj.inject(0, FaultSpec.dead())
    with pytest.raises(FaultError, match="FaultSpec"):
        inj.inject(1, "dead")  # type: ignore[arg-type]
