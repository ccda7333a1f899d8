"""What a vehicle with given delivered-thrust bounds can do to rise: physics of the one model.

Used by the flight controller's failsafe (odin_fc.executor) and by the ground station, which
explains a campaign's unsafe outcomes with the same numbers (a vehicle that sinks at its best
ascent could not have been saved).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.model.thrusters import hold_wrench

#: Weight of the roll/pitch torque error (per N·m) against upward force (per N) in the best ascent.
ASCENT_TORQUE_WEIGHT = 10.0


def passive_vertical_force(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> float:
    """Net downward force (N, level vehicle) with every thruster commanded 0: buoyancy plus the stuck ones.

    Negative: the vehicle rises by buoyancy alone. A thruster whose bounds are a single value is stuck
    at it; the others deliver 0.
    """
    stuck = np.where(np.isclose(lo, hi), lo, 0.0)
    return float(vehicle.net_weight + np.asarray(vehicle.tcm)[2] @ stuck)


def best_ascent(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, float]:
    """Delivered thrusts (8) that push up hardest while keeping the hold's roll/pitch torque, and the
    net downward force (N, level) they leave (negative: the vehicle rises). An LP:
    maximise −heave − w·(|roll − roll_hold| + |pitch − pitch_hold|) within ``lo``, ``hi``."""
    tcm = np.asarray(vehicle.tcm, dtype=float)
    hold = hold_wrench(vehicle)
    n = N_THRUSTERS
    # variables [γ (8), e_roll, e_pitch]; e_k >= |torque_k − hold_k|
    cost = np.concatenate([tcm[2], [ASCENT_TORQUE_WEIGHT, ASCENT_TORQUE_WEIGHT]])
    rows, rhs = [], []
    for k, axis in enumerate((3, 4)):
        e = np.zeros(2)
        e[k] = -1.0
        rows.append(np.concatenate([tcm[axis], e]))
        rhs.append(hold[axis])
        rows.append(np.concatenate([-tcm[axis], e]))
        rhs.append(-hold[axis])
    box = [(float(lo[i]), float(hi[i])) for i in range(n)] + [(0.0, None), (0.0, None)]
    res = linprog(cost, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=box, method="highs")
    gamma = np.clip(np.asarray(res.x[:n], dtype=float), lo, hi) if res.status == 0 else np.where(
        np.isclose(lo, hi), lo, 0.0)
    return gamma, float(vehicle.net_weight + tcm[2] @ gamma)
