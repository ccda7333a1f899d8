"""Torque twins (odin_fc.health.phantom, PHAN_AMBIG): thrusters with the same torque signature are
told apart by force alone, and horizontal force has no sensor. The detector must not commit to one of
them on evidence that cannot separate them: each candidate's model is published at its weight (the
torque they share in full, the force as the posterior mean), and the ambiguity is resolved only when
one hypothesis wins by PHAN_GLR.

Found by the Monte Carlo (sessions 7 and 8): a phantom blamed on its twin was compensated on the wrong
thruster (right torque, opposite force) and the dead reckoning drifted by twice the phantom's force.

These tests feed the detector the unexplained wrench a real estimator gives: the torque and heave rows
show what the model driven by the published faults misses; the horizontal-force rows show nothing, as
the estimator's horizontal velocity follows whatever model it is driven with (no sensor corrects it).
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


def fly(truth, commands, seconds: float, seed: int, params: dict | None = None) -> PhantomDetector:
    """``truth(c)`` the thrust the thrusters deliver for commands ``c``; ``commands(t)`` the FC's commands.
    The estimator is driven with the published fault models (as odin_fc.app does)."""
    tunables = Parameters()
    for name, value in (params or {}).items():
        tunables.set(name, value)
    det = PhantomDetector(tunables, P)
    rng = np.random.default_rng(seed)
    state = np.zeros(12)
    state[2] = 1.5
    for k in range(int(seconds / DT)):
        t = k * DT
        c = commands(t)
        modelled = c.copy()
        for f in det.faults:
            modelled[f.thruster - 1] = f.gain * c[f.thruster - 1] + f.bias
        q = TCM @ (truth(c) - modelled)
        q[:2] = 0.0  # horizontal force: hidden by the estimator's own (unsensed) velocity
        q = q + rng.normal(0.0, SAMPLE_SIGMA)
        correction = np.zeros(12)
        correction[9:12] = q[3:] * DT / INERTIA[3:]
        inn = EstimatorInnovation(t, DT, correction, q[:3] / INERTIA[:3])
        det.update(StateEstimate(t, state, np.ones(12), innovation=inn), modelled, True)
    return det


def published_wrench(det: PhantomDetector, c: np.ndarray) -> np.ndarray:
    """The wrench error the published models account for at commands ``c``."""
    extra = np.zeros(8)
    for f in det.faults:
        extra[f.thruster - 1] += (f.gain - 1.0) * c[f.thruster - 1] + f.bias
    return TCM @ extra


def steady(t: float) -> np.ndarray:
    return np.array([0.5, -0.75, -0.5, -0.75, 0.5, -0.75, -0.5, -0.75])


def test_a_bias_on_a_horizontal_thruster_stays_ambiguous_and_models_the_torque_not_a_wrong_force():
    """A steady bias on one of 1, 3, 5, 7: the torque is the same whichever it is, the force has no
    sensor. All four stay candidates, the yaw torque is modelled in full, and the horizontal force the
    models account for is the posterior mean: its error against the truth is about the phantom's own
    force (|b|), not the 2|b| of a commitment to the opposite twin (√2|b| for the other two)."""
    errors = []
    for n, (thruster, bias) in enumerate([(5, 0.8), (1, -0.6), (7, 0.9), (3, 0.8), (5, -1.0), (1, 0.7),
                                           (3, -0.9), (7, -0.6)]):
        def truth(c, thruster=thruster, bias=bias):
            d = c.copy()
            d[thruster - 1] += bias
            return d

        det = fly(truth, steady, 20.0, seed=n + 1)
        assert len(det.leading) == 1
        (weights,) = det.ambiguous  # still ambiguous: the evidence cannot tell them apart
        assert set(weights) == {1, 3, 5, 7}, weights
        true = TCM[:, thruster - 1] * bias
        modelled = published_wrench(det, steady(0.0))
        assert modelled[5] == pytest.approx(true[5], rel=0.15)  # the shared yaw torque, in full
        errors.append(float(np.hypot(*(true - modelled)[:2])) / abs(bias))
    # The old detector committed: ratio 0 when right, 2 or √2 when wrong (whichever the noise picked;
    # with PHAN_AMBIG 0 these eight: 1.39 0.03 0.02 0.03 1.39 0.01 1.45 1.99, mean 0.79). The
    # posterior mean bounds the worst case (here 0.69–1.29, mean 0.86): it never models the opposite force.
    assert max(errors) < 1.5 and float(np.mean(errors)) < 1.0, errors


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
