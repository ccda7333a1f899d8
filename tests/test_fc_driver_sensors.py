"""Sensor input (CAN sensor frames -> SensorSample) and the thruster driver (commands, ESC status)."""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.driver import ThrusterDriver
from odin_fc.health import HealthMonitor
from odin_fc.messages import SENSOR_NAMES, SensorFault, ThrustCommand, ThrusterStatus
from odin_fc.model import default_params
from odin_fc.parameters import Parameters
from odin_fc.protocol.can.codec import EscFault, decode, encode, thruster_status_name
from odin_fc.sensors import SensorInput

P = default_params()


def _decode(msg):
    decoded = decode(msg)
    assert decoded is not None
    return decoded


def _feed(target, msg, now):
    name, signals = _decode(msg)
    return target.handle(name, signals, now)


def _vec(value):
    assert value is not None
    return np.asarray(value)


def test_sensor_frames_become_one_sample_per_tick():
    s = SensorInput()
    depth = 1.234
    _feed(s, encode("SENSOR_DEPTH", Pressure=P.pressure_at_depth(depth), Temperature=20.0, Counter=1), 0.0)
    _feed(s, encode("SENSOR_GYRO", P=0.01, Q=0.02, R=-0.03, Counter=1), 0.0)
    _feed(s, encode("SENSOR_GYRO", P=0.03, Q=0.00, R=-0.01, Counter=2), 0.0)
    _feed(s, encode("SENSOR_ACCEL", Ax=0.1, Ay=0.0, Az=-9.8, Counter=1), 0.0)
    _feed(s, encode("SENSOR_ATTITUDE", Roll=0.01, Pitch=-0.02, Yaw=3.1, Counter=1), 0.0)
    sample = s.sample(0.02)
    assert sample.time == 0.02
    assert sample.depth == pytest.approx(depth, abs=1e-4)  # 0.1 Pa resolution
    np.testing.assert_allclose(_vec(sample.gyro), [0.02, 0.01, -0.02], atol=1e-4)  # mean of the two
    np.testing.assert_allclose(_vec(sample.accel), [0.1, 0.0, -9.8], atol=1e-3)
    np.testing.assert_allclose(_vec(sample.attitude), [0.01, -0.02, 3.1], atol=1e-4)
    # Nothing new: the next sample is empty, the last-known one still has everything.
    empty = s.sample(0.04)
    assert empty.depth is None and empty.gyro is None and empty.attitude is None
    assert s.last_known is not None and s.last_known.depth == pytest.approx(depth, abs=1e-4)


def test_repeated_counter_is_dropped_and_other_frames_ignored():
    s = SensorInput()
    assert _feed(s, encode("SENSOR_GYRO", P=0.1, Q=0, R=0, Counter=7), 0.0)
    assert not _feed(s, encode("SENSOR_GYRO", P=0.5, Q=0, R=0, Counter=7), 0.0)
    assert s.health.duplicates["SENSOR_GYRO"] == 1
    assert not _feed(s, encode("SITL_SYNC", Tick=1, PeriodUs=20000), 0.0)
    np.testing.assert_allclose(_vec(s.sample(0.0).gyro), [0.1, 0, 0], atol=1e-4)
    # Nothing more for 10 s: every channel is silent (SYS_STATUS reports it unhealthy).
    later = s.sample(10.0).health
    assert [h.sensor for h in later] == list(SENSOR_NAMES)
    assert all(not h.healthy and h.fault is SensorFault.SILENT for h in later)


def test_command_frames_carry_setpoint_arm_and_rolling_counter():
    d = ThrusterDriver(Parameters())
    thrust = np.array([1.0, -2.5, 0.0, 3.25, -4.0, 0.5, -0.001, 2.0])
    frames = []
    for _ in range(300):
        frames = d.frames(ThrustCommand(0.0, thrust, armed=True))
    assert len(frames) == 8
    for i, f in enumerate(frames):
        name, sig = _decode(f)
        assert name == f"THRUSTER_CMD_{i + 1}"
        assert sig["Setpoint"] == pytest.approx(thrust[i], abs=1e-3)
        assert sig["Arm"] == 1
        assert sig["Counter"] == 299 % 256  # wrapped
        assert not f.is_extended_id
    disarmed = d.frames(ThrustCommand(0.0, thrust, armed=False))
    assert all(_decode(f)[1]["Arm"] == 0 and _decode(f)[1]["Setpoint"] == 0 for f in disarmed)


def _status(i, current, flags=0, counter=0):
    return encode(thruster_status_name(i), Thrust=1.0, Rpm=700, Current=current, Temperature=25.0,
                  FaultFlags=flags, Counter=counter)


def test_charge_is_integrated_from_esc_currents_while_armed():
    d = ThrusterDriver(Parameters())
    for k in range(101):  # 2 s at 50 Hz, every ESC drawing 0.5 A
        now = k * 0.02
        for i in range(1, 9):
            _feed(d, _status(i, 0.5, counter=k), now)
        d.update(now, armed=True)
    assert d.total_current() == pytest.approx(4.0)
    assert d.consumed_charge == pytest.approx(8.0, rel=1e-6)  # 4 A x 2 s
    assert d.status[3] is not None and d.status[3].thruster == 4
    d.update(2.02, armed=False)
    d.update(3.00, armed=True)  # re-arming starts a new count
    assert d.consumed_charge == 0.0


def test_esc_fault_bits_need_persistence_and_state_bits_are_not_failures():
    """The health stage (which replaced the driver's own watchdog) on the ESCs' fault bits."""
    params = Parameters()
    n = int(params.get("HLTH_FLAG_N"))
    start = params.get("HLTH_GRACE_S") + 0.02  # checks run once the grace after arming is over
    mon = HealthMonitor(params, P)

    def tick(k: int, flags: int) -> dict[int, str]:
        t = start + k * 0.02
        mon.observe_command(ThrustCommand(t, np.zeros(8), True))
        for i in range(1, 9):  # all at 0 N / 0 A as commanded: only the flags can be wrong
            mon.observe_status(ThrusterStatus(t, i, 0.0, 0.0, 0.0, 20.0, flags if i == 3 else 0, k & 0xFF))
        mon.update(t, True)
        return mon.faults()

    mon.update(0.0, True)  # armed at t = 0
    for k in range(3):  # state bits (disarmed, clamped) are not failures, however long
        assert tick(k, int(EscFault.CLAMPED | EscFault.DISARMED)) == {}
    for k in range(3, 3 + n - 1):
        assert tick(k, int(EscFault.MISMATCH)) == {}  # not yet persistent
    faults = tick(3 + n - 1, int(EscFault.MISMATCH | EscFault.DISARMED))
    assert list(faults) == [3] and "mismatch" in faults[3] and "disarmed" not in faults[3]
