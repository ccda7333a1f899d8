"""Honest horizontal-force evidence between torque twins (odin_fc.health.phantom, PHAN_TWIN_FORCE).

A phantom on one of 1, 3, 5, 7 gives the same yaw torque whichever it is; the candidates differ
only in the direction of their horizontal force, and horizontal force is seen by the accelerometer
alone. The estimator cannot judge them: its horizontal velocity has no sensor, so it follows the
model it is driven with (the candidates' weighted mean), and its accelerometer innovation soon says
nothing, right model or wrong. What each candidate predicts for that innovation can still be worked
out: under "candidate k is the phantom", the true body velocity differs from the estimator's prior
by δν_k, and the innovation (in force units, M ⊙ accel) is expected to be::

    E_k[q_force] = ΔF_k + D′ · δν_k,    ΔF_k = TCM_force · (γ_k − γ_model)

with γ_k the thrust under candidate k's own model, γ_model the thrust the estimator was driven with,
D′ the drag's derivative at the estimate's speed (negative). δν_k is carried from tick to tick::

    δν_k ← δν_k + dt · (δν_k × Ω + (ΔF_k + D′ δν_k) / M)     (the step)
    δν_k ← δν_k − (posterior − prior velocity of the estimator)  (its correction)

(a sphere: one mass, so the Coriolis terms cancel in the specific force). Each candidate's
log-likelihood then adds −½ Σ w (q − E_k[q])² over surge and sway. Only the transient carries
information: once the velocities settle, every hypothesis predicts the same zero innovation. For
a 0.9 N bias that transient (the drag time constant M/D ≈ 7 s) is worth a likelihood ratio of
about 10 between the two opposite twins: enough to move the weights, rarely enough to decide.
"""

from __future__ import annotations

import numpy as np

from odin_fc.model.params import FloatArray, VehicleParams

#: Rows of the unexplained-wrench sample judged here: surge and sway (heave has the depth sensor).
ROWS = slice(0, 2)


class TwinForceBank:
    """Per candidate of one ambiguous phantom: its velocity offset δν and its log-likelihood."""

    def __init__(self, vehicle: VehicleParams, weights: FloatArray, candidates: list[int]) -> None:
        tcm = np.asarray(vehicle.tcm, dtype=float)
        self._force = tcm[0:3]  # 3 x 8
        self._mass = np.asarray(vehicle.mass_matrix_diag, dtype=float)
        self._lin = np.asarray(vehicle.linear_drag_linear, dtype=float)  # N/(m/s), negative
        self._cub = np.asarray(vehicle.linear_drag_cubic, dtype=float)
        self._w = np.asarray(weights, dtype=float)[ROWS]
        self.dv: dict[int, FloatArray] = {k: np.zeros(3) for k in candidates}
        self.logl: dict[int, float] = dict.fromkeys(candidates, 0.0)

    def step(self, dt: float, nu: FloatArray, omega: FloatArray, q_force: FloatArray,
             thrusts: dict[int, FloatArray], modelled: FloatArray, velocity_correction: FloatArray) -> None:
        """One estimator tick: propagate every δν_k over ``dt`` with candidate k's thrust
        ``thrusts[k]`` against the estimator's ``modelled`` one, score the sample ``q_force`` (M ⊙
        accel innovation), then take out the estimator's own velocity correction."""
        slope = self._lin + 3.0 * self._cub * nu * nu  # ∂drag/∂ν per axis at the estimate's speed
        for k, dv in self.dv.items():
            d_force = self._force @ (thrusts[k] - modelled)
            dv += dt * (np.cross(dv, omega) + (d_force + slope * dv) / self._mass)
            r = (q_force - d_force - slope * dv)[ROWS]
            self.logl[k] -= 0.5 * float(np.dot(self._w * r, r))
            dv -= velocity_correction

    def shift(self, dv_estimate: FloatArray) -> None:
        """The estimate's body velocity was moved by ``dv_estimate`` outside the filter (the dead
        reckoning redone): every offset to the truth moves the other way."""
        for dv in self.dv.values():
            dv -= dv_estimate
