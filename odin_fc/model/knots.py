"""Fly a plan's knots through the model: where piecewise-linear thrust takes the vehicle.

One definition for the ground station's check of a plan (``ground_station.planner.verify``) and the
flight controller's own prediction of where an uploaded plan ends (an uploaded plan carries its
knots only, not its trajectory).
"""

from __future__ import annotations

import numpy as np

from odin_fc.model.dynamics import VehicleModel
from odin_fc.model.params import FloatArray


def simulate_knots(model: VehicleModel, x0: FloatArray, knot_times: FloatArray, knot_thrusts: FloatArray,
                   dt: float) -> FloatArray:
    """Final state after applying the knots (thrust linear between them, steps where two share a
    time) from ``x0``, integrated with RK4 of step ``dt`` or less."""
    x = np.asarray(x0, dtype=float)
    for i in range(len(knot_times) - 1):
        t0, t1 = float(knot_times[i]), float(knot_times[i + 1])
        if t1 <= t0:
            continue
        a, b = knot_thrusts[i], knot_thrusts[i + 1]

        def thrust(t: float, t0: float = t0, t1: float = t1, a: FloatArray = a,
                   b: FloatArray = b) -> FloatArray:
            s = t / (t1 - t0)  # t from the segment's start
            return np.asarray((1 - s) * a + s * b, dtype=float)

        _, states = model.simulate(x, thrust, t1 - t0, dt)
        x = states[-1]
    return x
