"""Sensor input (CAN sensor frames -> SensorSample) and the thruster driver (commands, ESC status)."""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.driver import ThrusterDriver
from odin_fc.messages import ThrustCommand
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
    assert s.health.silent(10.0, 1.0) == ["SENSOR_DEPTH", "SENSOR_GYRO", "SENSOR_ACCEL", "SENSOR_ATTITUDE"]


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


def test_fault_needs_persistence_and_status_silence_is_a_fault():
    d = ThrusterDriver(Parameters())
    d.update(0.0, armed=True)
    for k in range(2):
        _feed(d, _status(3, 1.0, flags=int(EscFault.MISMATCH), counter=k), 0.1)
    assert 3 not in d.faults(0.1)
    _feed(d, _status(3, 1.0, flags=int(EscFault.MISMATCH | EscFault.DISARMED), counter=2), 0.1)
    assert "mismatch" in d.faults(0.1)[3]
    # State bits (disarmed, clamped) are not failures.
    _feed(d, _status(3, 1.0, flags=int(EscFault.CLAMPED | EscFault.DISARMED), counter=3), 0.1)
    assert 3 not in d.faults(0.1)
    # Thrusters that never answered are faulty once armed past the grace time.
    faults = d.faults(0.55)  # thruster 3 answered 0.45 s ago: within ESC_TIMEOUT_S
    assert set(faults) == {1, 2, 4, 5, 6, 7, 8} and "no ESC status" in faults[1]
