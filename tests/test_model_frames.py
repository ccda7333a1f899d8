"""The vehicle's geometric rules, each written once in odin_fc.model.frames (and the current law in
params): the same function for floats, numpy arrays and CasADi expressions where both need it."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from odin_fc.model import default_params
from odin_fc.model.frames import down_in_body, relative_state, rotation, surface_boundary, wrap_angle

P = default_params()


def test_wrap_angle_floats_arrays_and_casadi_agree_on_minus_pi_to_pi():
    angles = np.array([-7.0, -math.pi, -3.0, -0.1, 0.0, 0.2, 3.0, math.pi, 4.0, 12.0])
    expected = np.array([-7.0 + 2 * math.pi, -math.pi, -3.0, -0.1, 0.0, 0.2, 3.0, -math.pi, 4.0 - 2 * math.pi,
                         12.0 - 4 * math.pi])
    np.testing.assert_allclose(wrap_angle(angles), expected, atol=1e-12)
    assert [wrap_angle(float(a)) for a in angles] == pytest.approx(list(expected), abs=1e-12)
    a = ca.SX.sym("a")
    f = ca.Function("w", [a], [wrap_angle(a)])
    np.testing.assert_allclose([float(f(v)) for v in angles], expected, atol=1e-12)  # floored, not fmod
    assert all(-math.pi <= wrap_angle(float(v)) < math.pi for v in np.linspace(-20, 20, 401))


@pytest.mark.parametrize(("phi", "theta"), [(0.0, 0.0), (0.3, -0.2), (-1.0, 0.7), (2.5, 1.2)])
def test_down_in_body_is_r_transpose_k_for_floats_arrays_and_casadi(phi, theta):
    expected = rotation(phi, theta, 0.9).T @ np.array([0.0, 0.0, 1.0])  # any yaw
    np.testing.assert_allclose(down_in_body(phi, theta), expected, atol=1e-12)
    np.testing.assert_allclose(np.array(down_in_body(np.array([phi]), np.array([theta]))).ravel(), expected,
                               atol=1e-12)
    s = ca.SX.sym("s", 2)
    f = ca.Function("d", [s], [ca.vertcat(*down_in_body(s[0], s[1]))])
    np.testing.assert_allclose(np.array(f([phi, theta])).ravel(), expected, atol=1e-12)


def test_surface_boundary_clamps_depth_and_removes_only_the_upward_velocity():
    x = ca.SX.sym("x", 12)
    f = ca.Function("s", [x], [surface_boundary(x)])
    # Below the surface: untouched, whatever the velocity.
    below = np.array([1, 2, 0.5, 0.1, -0.2, 0.3, 0.1, 0.2, -0.3, 0.01, 0.02, 0.03])
    np.testing.assert_array_equal(np.array(f(below)).ravel(), below)
    # Above the surface, climbing: z clamped, the climb (earth −z speed) removed, the rest kept.
    above = below.copy()
    above[2] = -0.01
    out = np.array(f(above)).ravel()
    down = np.array(down_in_body(above[3], above[4]))
    assert out[2] == 0.0
    assert float(down @ out[6:9]) == pytest.approx(0.0, abs=1e-12)  # no vertical speed left
    horizontal = above[6:9] - float(down @ above[6:9]) * down
    np.testing.assert_allclose(out[6:9], horizontal, atol=1e-12)
    np.testing.assert_array_equal(out[[0, 1, 3, 4, 5, 9, 10, 11]], above[[0, 1, 3, 4, 5, 9, 10, 11]])
    # At the surface, diving: nothing removed (the vehicle may leave the surface downwards).
    diving = above.copy()
    diving[2], diving[6:9] = 0.0, 0.2 * down
    np.testing.assert_allclose(np.array(f(diving)).ravel(), diving, atol=1e-15)


def test_relative_state_is_the_plan_frame_of_the_start_pose():
    start = np.array([1.0, 2.0, 1.5, 0.01, -0.02, math.pi / 2, 0, 0, 0, 0, 0, 0])
    now = np.array([1.0, 5.0, 2.0, 0.03, 0.04, -3.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    rel = relative_state(start, now)
    # Heading +90°: the earth +y direction is the plan's +x.
    np.testing.assert_allclose(rel[:3], [3.0, 0.0, 0.5], atol=1e-12)
    assert rel[5] == pytest.approx(wrap_angle(-3.0 - math.pi / 2))
    np.testing.assert_array_equal(rel[[3, 4, 6, 7, 8, 9, 10, 11]], now[[3, 4, 6, 7, 8, 9, 10, 11]])
    np.testing.assert_allclose(relative_state(now, now), [0, 0, 0, *now[3:5], 0, *now[6:]], atol=1e-12)


def test_current_law_scalar_and_elementwise_forms_are_the_papers():
    thrust = np.array([-14.0, -1.0, 0.0, 0.5, 7.0])
    expected = np.where(thrust <= 0, -P.current_per_newton_negative * thrust,
                        P.current_per_newton_positive * thrust)
    np.testing.assert_array_equal(P.current(thrust), expected)
    assert [P.current_of(float(g)) for g in thrust] == list(expected)
    assert P.current_of(-2.0) == pytest.approx(2 * 0.4433) and P.current_of(2.0) == pytest.approx(2 * 0.2561)


def test_esc_lag_is_the_vehicles_for_simulator_and_flight_controller():
    import json
    from importlib import resources

    from odin_fc.parameters import Parameters
    from sim_bridge.esc import EscBank, EscConfig

    raw = json.loads(resources.files("odin_fc.model").joinpath("vehicle.json").read_text())
    tau = raw["thrusters"]["esc_time_constant"]
    assert P.esc_time_constant == tau > 0
    assert Parameters().get("HLTH_TAU") == tau  # the FC's lag model starts from the same number
    period, substeps = 0.02, 4
    default, explicit = (EscBank(P, cfg, period, substeps)
                         for cfg in (EscConfig(), EscConfig(time_constant=tau)))
    assert default._end == explicit._end == pytest.approx(math.exp(-period / tau))
    assert EscBank(P, EscConfig(time_constant=2 * tau), period, substeps)._end != default._end


def test_rotations_is_rotation_for_many_attitudes_at_once():
    from odin_fc.model.frames import rotation, rotations

    phi, theta, psi = np.random.default_rng(0).uniform(-1.5, 1.5, (3, 20))
    many = rotations(phi, theta, psi)
    assert many.shape == (20, 3, 3)
    for k in range(20):
        assert np.array_equal(many[k], rotation(phi[k], theta[k], psi[k]))
