"""Thrust allocation: wrench -> eight bounded thrusts, unusable thrusters, pass-through."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from odin_fc.allocator import Allocator
from odin_fc.messages import ThrustRequest, WrenchRequest
from odin_fc.model import default_params, hold_wrench

P = default_params()
TCM = np.asarray(P.tcm)


def test_reachable_wrench_is_met_exactly_with_minimum_norm():
    alloc = Allocator()
    w = hold_wrench(P) + np.array([2.0, -1.0, 5.0, 0.3, -0.2, 0.5])
    cmd = alloc.allocate_wrench(WrenchRequest(1.0, w), armed=True)
    np.testing.assert_allclose(TCM @ cmd.thrust, w, atol=1e-9)
    assert cmd.residual < 1e-9
    assert not any(cmd.saturated)
    assert np.all(cmd.thrust >= P.thrust_min) and np.all(cmd.thrust <= P.thrust_max)
    # Minimum norm: no other exact solution (adding a null-space vector) is smaller.
    null = np.linalg.svd(TCM)[2][6:]
    for v in null:
        assert np.linalg.norm(cmd.thrust + 0.1 * v) > np.linalg.norm(cmd.thrust)
    assert alloc.fallbacks == 0


def test_out_of_bounds_wrench_uses_bounded_least_squares():
    alloc = Allocator()
    w = hold_wrench(P) + np.array([0, 0, 50.0, 0, 0, 0])  # more heave than the pseudo-inverse can give
    cmd = alloc.allocate_wrench(WrenchRequest(0.0, w), armed=True)
    assert alloc.fallbacks == 1
    assert np.all(cmd.thrust >= P.thrust_min - 1e-9) and np.all(cmd.thrust <= P.thrust_max + 1e-9)
    assert any(cmd.saturated)
    # The residual is the optimum of the bounded problem (independent solve, no norm term).
    ref = lsq_linear(TCM, w, bounds=(P.thrust_min, P.thrust_max))
    assert cmd.residual == pytest.approx(np.linalg.norm(TCM @ ref.x - w), abs=1e-3)
    np.testing.assert_allclose(cmd.residual, np.linalg.norm(TCM @ cmd.thrust - w), atol=1e-12)
    # Better than simply clipping the pseudo-inverse answer.
    clipped = np.clip(np.linalg.pinv(TCM) @ w, P.thrust_min, P.thrust_max)
    assert cmd.residual < np.linalg.norm(TCM @ clipped - w)


def test_unusable_thrusters_stay_at_zero_and_the_rest_hold():
    alloc = Allocator()
    w = hold_wrench(P) + np.array([3.0, 1.0, 0.0, 0.0, 0.0, 0.2])
    cmd = alloc.allocate_wrench(WrenchRequest(0.0, w), armed=True, unusable=frozenset({2, 3}))
    assert cmd.thrust[1] == 0.0 and cmd.thrust[2] == 0.0
    assert not cmd.saturated[1] and not cmd.saturated[2]
    np.testing.assert_allclose(TCM @ cmd.thrust, w, atol=1e-6)


def test_bad_thruster_number_is_named():
    with pytest.raises(ValueError, match=r"1\.\.8"):
        Allocator().allocate_wrench(WrenchRequest(0.0, np.zeros(6)), True, frozenset({9}))


def test_pass_through_clips_and_zeroes_unusable():
    alloc = Allocator()
    thrust = np.array([1.0, -2.0, 100.0, 0.5, -50.0, 0.0, 2.0, -1.0])
    cmd = alloc.pass_through(ThrustRequest(2.0, thrust), armed=True, unusable=frozenset({8}))
    assert cmd.thrust[2] == P.thrust_max[2]
    assert cmd.thrust[4] == P.thrust_min[4]
    assert cmd.thrust[7] == 0.0
    np.testing.assert_array_equal(cmd.thrust[[0, 1, 3, 5, 6]], thrust[[0, 1, 3, 5, 6]])
    assert cmd.saturated[2] and cmd.saturated[4] and cmd.saturated[7]
    assert not cmd.saturated[0]


def test_disarmed_or_no_request_commands_zero():
    alloc = Allocator()
    assert not np.any(alloc.allocate(None, 0.0, True).thrust)
    cmd = alloc.allocate(WrenchRequest(0.0, hold_wrench(P)), 0.0, armed=False)
    assert not np.any(cmd.thrust) and not cmd.armed


def test_axis_weights_are_checked():
    with pytest.raises(ValueError, match="axis_weights"):
        Allocator(axis_weights=[1, 1, 1, 0, 1, 1])
