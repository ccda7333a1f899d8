"""The estimator's numeric view of the one vehicle model (odin_fc.model), built once with CasADi.

Nothing here re-states the dynamics: every expression is the model's own CasADi function
``odin_f`` (:func:`odin_fc.model.dynamics_function`), integrated with the model's
:func:`odin_fc.model.rk4_step` and differentiated by CasADi. Calls go through CasADi's buffer
interface into preallocated numpy arrays: a plain ``Function.__call__`` from Python costs about
ten times the evaluation itself, which matters at 50 Hz inside a 100x-real-time SITL.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from odin_fc.model import VehicleModel, rk4_step
from odin_fc.model.frames import down_in_body, surface_boundary, wrap_angle
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray


class BufferedFunction:
    """A CasADi function evaluated into fixed numpy arrays (no allocation, no DM conversion)."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        # CasADi stores matrices column-major: Fortran-ordered outputs read back naturally.
        self.outs = [np.zeros(fn.size_out(i), order="F") for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # stub wrong
        for i, o in enumerate(self.outs):
            flat = o.reshape(-1, order="F")  # a view: CasADi writes straight into ``o``
            self._buf.set_res(i, memoryview(flat))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: FloatArray | float) -> list[FloatArray]:
        """Evaluate; returns the output arrays (owned by this object: copy what you keep)."""
        for dst, src in zip(self.args, args, strict=True):
            dst[:] = src
        self._eval()
        return self.outs


def specific_force_expr(model: VehicleModel, x: ca.SX, gamma: ca.SX) -> ca.SX:
    """What a body-fixed accelerometer at the CG reads: a − g in body axes (m/s²).

    a = ν̇ + Ω × ν (inertial acceleration in body axes, ν̇ from the model), g = g Rᵀk.
    At rest and level the reading is (0, 0, −g): the accelerometer "feels" the support upwards.
    """
    xdot = model.f(x, gamma)
    nu, omega = x[6:9], x[9:12]
    down_body = ca.vertcat(*down_in_body(x[3], x[4]))
    return xdot[6:9] + ca.cross(omega, nu) - model.params.gravity * down_body


class EstimatorModel:
    """Process step with its Jacobian, and the accelerometer model with its Jacobian."""

    def __init__(self, model: VehicleModel | None = None) -> None:
        self.model = model or VehicleModel()
        x = ca.SX.sym("x", N_STATES)
        g = ca.SX.sym("gamma", N_THRUSTERS)
        h = ca.SX.sym("h")
        x_next = rk4_step(self.model.f, x, g, h)
        # Continuous-time Jacobian A = ∂f/∂x; the step's F = I + A h + (A h)²/2 is formed in numpy
        # (the Jacobian of the full RK4 step is ~8x more CasADi instructions for no useful gain).
        a = ca.densify(ca.jacobian(self.model.f(x, g), x))
        self.predict_fn = BufferedFunction(ca.Function("odin_ekf_predict", [x, g, h], [x_next, a]))
        acc = specific_force_expr(self.model, x, g)
        acc_jac = ca.densify(ca.jacobian(acc, x))
        self.accel_fn = BufferedFunction(ca.Function("odin_ekf_accel", [x, g], [acc, acc_jac]))
        # The tick's one call: the step with the water surface and the yaw wrapped, A at the start,
        # and the accelerometer model with its Jacobian at the predicted state (the update's rows).
        x_end = surface_boundary(x_next)
        x_end = ca.vertcat(x_end[0:5], wrap_angle(x_end[5]), x_end[6:12])
        acc_fn = ca.Function("acc", [x, g], [acc, acc_jac])
        acc_end, acc_jac_end = acc_fn(x_end, g)
        self.step_fn = BufferedFunction(
            ca.Function("odin_ekf_step", [x, g, h], [x_end, a, acc_end, acc_jac_end]))
        self._eye = np.eye(N_STATES)

    def predict(self, x: FloatArray, gamma: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
        """(x after ``h`` seconds of constant thrust, state-transition Jacobian F)."""
        x_next, a = self.predict_fn(x, gamma, h)
        ah = a * h
        return x_next.reshape(N_STATES).copy(), np.eye(N_STATES) + ah + 0.5 * (ah @ ah)

    def accel(self, x: FloatArray, gamma: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(predicted specific force (3,), its Jacobian (3 x 12))."""
        f, jac = self.accel_fn(x, gamma)
        return f.reshape(3).copy(), np.array(jac)

    def step(self, x: FloatArray, gamma: FloatArray, h: float
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """One prediction step in one CasADi call: (x after ``h`` s with the water surface applied
        and the yaw wrapped, F, the predicted specific force (3,), its Jacobian (3 x 12)); copies."""
        x_next, a, acc, jac = self.step_fn(x, gamma, h)
        ah = a * h
        return x_next.reshape(N_STATES).copy(), self._eye + ah + 0.5 * (ah @ ah), acc.reshape(3).copy(), \
            jac.copy()
