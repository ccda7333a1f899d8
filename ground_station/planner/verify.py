"""Independent checks of a plan: fine RK4 re-simulation of the knots, exact consumption.

The re-simulation uses :meth:`odin_fc.model.VehicleModel.simulate` (classical RK4, thrust
sampled at each step's midpoint) on each segment between consecutive knot times, so a jump
in thrust always falls on a step boundary and a constant segment is integrated exactly as
the vehicle applies it. It shares nothing with the transcription but the model itself.
"""

from __future__ import annotations

import numpy as np

from odin_fc.model import VehicleModel, VehicleParams
from odin_fc.model.knots import simulate_knots

#: Largest RK4 step of the re-simulation, seconds.
FINE_DT = 0.005


def thrust_at(knot_times: np.ndarray, knot_thrusts: np.ndarray, t: float) -> np.ndarray:
    """Thrust at time t by the knots' rule (linear between knots, later knot wins at a jump)."""
    i = int(np.searchsorted(knot_times, t, side="right")) - 1
    i = min(max(i, 0), len(knot_times) - 2)
    t0, t1 = knot_times[i], knot_times[i + 1]
    if t1 <= t0:
        return knot_thrusts[i + 1].copy()
    s = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
    return (1 - s) * knot_thrusts[i] + s * knot_thrusts[i + 1]


def resimulate(model: VehicleModel, x0: np.ndarray, knot_times: np.ndarray, knot_thrusts: np.ndarray,
               dt: float = FINE_DT) -> np.ndarray:
    """Final state after applying the knots from x0, integrated with fine RK4."""
    return simulate_knots(model, x0, knot_times, knot_thrusts, dt)


def consumption(params: VehicleParams, knot_times: np.ndarray, knot_thrusts: np.ndarray) -> float:
    """∫ Σ Amps(γ_i(t)) dt in A·s, exact for piecewise-linear thrust (zero crossings split)."""
    dt = np.diff(knot_times)[:, None]
    a, b = knot_thrusts[:-1], knot_thrusts[1:]
    cn, cp = params.current_per_newton_negative, params.current_per_newton_positive

    def amps(g: np.ndarray) -> np.ndarray:
        return np.where(g < 0, -cn * g, cp * g)

    same = a * b >= 0
    mid = amps(0.5 * (a + b))
    with np.errstate(divide="ignore", invalid="ignore"):
        s0 = np.where(same, 0.0, a / (a - b))
    cross = 0.5 * (s0 * amps(a) + (1 - s0) * amps(b))
    return float(np.sum(dt * np.where(same, mid, cross)))


def grid_knots(times: np.ndarray, thrust: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two knots per interval for a piecewise-constant grid control: (t_k, γ_k), (t_{k+1}, γ_k)."""
    n = thrust.shape[0]
    kt = np.empty(2 * n)
    kt[0::2] = times[:-1]
    kt[1::2] = times[1:]
    return kt, np.repeat(thrust, 2, axis=0)
