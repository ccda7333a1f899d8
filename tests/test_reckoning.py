"""Dead reckoning redone when a phantom's model changes (odin_fc.health.reckoning).

Checked against the one vehicle model: two open-loop simulations, with the thrust the estimator was
told and with the thrust the new model says was delivered; the correction must be their horizontal
difference. And the corrections compose: latching on the wrong twin and re-isolating later adds up
to what the right model from the start would have reckoned.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from odin_fc.health.reckoning import DeadReckoningLog
from odin_fc.messages import FaultEvidence, ThrusterFault, ThrusterFaultKind
from odin_fc.model import VehicleModel, default_params

P = default_params()
DT = 0.02


def phantom(thruster: int, gain: float, bias: float) -> ThrusterFault:
    return ThrusterFault(0.0, thruster, ThrusterFaultKind.PHANTOM, FaultEvidence.MODEL, gain, math.nan, bias,
                         math.nan, -10.0, 10.0, 0.0, 0.0)


def commands(t: float) -> np.ndarray:
    """A playback-like command: yaw and surge thrusters moving, heave holding against buoyancy."""
    c = np.zeros(8)
    c[[0, 2, 4, 6]] = [2.0 * math.sin(0.3 * t), 1.5, -2.0 * math.sin(0.3 * t), -1.0]
    c[[1, 3, 5, 7]] = -0.75
    return c


MEASURED = [2, 3, 4, 5, 8, 9, 10, 11]  # depth, attitude, heave rate, body rates: sensors correct them


def fly(model: VehicleModel, delivered, seconds: float, log: DeadReckoningLog | None = None):
    """RK4 flight from rest at 1.5 m, heading 0.4 rad, of the truth (``delivered`` thrust) and of an
    estimate driven with the command whose measured states are the truth's (what the EKF's depth,
    attitude and gyro give it), its x, y, u, v dead-reckoned. The log (if any) is fed as the FC feeds
    it: the estimate after the step, the thrust that drove it, the command. Returns (truth, estimate)."""
    x = np.zeros(12)
    x[2], x[5] = 1.5, 0.4
    est = x.copy()
    for k in range(round(seconds / DT)):
        t = k * DT
        c = commands(t)
        x = model.rk4_step(x, delivered(c), DT)
        est = model.rk4_step(est, c, DT)
        est[MEASURED] = x[MEASURED]
        if log is not None:
            log.add(t + DT, DT, est, c, c)
    return x, est


def test_the_correction_is_what_the_model_flown_with_the_new_thrust_adds():
    model = VehicleModel(P)
    log = DeadReckoningLog(P)
    truth_model = phantom(5, 0.8, -0.9)

    def delivered(c: np.ndarray) -> np.ndarray:
        g = c.copy()
        g[4] = 0.8 * c[4] - 0.9
        return g

    true, told = fly(model, delivered, 30.0, log)  # the estimator knew no phantom
    dx = log.correct(truth_model, -math.inf, told)
    assert dx is not None
    want = true[0:2] - told[0:2]
    assert np.linalg.norm(want) > 0.2  # a drift worth correcting (30 s of ~1 N, moving)
    assert np.linalg.norm(dx[0:2] - want) < 0.1 * np.linalg.norm(want), (dx[0:2], want)
    # The velocity it implies now, in the body frame (measured: 27 % off; the cubic drag, linearised).
    dv = true[6:8] - told[6:8]
    assert np.linalg.norm(dx[6:8] - dv) < 0.35 * np.linalg.norm(dv), (dx[6:8], dv)  # drag linearised: coarser
    assert np.all(dx[2:6] == 0.0) and np.all(dx[9:] == 0.0)  # measured states are left to the sensors


def test_a_wrong_latch_then_a_re_isolation_adds_up_to_the_right_model_from_the_start():
    model = VehicleModel(P)
    wrong, right = phantom(3, 1.0, 0.9), phantom(5, 0.9, -0.9)
    a, b = DeadReckoningLog(P), DeadReckoningLog(P)
    _, x = fly(model, lambda c: c, 20.0, a)
    fly(model, lambda c: c, 20.0, b)
    first = a.correct(wrong, -math.inf, x)
    second = a.correct(right, -math.inf, x)
    direct = b.correct(right, -math.inf, x)
    assert first is not None and second is not None and direct is not None
    np.testing.assert_allclose(first + second, direct, atol=1e-9)
    assert np.linalg.norm(second[0:2]) > 0.3  # the re-isolation moved the estimate


def test_nothing_to_correct_without_a_change_or_before_the_window():
    model = VehicleModel(P)
    log = DeadReckoningLog(P)
    _, x = fly(model, lambda c: c, 4.0, log)
    f = phantom(2, 1.0, 0.5)
    assert log.correct(f, 10.0, x) is None  # no tick after `since`
    log2 = DeadReckoningLog(P)
    fly(model, lambda c: c, 4.0, log2)
    assert log2.correct(f, -math.inf, x) is not None
    assert log2.correct(f, -math.inf, x) is None  # same model again: nothing
    log2.clear()
    assert log2.model is None and log2.correct(f, -math.inf, x) is None


@pytest.mark.parametrize("thruster", [2, 4])
def test_a_vertical_phantom_corrects_little_horizontally(thruster):
    """Heave thrusters push (nearly) vertically: depth is measured, x, y barely move."""
    model = VehicleModel(P)
    log = DeadReckoningLog(P)
    _, x = fly(model, lambda c: c, 10.0, log)
    dx = log.correct(phantom(thruster, 1.0, 0.8), -math.inf, x)
    assert dx is not None and np.linalg.norm(dx[0:2]) < 0.05


def test_a_correction_from_a_time_on_changes_only_the_ticks_after_it():
    """A refinement is redone from its thruster's own detection on (odin_fc.health.phantom): the ticks
    before stay as they were accounted, the later ones move exactly as a log holding only them."""
    model = VehicleModel(P)
    whole, later = DeadReckoningLog(P), DeadReckoningLog(P)
    _, x = fly(model, lambda c: c, 20.0, whole)
    _, _ = fly(model, lambda c: c, 20.0, later)
    later.trim_before(12.0)
    f = phantom(5, 0.7, 0.4)
    dx_whole, dx_later = whole.correct(f, 12.0, x), later.correct(f, -math.inf, x)
    assert dx_whole is not None and dx_later is not None
    np.testing.assert_allclose(dx_whole, dx_later, atol=1e-12)
    again = whole.correct(phantom(5, 0.7, 0.4), -math.inf, x)
    assert again is None  # the same model again: nothing to redo


def test_two_phantoms_each_own_their_column_and_their_corrections_add_up():
    """Two latched phantoms (keys 0 and 1): each correction moves only its own thruster's column, so
    the two add up to both models applied at once, and a change of one leaves the other's alone."""
    model = VehicleModel(P)
    a, b = DeadReckoningLog(P), DeadReckoningLog(P)
    _, x = fly(model, lambda c: c, 20.0, a)
    fly(model, lambda c: c, 20.0, b)
    first, second = phantom(3, 0.8, 0.5), phantom(6, 1.0, -0.6)
    d0 = a.correct(first, -math.inf, x, key=0)
    d1 = a.correct(second, -math.inf, x, key=1)
    assert d0 is not None and d1 is not None
    single = DeadReckoningLog(P)
    fly(model, lambda c: c, 20.0, single)
    only_second = single.correct(second, -math.inf, x)
    assert only_second is not None
    np.testing.assert_allclose(d1, only_second, atol=1e-12)  # key 1 did not touch 3's column
    # Key 0 re-isolated to 5: 3 back at its command, 5 modelled; key 1's model stays applied.
    moved = phantom(5, 0.8, 0.5)
    d0b = a.correct(moved, -math.inf, x, key=0)
    direct = b.correct(moved, -math.inf, x, key=0)
    assert d0b is not None and direct is not None and b.correct(second, -math.inf, x, key=1) is not None
    np.testing.assert_allclose(d0 + d0b, direct, atol=1e-9)
    assert a.model == moved
