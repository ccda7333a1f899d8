"""The EKF state estimator: the model's process step, fusion, angle wrapping, dead reckoning."""

from __future__ import annotations

import math

import numpy as np
import pytest

from odin_fc.estimator import StateEstimator, wrap_angle
from odin_fc.estimator.model_functions import EstimatorModel
from odin_fc.messages import SensorSample
from odin_fc.model import VehicleModel
from odin_fc.parameters import Parameters

MODEL = VehicleModel()
EM = EstimatorModel(MODEL)


def test_process_step_is_the_models_rk4_and_its_jacobian():
    rng = np.random.default_rng(3)
    x = rng.normal(0, 0.2, 12)
    g = rng.normal(0, 3, 8)
    x_next, f = EM.predict(x, g, 0.02)
    np.testing.assert_allclose(x_next, MODEL.rk4_step(x, g, 0.02), atol=1e-12)
    fd = np.zeros((12, 12))
    for i in range(12):
        e = np.zeros(12)
        e[i] = 1e-6
        fd[:, i] = (MODEL.rk4_step(x + e, g, 0.02) - MODEL.rk4_step(x - e, g, 0.02)) / 2e-6
    np.testing.assert_allclose(f, fd, atol=2e-3)  # second-order expansion of exp(A h)


def test_accelerometer_model_reads_minus_g_at_rest():
    f, jac = EM.accel(np.zeros(12), np.zeros(8))
    # ODIN is 3 N buoyant: at rest it accelerates upwards (−z) by 3 / 196.55 m/s².
    np.testing.assert_allclose(f, [0, 0, -9.8 - 3.0 / 196.55], atol=1e-9)
    assert jac.shape == (3, 12)


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle(np.array([math.pi + 0.1, -math.pi - 0.1, 0.3])),
                               [-math.pi + 0.1, math.pi - 0.1, 0.3])


def _run(x0, thrust_of_t, seconds, sensors, seed=0, thrust_for_filter=None):
    """Truth by the model, noisy sensors, filter; returns (truth, estimates)."""
    rng = np.random.default_rng(seed)
    est = StateEstimator(Parameters(), MODEL)
    x = np.array(x0, dtype=float)
    truths, estimates = [], []
    for k in range(round(seconds / 0.02)):
        t = k * 0.02
        g = thrust_of_t(t)
        acc, _ = EM.accel(x, g)
        kw = {}
        if "depth" in sensors and k % 2 == 0:  # 25 Hz
            kw["depth"] = x[2] + rng.normal(0, 0.01)
        if "attitude" in sensors:
            kw["attitude"] = wrap_angle(x[3:6] + rng.normal(0, 0.005, 3))
        if "gyro" in sensors:
            kw["gyro"] = x[9:12] + rng.normal(0, 0.005, 3)
        if "accel" in sensors:
            kw["accel"] = acc + rng.normal(0, 0.05, 3)
        e = est.step(SensorSample(t, **kw))
        est.set_thrust(thrust_for_filter(t) if thrust_for_filter else g)
        if e is not None:
            truths.append(x.copy())
            estimates.append(e)
        x = MODEL.rk4_step(x, g, 0.02)
    return np.array(truths), estimates


def _yaw_turn(t):
    g = np.array([0.8, -0.75, -0.8, -0.75, 0.8, -0.75, -0.8, -0.75])  # yaw torque, heave hold
    return g * (1.0 if t < 8 else 0.0)


def test_tracks_depth_attitude_and_rates_through_the_yaw_wrap():
    x0 = np.zeros(12)
    x0[2], x0[5] = 1.5, 3.0  # near +pi: the turn crosses the ±pi seam
    truth, est = _run(x0, _yaw_turn, 20.0, {"depth", "attitude", "gyro", "accel"})
    assert truth[:, 5].max() > math.pi + 0.3  # crossed the seam (the sensor reads wrapped angles)
    x_hat = np.array([e.state for e in est])
    last = slice(-250, None)
    assert np.max(np.abs(x_hat[last, 2] - truth[last, 2])) < 0.01
    yaw_err = wrap_angle(x_hat[:, 5] - truth[:, 5])
    assert np.max(np.abs(yaw_err[50:])) < math.radians(1.0)
    assert np.max(np.abs(x_hat[last, 3:5] - truth[last, 3:5])) < math.radians(0.5)
    rate_rms = np.sqrt(np.mean((x_hat[last, 9:12] - truth[last, 9:12]) ** 2))
    assert rate_rms < 0.004  # below the gyro's own 0.005 rad/s noise
    assert np.all(np.abs(x_hat[:, 5]) <= math.pi)  # the state itself stays wrapped
    assert all(e.horizontal_dead_reckoned for e in est)


