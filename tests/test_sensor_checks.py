"""Sensor plausibility checks (odin_fc.sensors.checks) and what the sensor stage does with a refusal."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odin_fc.messages import SensorFault
from odin_fc.model import VehicleModel, default_params
from odin_fc.parameters import Parameters
from odin_fc.sensors import SensorInput
from odin_fc.sensors.checks import Limits, check_accel, check_attitude, check_depth, check_gyro

P = default_params()
LIM = Limits.from_params(Parameters())


@pytest.mark.parametrize(("check", "good", "too_big"), [
    (check_gyro, (0.1, -0.2, 0.3), (0.1, 3.2, 0.0)),
    (check_accel, (0.1, 0.2, -9.8), (0.0, 0.0, -25.0)),
    (check_attitude, (0.1, -0.2, 3.1), (0.1, 1.7, 0.0)),  # pitch beyond pi/2
])
def test_three_axis_checks_refuse_non_finite_and_out_of_range(check, good, too_big):
    assert check(good, None, 0.0, LIM) is None
    assert check(good, good, 0.01, LIM) is None
    for bad in (math.nan, math.inf, -math.inf):
        r = check((good[0], bad, good[2]), None, 0.0, LIM)
        assert r is not None and r.fault is SensorFault.NON_FINITE
    r = check(too_big, None, 0.0, LIM)
    assert r is not None and r.fault is SensorFault.RANGE and ("outside" in r.reason or "beyond" in r.reason)


def test_depth_check_range_temperature_and_rate():
    assert check_depth(1.5, 18.0, None, 0.0, LIM) is None
    assert check_depth(-0.4, 18.0, (-0.3,), 0.1, LIM) is None  # just out of the water (weather, waves)
    assert check_depth(P.depth_from_pressure(4.2e8), 18.0, None, 0.0, LIM).fault is SensorFault.RANGE
    assert check_depth(1.5, 250.0, None, 0.0, LIM).fault is SensorFault.RANGE  # no such water
    assert check_depth(math.nan, 18.0, None, 0.0, LIM).fault is SensorFault.NON_FINITE
    # 1 m in one tick is 50 m/s: refused; the same step 1 s later is a plausible 1 m/s.
    r = check_depth(2.5, 18.0, (1.5,), 0.02, LIM)
    assert r is not None and r.fault is SensorFault.RATE
    assert check_depth(2.5, 18.0, (1.5,), 1.0, LIM) is None


def test_rate_checks_allow_noise_and_wrap_angles():
    # Two readings of one tick (dt 0) differ by noise only: allowed (SNS_NOISE_K sigma of EKF_R_GYRO).
    assert check_gyro((0.02, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, LIM) is None
    r = check_gyro((1.5, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, LIM)
    assert r is not None and r.fault is SensorFault.RATE
    # Yaw from +3.13 to -3.13 rad is a 0.025 rad turn across the seam, not a 6.26 rad jump.
    assert check_attitude((0.0, 0.0, -3.13), (0.0, 0.0, 3.13), 0.02, LIM) is None
    assert check_attitude((0.0, 0.0, 0.0), (0.0, 0.0, 3.0), 0.02, LIM).fault is SensorFault.RATE


def test_default_limits_leave_room_for_the_vehicles_own_extremes():
    """The model at full thrust (yaw, then heave) stays well inside the rate and range limits."""
    model = VehicleModel(P)
    lo, hi = np.asarray(P.thrust_min), np.asarray(P.thrust_max)
    yaw = np.where(np.array([1, 0, -1, 0, 1, 0, -1, 0]) > 0, hi, np.where([1, 0, -1, 0, 1, 0, -1, 0], lo, 0))
    t, x = model.simulate(np.zeros(12), lambda _t: yaw, 20.0, 0.01)
    r_max = np.max(np.abs(x[:, 11]))
    r_dot = np.max(np.abs(np.diff(x[:, 11]) / np.diff(t)))
    assert 0.3 < r_max < 0.5 * LIM.gyro_max and r_dot < 0.5 * LIM.gyro_rate
    down = np.where(np.arange(8) % 2 == 1, lo, 0.0)  # vertical thrusters push down (z +) at their limit
    t, x = model.simulate(np.zeros(12), lambda _t: down, 30.0, 0.01)
    w_max = np.max(np.abs(x[:, 8]))
    assert 0.1 < w_max < 0.5 * LIM.depth_rate


def _depth_frame(depth: float, k: int, temperature: float = 18.0) -> dict[str, float]:
    return {"Pressure": P.pressure_at_depth(depth), "Temperature": temperature, "Counter": k}


def test_a_refused_reading_is_dropped_counted_and_reported_until_the_hold_time_passes():
    params = Parameters()
    sensors = SensorInput(P, params)
    t = 0.0
    sensors.handle("SENSOR_DEPTH", _depth_frame(1.0, 0), t)
    assert sensors.sample(t).depth == pytest.approx(1.0)
    assert sensors.drain_events()[0].text.startswith("sensor attitude unhealthy: silent")  # never heard
    t = 0.04
    assert sensors.handle("SENSOR_DEPTH", {**_depth_frame(1.0, 1), "Pressure": 4.0e8}, t)
    s = sensors.sample(t)
    assert s.depth is None and s.pressure is None  # the bad reading does not reach the estimator
    depth = next(h for h in s.health if h.sensor == "depth")
    assert not depth.healthy and depth.fault is SensorFault.RANGE and depth.rejected == 1
    assert "outside [-0.5, 50] m" in depth.reason
    events = [e.text for e in sensors.drain_events()]
    assert events == [f"sensor depth unhealthy: out-of-range: {depth.reason} (1 readings refused so far)"]
    assert sensors.health.rejected_by_kind == {"out-of-range": 1}
    # Good readings again: still unhealthy for SNS_UNHEALTHY_S (1 s) after the refusal, then healthy.
    for k in range(2, 40):
        t = 0.04 * k
        sensors.handle("SENSOR_DEPTH", _depth_frame(1.0, k), t)
        s = sensors.sample(t)
        depth = next(h for h in s.health if h.sensor == "depth")
        assert s.depth is not None
        assert depth.healthy == (t - 0.04 > 1.0 + 1e-9), t
    events = [e.text for e in sensors.drain_events()]
    assert "sensor depth healthy again (1 readings refused so far)" in events


def test_limits_are_parameters_applied_from_the_next_tick():
    params = Parameters()
    sensors = SensorInput(P, params)
    sensors.handle("SENSOR_DEPTH", _depth_frame(3.0, 0), 0.0)
    assert sensors.sample(0.0).depth == pytest.approx(3.0)
    params.set("SNS_DEPTH_MAX", 2.0)  # a pool 2 m deep
    sensors.handle("SENSOR_DEPTH", _depth_frame(3.0, 1), 0.02)  # still the old limit this tick
    assert sensors.sample(0.02).depth == pytest.approx(3.0)
    sensors.handle("SENSOR_DEPTH", _depth_frame(3.0, 2), 0.04)
    assert sensors.sample(0.04).depth is None and sensors.rejected["depth"] == 1


def test_a_bad_reading_that_slipped_through_cannot_lock_the_channel_out():
    """Rate checks compare with the last accepted reading: a true jump is accepted once enough time passed."""
    sensors = SensorInput(P, Parameters())
    sensors.handle("SENSOR_GYRO", {"P": 0.0, "Q": 0.0, "R": 0.0, "Counter": 0}, 0.0)
    sensors.sample(0.0)
    accepted = []
    for k in range(1, 10):
        t = 0.02 * k
        sensors.handle("SENSOR_GYRO", {"P": 1.0, "Q": 0.0, "R": 0.0, "Counter": k}, t)
        accepted.append(sensors.sample(t).gyro is not None)
    # 1 rad/s step: refused while 20 rad/s² x dt + noise < 1 rad/s, i.e. for the first ~50 ms.
    assert accepted[0] is False and accepted[-1] is True
    assert accepted.index(True) in (2, 3)


def test_an_intermittent_channel_is_announced_at_most_every_event_interval():
    from odin_fc.sensors.input import EVENT_INTERVAL

    sensors = SensorInput(P, Parameters())
    warnings = []
    for k, t in enumerate(np.arange(0.0, 25.0, 0.04), start=1):
        bad = any(abs(t - b) < 0.02 for b in (1.0, 4.0, 7.0, 14.0))  # four short episodes
        frame = {**_depth_frame(1.0, k), "Pressure": 4.0e8} if bad else _depth_frame(1.0, k)
        sensors.handle("SENSOR_DEPTH", frame, float(t))
        sensors.sample(float(t))
        warnings += [(round(float(t), 2), e.text) for e in sensors.drain_events() if "depth" in e.text]
    assert EVENT_INTERVAL == 10.0
    unhealthy = [(t, w) for t, w in warnings if "unhealthy" in w]
    assert [t for t, _ in unhealthy] == [1.0, 14.0]  # 4 s and 7 s are within 10 s of the warning at 1 s
    assert "(4 readings refused so far, 2 episodes since the last report)" in unhealthy[1][1]
    recovered = [t for t, w in warnings if "healthy again" in w]
    assert len(recovered) == 2 and recovered[0] > 2.0 and recovered[1] > 15.0  # announced episodes only
