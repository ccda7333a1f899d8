"""The 12-state dynamics of ODIN as one CasADi function, defined once.

The planner uses :func:`dynamics_function` symbolically (it calls it on MX/SX symbols); the
simulator and the estimator use the same CasADi function numerically, either one step at a
time (:meth:`VehicleModel.rk4_step`) or on many states at once (:meth:`VehicleModel.derivative_many`).

State χ = (x, y, z, φ, θ, ψ, u, v, w, p, q, r), earth z down, ZYX Euler angles.
Equations (``shared/docs/odin-model.md``):

    M ν̇ = M ν × Ω + D_ν(ν) ν + (m g − ρgV) Rᵀ k + φ_ν
    J Ω̇ = J Ω × Ω + M ν × ν + D_Ω(Ω) Ω − r_B × (ρgV Rᵀ k) + τ_Ω
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from odin_fc.model.frames import down_in_body
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams, default_params


def rotation_matrix(phi: Any, theta: Any, psi: Any) -> Any:
    """Body-to-earth rotation R = Rz(ψ) Ry(θ) Rx(φ), for CasADi symbols or floats."""
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        ca.horzcat(sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        ca.horzcat(-st, ct * sf, ct * cf),
    )


def _dynamics_expr(params: VehicleParams, x: ca.SX, gamma: ca.SX) -> ca.SX:
    phi, theta, psi = x[3], x[4], x[5]
    nu = x[6:9]
    omega = x[9:12]
    m_diag = ca.DM(params.mass_matrix_diag)
    j_diag = ca.DM(params.inertia_diag)

    rot = rotation_matrix(phi, theta, psi)
    # Rᵀk: the earth's down axis seen in the body frame.
    down_body = ca.vertcat(*down_in_body(phi, theta))

    wrench = ca.mtimes(ca.DM(params.tcm), gamma)
    force, torque = wrench[0:3], wrench[3:6]

    m_nu = m_diag * nu
    j_omega = j_diag * omega
    drag_lin = ca.DM(params.linear_drag_linear) * nu + ca.DM(params.linear_drag_cubic) * nu**3
    drag_ang = (
        ca.DM(params.angular_drag_linear) * omega + ca.DM(params.angular_drag_cubic) * omega**3
    )
    r_b = ca.DM(params.center_of_buoyancy)

    nu_dot = (ca.cross(m_nu, omega) + drag_lin + params.net_weight * down_body + force) / m_diag
    omega_dot = (
        ca.cross(j_omega, omega)
        + ca.cross(m_nu, nu)
        + drag_ang
        - ca.cross(r_b, params.buoyancy_force * down_body)
        + torque
    ) / j_diag

    pos_dot = ca.mtimes(rot, nu)
    ct = ca.cos(theta)
    euler_dot = ca.vertcat(
        omega[0] + ca.sin(phi) * ca.tan(theta) * omega[1] + ca.cos(phi) * ca.tan(theta) * omega[2],
        ca.cos(phi) * omega[1] - ca.sin(phi) * omega[2],
        (ca.sin(phi) * omega[1] + ca.cos(phi) * omega[2]) / ct,
    )
    return ca.vertcat(pos_dot, euler_dot, nu_dot, omega_dot)


def dynamics_function(params: VehicleParams | None = None) -> ca.Function:
    """χ̇ = f(χ, γ) as a CasADi Function ``odin_f(x[12], gamma[8]) -> xdot[12]``."""
    return _cached_dynamics(params or default_params())


@lru_cache(maxsize=8)
def _cached_dynamics(params: VehicleParams) -> ca.Function:
    x = ca.SX.sym("x", N_STATES)
    gamma = ca.SX.sym("gamma", N_THRUSTERS)
    return ca.Function("odin_f", [x, gamma], [_dynamics_expr(params, x, gamma)], ["x", "gamma"], ["xdot"])


def rk2_step(f: Callable[[Any, Any], Any], x: Any, gamma: Any, h: Any) -> Any:
    """One explicit midpoint (RK2) step, as the paper's transcription uses; works on symbols."""
    k1 = f(x, gamma)
    k2 = f(x + 0.5 * h * k1, gamma)
    return x + h * k2


