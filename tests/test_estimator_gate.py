"""The estimator's innovation gate and its resets: the filter stays finite whatever it is fed."""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.estimator import StateEstimator
from odin_fc.messages import SensorFault, SensorSample
from odin_fc.model import VehicleModel
from odin_fc.parameters import Parameters

MODEL = VehicleModel()
ATT = np.zeros(3)


def _settled(params: Parameters | None = None, depth: float = 1.0, seconds: float = 2.0):
    """An estimator that has seen ``seconds`` of a still vehicle at ``depth``; returns (est, t)."""
    est = StateEstimator(params or Parameters(), MODEL)
    est.set_thrust(np.array([0, -0.75, 0, -0.75, 0, -0.75, 0, -0.75]))  # hold: cancels the buoyancy
    t = 0.0
    for _ in range(round(seconds / 0.02)):
        est.step(SensorSample(t, depth=depth, attitude=ATT, gyro=np.zeros(3)))
        t += 0.02
    return est, t


def test_an_outlier_is_refused_by_the_gate_and_reported():
    est, t = _settled()
    e = est.step(SensorSample(t, depth=1.5, attitude=ATT, gyro=np.zeros(3)))  # 0.5 m off: d² ≫ 25
    assert est.gate_rejections == {"depth": 1, "attitude": 0, "gyro": 0, "accel": 0}
    assert e is not None and e.state[2] == pytest.approx(1.0, abs=2e-3)  # not pulled towards 1.5
    (gated,) = e.gated
    assert gated.sensor == "depth" and gated.fault is SensorFault.INNOVATION and not gated.healthy
    assert "> EKF_GATE_CHI1 25" in gated.reason
    # The other channels of the same tick were fused (an update happened).
    assert est.updates == round(2.0 / 0.02)


def test_the_gate_threshold_is_the_parameter():
    params = Parameters()
    params.set("EKF_GATE_CHI1", 1e4)  # a gate so wide the same outlier passes
    est, t = _settled(params)
    e = est.step(SensorSample(t, depth=1.5, attitude=ATT, gyro=np.zeros(3)))
    assert est.gate_rejections["depth"] == 0 and e is not None and e.state[2] > 1.02  # fused


def test_three_axis_blocks_are_gated_on_their_mahalanobis_distance():
    est, t = _settled()
    e = est.step(SensorSample(t, depth=1.0, attitude=np.array([0.0, 0.0, 0.4]), gyro=np.zeros(3)))
    assert est.gate_rejections["attitude"] == 1 and abs(e.state[5]) < 0.01
    e = est.step(SensorSample(t + 0.02, depth=1.0, attitude=ATT, gyro=np.array([0.0, 0.5, 0.0])))
    assert est.gate_rejections["gyro"] == 1 and abs(e.state[10]) < 0.01


def test_a_channel_refused_for_too_long_resets_the_filter_from_the_readings():
    """The depth sensor says 1.6 m from now on (a real step, or a filter gone wrong): after
    EKF_GATE_RST_S of refusals the filter is reset to the readings, with an event."""
    est, t = _settled()
    est.drain_events()
    resets_at = None
    for _ in range(150):  # 3 s
        e = est.step(SensorSample(t, depth=1.6, attitude=ATT, gyro=np.zeros(3)))
        if est.resets and resets_at is None:
            resets_at = t
        t += 0.02
    assert resets_at is not None and 1.95 <= resets_at - 2.0 <= 2.05  # 2 s after the last accepted one
    assert est.resets == 1 and e is not None and e.state[2] == pytest.approx(1.6, abs=0.01)
    (event,) = est.drain_events()
    assert "depth refused by the innovation gate for 2.0" in event.text and event.severity == 4


def test_an_absurd_state_is_reset_with_the_reason():
    est, t = _settled()
    est.ekf.x[7] = 5.0  # 5 m/s of sway: ODIN does 0.4 m/s flat out
    assert "beyond EKF_MAX_VEL 3 m/s" in est._sanity()
    est.ekf.x[6] = 12.0  # so fast that the cubic drag makes the RK4 step blow up: depth absurd too
    e = est.step(SensorSample(t, depth=1.0, attitude=ATT, gyro=np.zeros(3)))
    assert est.resets == 1 and "depth estimate" in est.last_reset_reason
    assert e is not None and abs(e.state[6]) < 1e-6 and e.state[2] == pytest.approx(1.0)
    assert e.resets == 1


def test_an_exception_inside_the_filter_is_a_reset_not_a_crash(monkeypatch):
    est, t = _settled()

    def broken(*_a, **_k):
        raise ValueError("array must not contain infs or NaNs")

    monkeypatch.setattr(est.ekf, "update", broken)  # the Kalman update (KalmanState)
    e = est.step(SensorSample(t, depth=1.1, attitude=ATT, gyro=np.zeros(3)))
    assert est.resets == 1 and "infs or NaNs" in est.last_reset_reason
    assert e is not None and e.state[2] == pytest.approx(1.1)


def test_random_readings_never_make_the_filter_raise_or_go_non_finite():
    """Whatever reaches it (the sensor checks are bypassed here), the estimate stays finite."""
    rng = np.random.default_rng(13)
    est, t = _settled()
    for _ in range(500):
        kw = {}
        if rng.random() < 0.7:
            kw["depth"] = float(rng.choice([rng.uniform(-1e4, 1e5), 1.0 + rng.normal(0, 0.01)]))
        if rng.random() < 0.7:
            kw["attitude"] = rng.uniform(-3.3, 3.3, 3)
        if rng.random() < 0.7:
            kw["gyro"] = rng.uniform(-3.3, 3.3, 3)
        if rng.random() < 0.7:
            kw["accel"] = rng.uniform(-33, 33, 3)
        est.set_thrust(rng.uniform(-20, 8, 8))
        e = est.step(SensorSample(t, **kw))
        t += 0.02
        if e is not None:
            assert np.all(np.isfinite(e.state)) and np.all(np.isfinite(e.sigma))
    assert sum(est.gate_rejections.values()) > 100


def test_non_finite_readings_never_start_the_filter():
    est = StateEstimator(Parameters(), MODEL)
    assert est.step(SensorSample(0.0, depth=float("nan"), attitude=ATT)) is None
    assert est.step(SensorSample(0.02, depth=1.0, attitude=np.array([0.0, np.inf, 0.0]))) is None
    assert not est.initialized
    e = est.step(SensorSample(0.04, depth=1.0, attitude=ATT))
    assert e is not None and np.all(np.isfinite(e.state))