def test_horizontal_position_is_dead_reckoned_and_its_sigma_grows():
    def surge(t):
        return np.array([-2.0, -0.75, 2.0, -0.75, 2.0, -0.75, -2.0, -0.75])
    x0 = np.zeros(12)
    x0[2] = 1.5
    truth, est = _run(x0, surge, 10.0, {"depth", "attitude", "gyro", "accel"})
    sig_x = [e.sigma[0] for e in est]
    assert sig_x[-1] > 5 * sig_x[0]  # no sensor: uncertainty grows
    assert truth[-1, 0] > 0.5  # it really moved
    # With the right thrust in the process model, the dead-reckoned x follows the truth.
    assert abs(est[-1].state[0] - truth[-1, 0]) < 0.1 * truth[-1, 0]


def test_waits_for_depth_and_attitude_before_estimating():
    est = StateEstimator(Parameters(), MODEL)
    assert est.step(SensorSample(0.0, gyro=np.zeros(3))) is None
    e = est.step(SensorSample(0.02, depth=1.0, attitude=np.array([0.0, 0.0, 0.5])))
    assert e is not None and e.state[2] == pytest.approx(1.0) and e.state[5] == pytest.approx(0.5)


def test_accelerometer_can_be_switched_off():
    params = Parameters()
    params.set("EKF_USE_ACCEL", 0)
    est = StateEstimator(params, MODEL)
    est.step(SensorSample(0.0, depth=1.0, attitude=np.zeros(3)))
    updates = est.updates
    # A wrong accelerometer reading (a surge of 0.2 m/s², 4 sigma: inside the innovation gate) is
    # ignored when the accelerometer is off, and moves the surge speed when it is on.
    wrong = np.array([0.2, 0.0, -9.8])
    e = est.step(SensorSample(0.02, accel=wrong))
    assert e is not None and abs(e.state[6]) < 1e-4
    assert est.updates == updates  # predicted only
    params.set("EKF_USE_ACCEL", 1)
    e = est.step(SensorSample(0.04, accel=wrong))
    assert e is not None and abs(e.state[6]) > 5e-4 and est.updates == updates + 1
    assert est.gate_rejections["accel"] == 0


def test_a_diverged_filter_resets_from_the_readings_instead_of_flying_on_nan():
    est = StateEstimator(Parameters(), MODEL)
    est.step(SensorSample(0.0, depth=1.0, attitude=np.zeros(3)))
    est.set_thrust(np.full(8, np.nan))  # a broken thrust input poisons the prediction
    e = est.step(SensorSample(0.02, depth=1.2, attitude=np.array([0.0, 0.0, 0.3])))
    assert est.resets == 1 and est.initialized
    assert e is not None and np.all(np.isfinite(e.state)) and np.all(np.isfinite(e.sigma))
    assert e.state[2] == pytest.approx(1.2) and e.state[5] == pytest.approx(0.3)  # the latest readings
    events = est.drain_events()
    assert len(events) == 1 and "non-finite" in events[0].text
    est.set_thrust(np.zeros(8))
    e = est.step(SensorSample(0.04, depth=1.2, attitude=np.array([0.0, 0.0, 0.3])))
    assert e is not None and e.state[2] == pytest.approx(1.2, abs=0.01) and est.resets == 1


def test_the_surface_is_a_floor_for_the_estimate():
    """Floating at rest with no thrust: the model alone would climb; the estimate stays at z = 0."""
    est = StateEstimator(Parameters(), MODEL)
    rng = np.random.default_rng(5)
    e = None
    for k in range(500):
        e = est.step(SensorSample(k * 0.02, depth=rng.normal(0, 0.002), attitude=np.zeros(3),
                                  gyro=np.zeros(3), accel=np.array([0.0, 0.0, -9.8])))
    assert e is not None
    # Without the floor the same run ends at z = -2 mm climbing at 8 mm/s.
    assert e.state[2] >= 0.0 and abs(e.state[8]) < 4e-3


def test_no_estimate_while_depth_or_attitude_is_silent():
    est = StateEstimator(Parameters(), MODEL)
    assert est.step(SensorSample(0.0, depth=1.0, attitude=np.zeros(3))) is not None
    t = 0.0
    for _ in range(20):  # 0.4 s of gyro only: still within SENSOR_TIMEOUT_S
        t += 0.02
        assert est.step(SensorSample(t, gyro=np.zeros(3))) is not None
    for _ in range(10):
        t += 0.02
        e = est.step(SensorSample(t, gyro=np.zeros(3), attitude=np.zeros(3)))  # depth still silent
    assert e is None
    assert est.step(SensorSample(t + 0.02, depth=1.0, attitude=np.zeros(3))) is not None  # back