def rk4_step(f: Callable[[Any, Any], Any], x: Any, gamma: Any, h: Any) -> Any:
    """One classical RK4 step with thrust held constant over the step; works on symbols."""
    k1 = f(x, gamma)
    k2 = f(x + 0.5 * h * k1, gamma)
    k3 = f(x + 0.5 * h * k2, gamma)
    k4 = f(x + h * k3, gamma)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


#: Steps integrated per CasADi call in :meth:`VehicleModel.simulate` (one compiled sequence a size).
_CHUNK = 256


class VehicleModel:
    """Numeric access to the one dynamics function, for the simulator and the estimator."""

    def __init__(self, params: VehicleParams | None = None) -> None:
        self.params = params or default_params()
        self.f = dynamics_function(self.params)
        x = ca.SX.sym("x", N_STATES)
        g = ca.SX.sym("gamma", N_THRUSTERS)
        h = ca.SX.sym("h")
        # The RK4 step is one CasADi call: far cheaper from Python than four calls of f.
        self._rk4 = ca.Function("odin_rk4", [x, g, h], [rk4_step(self.f, x, g, h)])
        self._many: dict[int, ca.Function] = {}  # n states at once (rk4_many)
        self._sequences: dict[int, ca.Function] = {}  # n steps in a row (simulate)

    def derivative(self, x: FloatArray, gamma: FloatArray) -> FloatArray:
        """χ̇ at one state and thrust vector."""
        return np.asarray(self.f(x, gamma)).reshape(N_STATES)

    def rk4_step(self, x: FloatArray, gamma: FloatArray, h: float) -> FloatArray:
        """Advance one state by ``h`` seconds with constant thrust ``gamma``."""
        return np.asarray(self._rk4(x, gamma, h)).reshape(N_STATES)

    def rk4_many(self, xs: FloatArray, gamma: FloatArray, h: float) -> FloatArray:
        """Advance each row of ``xs`` (n x 12) by ``h`` with the same thrust (sigma points)."""
        n = xs.shape[0]
        fn = self._many.get(n)
        if fn is None:
            fn = self._rk4.map(n)
            self._many[n] = fn
        out = fn(xs.T, np.tile(np.asarray(gamma, dtype=float).reshape(-1, 1), (1, n)), h)
        return np.asarray(out).T

    def simulate(
        self, x0: FloatArray, thrust_of_t: Callable[[float], FloatArray], t_end: float, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """Integrate from ``x0`` over [0, t_end] with RK4; thrust sampled at each step's midpoint.

        Returns (times, states). Used to re-check plans with a finer, independent integrator.
        """
        steps = max(1, int(np.ceil(t_end / dt - 1e-9)))
        h = t_end / steps
        times = np.linspace(0.0, t_end, steps + 1)
        thrusts = np.stack([np.asarray(thrust_of_t(t), dtype=float) for t in times[:-1] + 0.5 * h], axis=1)
        states = np.empty((steps + 1, N_STATES))
        states[0] = x0
        # the steps in one CasADi call (mapaccum of the RK4 step): ≈ 30× faster than a Python loop
        for k0 in range(0, steps, _CHUNK):
            n = min(_CHUNK, steps - k0)
            out = self._sequence(n)(states[k0], thrusts[:, k0:k0 + n], h)
            states[k0 + 1:k0 + n + 1] = np.asarray(out).T
        return times, states

    def _sequence(self, n: int) -> ca.Function:
        fn = self._sequences.get(n)
        if fn is None:
            fn = self._rk4.mapaccum("odin_rk4_seq", n, [0], [0])
            self._sequences[n] = fn
        return fn
