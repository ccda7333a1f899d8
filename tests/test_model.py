"""The one vehicle model: parameters, TCM, dynamics signs and energy."""

from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

from odin_fc.model import VehicleModel, controllability, default_params, hold_wrench, thrust_bounds
from odin_fc.model.params import ParameterError, parse_params

P = default_params()


def test_parameters_are_the_papers():
    assert P.net_weight == pytest.approx(-3.0, abs=1e-9)
    np.testing.assert_allclose(P.mass_matrix_diag, [196.55] * 3)
    np.testing.assert_allclose(P.center_of_buoyancy, [0.00049, 0.00034, -0.007])
    assert P.tcm.shape == (6, 8)
    assert P.tcm[0, 0] == pytest.approx(-0.7071)
    assert P.tcm[3, 1] == pytest.approx(0.2699)  # -e3 with e3 = -0.2699


def test_tcm_pure_surge_sway_heave():
    e1 = 0.7071
    # Horizontal thrusters: surge needs (−, 0, +, 0, +, 0, −, 0) in equal magnitude.
    surge = np.array([-1, 0, 1, 0, 1, 0, -1, 0], float)
    w = P.tcm @ surge
    np.testing.assert_allclose(w, [4 * e1, 0, 0, 0, 0, 0], atol=1e-12)
    sway = np.array([1, 0, 1, 0, -1, 0, -1, 0], float)
    np.testing.assert_allclose(P.tcm @ sway, [0, 4 * e1, 0, 0, 0, 0], atol=1e-12)
    heave = np.array([0, -1, 0, -1, 0, -1, 0, -1], float)  # negative vertical thrust pushes down
    np.testing.assert_allclose(P.tcm @ heave, [0, 0, 4, 0, 0, 0], atol=1e-12)


def test_at_rest_with_zero_thrust_drifts_up():
    m = VehicleModel()
    xdot = m.derivative(np.zeros(12), np.zeros(8))
    assert xdot[8] < 0  # w decreasing: moves up (z is down)
    assert xdot[8] == pytest.approx(-3.0 / 196.55)
    _, states = m.simulate(np.zeros(12), lambda t: np.zeros(8), 5.0, 0.01)
    assert states[-1, 2] < -0.05  # risen by more than 5 cm


def test_drag_opposes_motion():
    m = VehicleModel()
    for axis in range(6, 12):
        x = np.zeros(12)
        x[axis] = 0.3
        xdot = m.derivative(x, np.zeros(8))
        x_neutral = m.derivative(np.zeros(12), np.zeros(8))
        assert xdot[axis] - x_neutral[axis] < 0, f"state {axis}"


def _energy(x: np.ndarray) -> float:
    nu, om = x[6:9], x[9:12]
    phi, theta = x[3], x[4]
    down_body = np.array([-np.sin(theta), np.sin(phi) * np.cos(theta), np.cos(phi) * np.cos(theta)])
    kinetic = 0.5 * nu @ (P.mass_matrix_diag * nu) + 0.5 * om @ (P.inertia_diag * om)
    # Net weight along earth z (down) and the buoyancy acting at r_B above the CG.
    potential = -P.net_weight * x[2] + P.buoyancy_force * (P.center_of_buoyancy @ down_body)
    return float(kinetic + potential)


def test_energy_decays_with_zero_thrust():
    m = VehicleModel()
    x0 = np.array([0, 0, 1.0, 0.3, -0.2, 0.5, 0.4, -0.3, 0.2, 0.5, -0.4, 0.3])
    _, states = m.simulate(x0, lambda t: np.zeros(8), 10.0, 0.002)
    energies = np.array([_energy(s) for s in states])
    assert np.all(np.diff(energies) <= 1e-6)
    assert energies[-1] < energies[0] - 1.0


def test_rk4_many_matches_single_steps():
    m = VehicleModel()
    rng = np.random.default_rng(1)
    xs = rng.normal(scale=0.2, size=(5, 12))
    gamma = rng.uniform(-3, 3, size=8)
    batch = m.rk4_many(xs, gamma, 0.02)
    for i in range(5):
        np.testing.assert_allclose(batch[i], m.rk4_step(xs[i], gamma, 0.02), rtol=1e-12, atol=1e-14)


def test_hold_wrench_is_reachable_and_cancels_buoyancy():
    lo, hi = thrust_bounds(P)
    w = hold_wrench(P)
    g, *_ = np.linalg.lstsq(P.tcm, w, rcond=None)
    assert np.all(g >= lo) and np.all(g <= hi)
    m = VehicleModel()
    xdot = m.derivative(np.zeros(12), g)
    np.testing.assert_allclose(xdot, 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("failed", "expected"),
    [((), True), ((3,), True), ((2, 3), True), ((1, 3), False), ((2, 4), False), ((1, 3, 5), False)],
)
def test_controllability_paper_argument(failed, expected):
    result = controllability(P, failed)
    assert result.controllable is expected
    if not expected:
        assert "cannot produce pure" in result.reason()


def test_bad_parameter_files_are_rejected_with_the_field_named():
    raw = json.loads(resources.files("odin_fc.model").joinpath("vehicle.json").read_text())
    raw["thrusters"]["thrust_max"] = [1.0] * 7
    with pytest.raises(ParameterError, match="thrust_max"):
        parse_params(json.dumps(raw))
    raw = json.loads(resources.files("odin_fc.model").joinpath("vehicle.json").read_text())
    del raw["mass"]
    with pytest.raises(ParameterError, match="mass"):
        parse_params(json.dumps(raw))


def test_numeric_frames_agree_with_the_symbolic_rotation_of_the_dynamics():
    """odin_fc.model.frames (numpy, used outside the CasADi graph) is the twin of the dynamics' R."""
    import casadi as ca

    from odin_fc.model.dynamics import rotation_matrix
    from odin_fc.model.frames import euler_rate_matrix, rotation

    rng = np.random.default_rng(4)
    for phi, theta, psi in rng.uniform([-3, -1.3, -3], [3, 1.3, 3], size=(20, 3)):
        symbolic = np.array(ca.DM(rotation_matrix(phi, theta, psi)))
        assert np.allclose(rotation(phi, theta, psi), symbolic, atol=1e-14)
        r = rotation(phi, theta, psi)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        # E maps body rates to Euler rates: check it against a finite difference of R
        omega = rng.normal(size=3)
        rates = euler_rate_matrix(phi, theta) @ omega
        eps = 1e-6
        r_next = rotation(phi + eps * rates[0], theta + eps * rates[1], psi + eps * rates[2])
        skew = r.T @ (r_next - r) / eps
        assert np.allclose([skew[2, 1], skew[0, 2], skew[1, 0]], omega, atol=1e-4)
