"""Fixed-step RK4 integration of the one vehicle model, with the water surface as a boundary.

The dynamics are ``odin_fc.model.dynamics`` (the same CasADi function the planner and the
estimator use); this module only chains ``n`` of the model's own ``rk4_step`` into one CasADi
function, because one call costs about the same as one step (the cost is call overhead), and adds
the surface (``odin_fc.model.frames.surface_boundary``, which the estimator uses too):

**Water surface.** The model has no surface. ODIN is positively buoyant (m g − ρgV = −3 N), so with
no thrust it rises, and at rest it floats at z = 0. After every substep the simulator clamps
z to ≥ 0 and, when the vehicle is at the surface, removes the upward (earth −z) part of its
velocity: ν ← ν − min(0, k·Rν)·Rᵀk. Attitude and rotation are left free. (No waves, no reduced
buoyancy when partly out of the water, no surface drag: a floor at z = 0.)
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from odin_fc.model.dynamics import dynamics_function, rk4_step
from odin_fc.model.frames import surface_boundary
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams, default_params


@lru_cache(maxsize=8)
def _chain(params: VehicleParams, n: int) -> ca.Function:
    f = dynamics_function(params)
    x0 = ca.SX.sym("x0", N_STATES)
    gammas = ca.SX.sym("gammas", N_THRUSTERS, n)
    h = ca.SX.sym("h")
    x = x0
    cols = []
    for j in range(n):
        x = surface_boundary(rk4_step(f, x, gammas[:, j], h))
        cols.append(x)
    return ca.Function(f"odin_rk4_chain{n}", [x0, gammas, h], [ca.horzcat(*cols)])


class Physics:
    """Integrates χ over one control period in ``substeps`` RK4 steps of ``h`` seconds each."""

    def __init__(self, params: VehicleParams | None, period: float, physics_dt: float) -> None:
        self.params = params or default_params()
        ratio = period / physics_dt
        substeps = round(ratio)
        if substeps < 1 or abs(ratio - substeps) > 1e-9:
            raise ValueError(
                f"physics_dt={physics_dt} s must divide the control period {period} s into whole substeps"
            )
        self.substeps = substeps
        self.h = period / substeps
        fn = _chain(self.params, substeps)
        # CasADi's buffer API evaluates straight from/to numpy memory: ~18 µs a call instead of
        # ~120 µs through the Python call path (argument conversion dominates a call).
        # A C-ordered (n, 8) array is the column-major (8, n) matrix CasADi expects, and likewise out.
        self._x = np.zeros(N_STATES)
        self._gammas = np.zeros((substeps, N_THRUSTERS))
        self._h = np.array([self.h])
        self._out = np.zeros((substeps, N_STATES))
        self._buf, self._eval = fn.buffer()
        # CasADi's typing stubs list a `size` argument its SWIG binding does not accept.
        bind_arg, bind_res = self._buf.set_arg, self._buf.set_res
        bind_arg(0, memoryview(self._x))  # type: ignore[call-arg, arg-type]
        bind_arg(1, memoryview(self._gammas.reshape(-1)))  # type: ignore[call-arg, arg-type]
        bind_arg(2, memoryview(self._h))  # type: ignore[call-arg, arg-type]
        bind_res(0, memoryview(self._out.reshape(-1)))  # type: ignore[call-arg, arg-type]

    def advance(self, x: FloatArray, gammas: FloatArray) -> FloatArray:
        """States after each substep (substeps x 12), from ``x`` with thrust ``gammas[j]`` (substeps x 8)
        held over substep j."""
        self._x[:] = x
        self._gammas[:] = gammas
        self._eval()
        return self._out.copy()
