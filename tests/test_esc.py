"""The simulated ESC bank on its own: lag, limits, current law, timeout, arming, counters, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odin_fc.model import default_params
from odin_fc.protocol.can import EscFault, decode
from sim_bridge.esc import EscBank, EscConfig
from sim_bridge.faults import FaultInjector, FaultSpec

P = default_params()
PERIOD, SUB = 0.02, 4


def bank(**cfg) -> EscBank:
    return EscBank(P, EscConfig(**cfg), PERIOD, SUB)


def healthy():
    return FaultInjector().update(0.0)


def command_all(esc: EscBank, thrust, t: float, counter: int, arm: int = 1) -> None:
    for i in range(8):
        esc.command(i, float(thrust[i]), arm, counter, t)


def run(esc: EscBank, thrust, seconds: float, faults=None, t0: float = 0.0, arm: int = 1):
    faults = faults or healthy()
    ticks = round(seconds / PERIOD)
    for k in range(ticks):
        t = t0 + k * PERIOD
        command_all(esc, thrust, t, k, arm)
        esc.advance(t, faults)
    return t0 + ticks * PERIOD


def test_first_order_lag_reaches_63_percent_after_one_time_constant():
    esc = bank(time_constant=0.1)
    step = np.full(8, 2.0)
    run(esc, step, 0.1)
    np.testing.assert_allclose(esc.output, 2.0 * (1 - math.exp(-1.0)), rtol=1e-9)
    run(esc, step, 2.0, t0=0.1)
    np.testing.assert_allclose(esc.true_thrust, 2.0, atol=1e-6)


def test_setpoints_are_clamped_to_table_ii_and_flagged():
    esc = bank()
    run(esc, np.full(8, 100.0), 2.0)
    np.testing.assert_allclose(esc.output, P.thrust_max, atol=1e-6)
    assert all(f & EscFault.CLAMPED for f in esc.fault_flags())
    run(esc, np.full(8, -100.0), 3.0, t0=2.0)
    np.testing.assert_allclose(esc.output, P.thrust_min, atol=1e-5)


def test_current_follows_the_papers_law():
    esc = bank()
    thrust = np.array([-4.0, 3.0, -1.0, 0.0, 2.0, -2.0, 5.0, -10.0])
    run(esc, thrust, 3.0)
    np.testing.assert_allclose(esc.current, P.current(thrust), rtol=1e-6)
    assert esc.current[0] == pytest.approx(0.4433 * 4.0, rel=1e-6)
    assert esc.current[1] == pytest.approx(0.2561 * 3.0, rel=1e-6)


def test_command_timeout_ramps_to_zero():
    esc = bank(timeout=0.2)
    t = run(esc, np.full(8, 3.0), 1.0)
    faults = healthy()
    # No more commands: within the timeout the ESC holds, after it the output decays to zero.
    for k in range(10):
        esc.advance(t + k * PERIOD, faults)
    assert not any(esc.timed_out) and esc.output[0] == pytest.approx(3.0, rel=1e-3)
    for k in range(10, 100):
        esc.advance(t + k * PERIOD, faults)
    assert all(esc.timed_out)
    assert max(abs(v) for v in esc.output) < 1e-3
    assert all(f & EscFault.CMD_TIMEOUT for f in esc.fault_flags())


def test_arm_drop_goes_to_zero_at_once():
    esc = bank()
    t = run(esc, np.full(8, 3.0), 1.0)
    run(esc, np.full(8, 3.0), 1.0, t0=t, arm=0)
    assert max(abs(v) for v in esc.output) < 1e-3
    assert all(f & EscFault.DISARMED for f in esc.fault_flags())


def test_repeated_counter_is_stale_and_ignored():
    esc = bank()
    esc.command(0, 2.0, 1, 7, 0.0)
    esc.command(0, -5.0, 1, 7, 0.02)  # same counter: stale
    assert esc.setpoint[0] == 2.0 and esc.stale[0] and esc.stale_commands == 1
    assert esc.fault_flags()[0] & EscFault.STALE_COUNTER
    esc.command(0, -5.0, 1, 8, 0.04)
    assert esc.setpoint[0] == -5.0 and not esc.stale[0]


@pytest.mark.parametrize(
    ("spec", "true_thrust", "reported", "current", "mismatch"),
    [
        (FaultSpec.dead(), 0.0, 0.0, 0.0, True),
        (FaultSpec.stuck(-1.0), -1.0, -1.0, 0.4433, True),
        (FaultSpec.weak(0.5), 1.5, 1.5, 0.2561 * 1.5, True),
        (FaultSpec.phantom(0.8, 0.3), 0.8 * 3 + 0.3, 3.0, 0.2561 * 3.0, False),
        (FaultSpec.silent(), 3.0, 3.0, 0.2561 * 3.0, False),
    ],
    ids=["dead", "stuck", "weak", "phantom", "silent"],
)
def test_fault_effects_on_thrust_and_status(spec, true_thrust, reported, current, mismatch):
    esc = bank()
    inj = FaultInjector()
    inj.inject(4, spec)
    faults = inj.update(0.0)
    run(esc, np.full(8, 3.0), 3.0, faults=faults)
    i = 3
    assert esc.true_thrust[i] == pytest.approx(true_thrust, abs=1e-6)
    assert esc.mean_true_thrust[i] == pytest.approx(true_thrust, abs=1e-6)
    assert esc.reported_thrust[i] == pytest.approx(reported, abs=1e-6)
    assert esc.current[i] == pytest.approx(current, abs=1e-6)
    assert bool(esc.fault_flags()[i] & EscFault.MISMATCH) is mismatch
    # the other thrusters are untouched
    assert esc.true_thrust[0] == pytest.approx(3.0, abs=1e-6)
    frames = esc.status_frames(3.0, faults)
    names = [decode(f)[0] for f in frames]
    if spec.kind.value == "silent":
        assert "THRUSTER_STATUS_4" not in names and len(names) == 7
    else:
        assert names[i] == "THRUSTER_STATUS_4"
        sig = decode(frames[i])[1]
        assert sig["Thrust"] == pytest.approx(reported, abs=1e-3)
        assert sig["Current"] == pytest.approx(current, abs=2.5e-3)
        assert bool(sig["FaultFlags"] & EscFault.MISMATCH) is mismatch


def test_stuck_thruster_ignores_disarm():
    esc = bank()
    inj = FaultInjector()
    inj.inject(2, FaultSpec.stuck(4.0))
    run(esc, np.zeros(8), 1.0, faults=inj.update(0.0), arm=0)
    assert esc.true_thrust[1] == pytest.approx(4.0)
    assert esc.true_thrust[0] == 0.0


def test_status_frames_carry_rolling_counter_and_rpm_sign():
    esc = bank()
    thrust = np.array([-4.0, 3.0, 0, 0, 0, 0, 0, 0])
    run(esc, thrust, 3.0)
    a = [decode(f)[1] for f in esc.status_frames(0.0, healthy())]
    b = [decode(f)[1] for f in esc.status_frames(0.04, healthy())]
    assert b[0]["Counter"] == (a[0]["Counter"] + 1) % 256
    assert a[0]["Rpm"] < 0 < a[1]["Rpm"]
    assert abs(a[0]["Rpm"]) == pytest.approx(700 * 2.0, abs=2)


def test_bad_config_is_named():
    with pytest.raises(ValueError, match="timeout"):
        EscConfig(timeout=0)


def test_mean_current_over_a_sign_change_follows_the_law_substep_by_substep():
    esc = bank(time_constant=0.1)
    run(esc, np.full(8, 3.0), 2.0)  # settled at +3 N
    faults = healthy()
    start = np.array(esc.output)
    command_all(esc, np.full(8, -3.0), 2.0, 200)
    esc.advance(2.0, faults)
    mid = np.exp(-(PERIOD / SUB) * (np.arange(SUB) + 0.5) / 0.1)
    asked = -3.0 + (start[0] + 3.0) * mid  # crosses zero inside the period? not yet: check both cases
    expected = float(np.mean(P.current(asked)))
    assert esc.mean_current[0] == pytest.approx(expected, rel=1e-12)
    # Step until the lagged output crosses zero within a period, and check that period too.
    for k in range(1, 30):
        before = esc.output[0]
        command_all(esc, np.full(8, -3.0), 2.0 + k * PERIOD, 200 + k)
        esc.advance(2.0 + k * PERIOD, faults)
        asked = -3.0 + (before + 3.0) * mid
        assert esc.mean_current[0] == pytest.approx(float(np.mean(P.current(asked))), rel=1e-12)
        assert esc.mean_true_thrust[0] == pytest.approx(float(np.mean(asked)), rel=1e-12)
