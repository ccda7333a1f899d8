"""Torque twins (odin_fc.health.phantom, PHAN_AMBIG): thrusters with the same torque signature are
told apart by force alone, and horizontal force has no sensor. The detector must not commit to one of
them on evidence that cannot separate them: each candidate's model is published at its weight (the
torque they share in full, the force as the posterior mean), and the ambiguity is resolved only when
one hypothesis wins by PHAN_GLR.

Found by the Monte Carlo (sessions 7 and 8): a phantom blamed on its twin was compensated on the wrong
thruster (right torque, opposite force) and the dead reckoning drifted by twice the phantom's force.

These tests feed the detector the unexplained wrench a real estimator gives: the torque and heave rows
show what the model driven by the published faults misses; the horizontal-force rows come from a
stand-in estimator whose horizontal velocity follows the model it is driven with (no sensor but the
accelerometer corrects it), so they show a force error only in its transient.
"""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.health.phantom import SAMPLE_SIGMA, PhantomDetector
from odin_fc.messages import EstimatorInnovation, StateEstimate
from odin_fc.model import default_params
from odin_fc.parameters import Parameters

P = default_params()
TCM = np.asarray(P.tcm, dtype=float)
INERTIA = np.concatenate([P.mass_matrix_diag, P.inertia_diag])
DT = 0.02


#: Horizontal velocity correction of the stand-in estimator per m/s² of accelerometer innovation (s):
#: the accelerometer pulls the unsensed velocity a little each tick, as the EKF's gain does.
ACCEL_GAIN = 0.01


def fly(truth, commands, seconds: float, seed: int, params: dict | None = None) -> PhantomDetector:
    """``truth(c)`` the thrust the thrusters deliver for commands ``c``; ``commands(t)`` the FC's commands.
    The estimator is driven with the published fault models (as odin_fc.app does). Torque and heave
    are measured: their rows show what that model misses. Surge and sway have no sensor but the
    accelerometer: a stand-in estimator integrates its horizontal velocity from the model (drag
    included) and the accelerometer corrects it a little, so its innovation shows a force error only
    while the velocities part (the drag time constant), then nothing, as a real one does."""
    tunables = Parameters()
    for name, value in (params or {}).items():
        tunables.set(name, value)
    det = PhantomDetector(tunables, P)
    rng = np.random.default_rng(seed)
    state = np.zeros(12)
    state[2] = 1.5
    mass = INERTIA[:3]
    lin, cub = np.asarray(P.linear_drag_linear, dtype=float), np.asarray(P.linear_drag_cubic, dtype=float)

    def drag(v):  # N (the coefficients are negative)
        return lin * v + cub * v**3

    v_true = np.zeros(3)
    for k in range(int(seconds / DT)):
        t = k * DT
        c = commands(t)
        modelled = c.copy()
        for f in det.faults:
            modelled[f.thruster - 1] = f.gain * c[f.thruster - 1] + f.bias
        q = TCM @ (truth(c) - modelled)
        a_true = (TCM[:3] @ truth(c) + drag(v_true)) / mass
        v_true = v_true + DT * a_true
        v_prior = state[6:9] + DT * (TCM[:3] @ modelled + drag(state[6:9])) / mass
        a_model = (TCM[:3] @ modelled + drag(v_prior)) / mass
        q = q + rng.normal(0.0, SAMPLE_SIGMA)
        q[:2] = mass[:2] * (a_true - a_model)[:2] + rng.normal(0.0, SAMPLE_SIGMA[:2])
        correction = np.zeros(12)
        correction[6:8] = ACCEL_GAIN * q[:2] / mass[:2]
        correction[9:12] = q[3:] * DT / INERTIA[3:]
        state = state.copy()
        state[6:9] = v_prior
        state[6:8] += correction[6:8]
        inn = EstimatorInnovation(t, DT, correction, q[:3] / INERTIA[:3])
        det.update(StateEstimate(t, state, np.ones(12), innovation=inn), modelled, True)
        dx = det.take_correction()
        if dx is not None:
            state = state + dx
    return det


def published_wrench(det: PhantomDetector, c: np.ndarray) -> np.ndarray:
    """The wrench error the published models account for at commands ``c``."""
    extra = np.zeros(8)
    for f in det.faults:
        extra[f.thruster - 1] += (f.gain - 1.0) * c[f.thruster - 1] + f.bias
    return TCM @ extra


def steady(t: float) -> np.ndarray:
    return np.array([0.5, -0.75, -0.5, -0.75, 0.5, -0.75, -0.5, -0.75])


def _horizontal_force_errors(cases, seed0: int, params: dict) -> tuple[list[float], list[float]]:
    """Per (thruster, bias) case: the horizontal force the published models miss, over |bias|, and
    the weight (or commitment) the true thruster got, after 20 s of a steady command."""
    errors, weights = [], []
    for n, (thruster, bias) in enumerate(cases):
        def truth(c, thruster=thruster, bias=bias):
            d = c.copy()
            d[thruster - 1] += bias
            return d

        det = fly(truth, steady, 20.0, seed=seed0 + n, params=params)
        assert len(det.leading) == 1, det.leading
        true = TCM[:, thruster - 1] * bias
        modelled = published_wrench(det, steady(0.0))
        assert modelled[5] == pytest.approx(true[5], rel=0.15)  # the shared yaw torque, in full
        errors.append(float(np.hypot(*(true - modelled)[:2])) / abs(bias))
        if det.ambiguous:
            assert set(det.ambiguous[0]) <= {1, 3, 5, 7}
            weights.append(det.ambiguous[0].get(thruster, 0.0))
        else:
            weights.append(1.0 if det.leading[0].thruster == thruster else 0.0)
    return errors, weights


SMALL_BIASES = [(5, 0.8), (1, -0.6), (7, 0.9), (3, 0.8), (5, -1.0), (1, 0.7), (3, -0.9), (7, -0.6)]


def test_a_small_bias_on_a_horizontal_thruster_models_the_torque_and_never_the_opposite_force():
    """A steady bias of 0.6-1 N on one of 1, 3, 5, 7: the torque is the same whichever it is, and
    the force shows only in the accelerometer's transient. The yaw torque is modelled in full, and
    the horizontal force the models account for is the posterior mean: never the 2|b| of a commitment
    to the opposite twin. Judging each candidate against the velocity its own model implies
    (PHAN_TWIN_FORCE) moves the weights toward the truth: the same eight runs miss less of the force
    than with the accelerometer left out of the weights (measured: mean 0.67 |b| against 0.89)."""
    with_bank, _ = _horizontal_force_errors(SMALL_BIASES, 1, {})
    without, _ = _horizontal_force_errors(SMALL_BIASES, 1, {"PHAN_TWIN_FORCE": 0})
    # With PHAN_AMBIG 0 (commit to the best) these eight gave 1.39 0.03 0.02 0.03 1.39 0.01 1.45 1.99.
    assert max(with_bank) < 1.5 and max(without) < 1.5, (with_bank, without)
    assert float(np.mean(with_bank)) < 0.8 < float(np.mean(without)), (with_bank, without)


def test_a_large_bias_on_a_horizontal_thruster_is_put_on_the_right_one_by_the_accelerometer():
    """2 N on one of 1, 3, 5, 7: the transient the accelerometer sees under each candidate's own
    model tells the right one (weight >= 0.8, force error <= 0.25 |b|) in each of four runs; without
    it (PHAN_TWIN_FORCE 0) the weights stay where the detection window left them (here two of four
    wrong)."""
    cases = [(5, 2.0), (1, -2.0), (7, 1.8), (3, 2.0)]
    errors, weights = _horizontal_force_errors(cases, 11, {})
    assert min(weights) >= 0.8 and max(errors) <= 0.25, (errors, weights)
    _, old_weights = _horizontal_force_errors(cases, 11, {"PHAN_TWIN_FORCE": 0})
    assert min(old_weights) < 0.5, old_weights


def test_with_phan_ambig_0_the_detector_commits_to_one_thruster():
    """The switch: the old behaviour, one thruster with its whole force (whichever the noise picks)."""
    def truth(c):
        d = c.copy()
        d[4] += 0.8
        return d

    det = fly(truth, steady, 30.0, 1, {"PHAN_AMBIG": 0})
    assert det.ambiguous == () and len(det.faults) == 1
    assert det.faults[0].thruster in (1, 3, 5, 7)
    assert np.hypot(*published_wrench(det, steady(0.0))[:2]) > 0.5


def test_a_gain_error_tells_the_twins_apart_through_the_torque_and_resolves_it():
    """A gain error makes the delivered torque follow *its* thruster's command: once the commands of
    the twins differ, the right one explains the yaw torque and wins by PHAN_GLR."""
    def commands(t):
        return np.array([3.0 * np.sin(0.7 * t), -0.75, 3.0 * np.cos(0.45 * t), -0.75,
                         2.0 * np.sin(0.31 * t + 1.0), -0.75, 2.0 * np.cos(0.9 * t), -0.75])

    def truth(c):
        d = c.copy()
        d[4] = 0.6 * c[4] + 0.3
        return d

    det = fly(truth, commands, 40.0, 4)
    assert det.ambiguous == (), det.faults
    assert [f.thruster for f in det.faults] == [5]
    f = det.faults[0]
    assert abs(f.gain - 0.6) < 0.1 and abs(f.bias - 0.3) < 0.2, f
    assert "told apart from its torque twins" in f.reason


def test_vertical_twins_are_told_apart_by_the_heave_the_depth_sensor_keeps_honest():
    """2 and 6 share roll and pitch with opposite heave; heave is measured (depth), so the heave row
    is evidence, and the ambiguity resolves to the right one."""
    def truth(c):
        d = c.copy()
        d[5] += -2.0
        return d

    det = fly(truth, steady, 40.0, 5)
    assert det.ambiguous == () and [f.thruster for f in det.faults] == [6], det.faults
    assert abs(det.faults[0].bias + 2.0) < 0.3


def test_phantoms_on_both_vertical_twins_are_fitted_together():
    """4 and 8 both phantoms, with errors of opposite sign (+1.8, -1.4 N at the command): their torques
    add, their heaves almost cancel. Each one alone explains the torque and gets the heave wrong by
    the other's share. The pair, fitted jointly, explains both: it wins by PHAN_GLR over either alone
    (or the second is found on what the first leaves and joins it), and both are published whole,
    refined by their joint fit. Without room for a second phantom (PHAN_MAX 1) the detector settles
    on one of them, with the heave wrong by more than a newton."""
    def truth(c):
        d = c.copy()
        d[3] = 0.6 * c[3] + 1.5
        d[7] = 0.7 * c[7] - 1.6
        return d

    c = steady(0.0)
    for seed in (1, 2, 3):
        det = fly(truth, steady, 40.0, seed)
        assert sorted(f.thruster for f in det.faults) == [4, 8] and det.ambiguous == (), det.faults
        assert all("both torque twins 4 and 8 are phantoms" in f.reason for f in det.faults)
        error = TCM @ (truth(c) - c) - published_wrench(det, c)
        assert abs(error[2]) < 0.4 and np.all(np.abs(error[3:]) < 0.05), error
        one = fly(truth, steady, 40.0, seed, {"PHAN_MAX": 1})
        assert len(one.leading) == 1
        assert abs((TCM @ (truth(c) - c) - published_wrench(one, c))[2]) > 1.5
