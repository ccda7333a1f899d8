"""What a vehicle with given delivered-thrust bounds can do to rise: physics of the one model.

Used by the flight controller's failsafe (odin_fc.executor) and by the ground station, which
explains a campaign's unsafe outcomes with the same numbers (a vehicle that sinks at its best
ascent could not have been saved).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import linprog

from odin_fc.model.dynamics import dynamics_function
from odin_fc.model.frames import down_in_body
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.model.thrusters import hold_wrench

#: Weight of the roll/pitch torque error (per N·m) against upward force (per N) in the best ascent.
ASCENT_TORQUE_WEIGHT = 10.0
#: Roll and pitch (deg) of the steady attitudes a tilted ascent may take (15° grid, 81 LPs, ≈ 0.25 s).
ASCENT_TILTS_DEG = np.arange(-60.0, 60.1, 15.0)


def passive_vertical_force(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> float:
    """Net downward force (N, level vehicle) with every thruster commanded 0: buoyancy plus the stuck ones.

    Negative: the vehicle rises by buoyancy alone. A thruster whose bounds are a single value is stuck
    at it; the others deliver 0.
    """
    stuck = np.where(np.isclose(lo, hi), lo, 0.0)
    return float(vehicle.net_weight + np.asarray(vehicle.tcm)[2] @ stuck)


def best_ascent(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, float]:
    """Delivered thrusts (8) for the failsafe ascent, and the net downward force (N, earth vertical)
    they leave (negative: the vehicle rises).

    The level ascent first (:func:`level_ascent`); when it sinks, the best steady tilted attitude
    (:func:`tilted_ascent`) if that rises or sinks less: a vehicle that surfaces rolled over is
    better than a level one that sinks (a thruster stuck pushing down, seen in the Monte Carlo).
    """
    gamma, net = level_ascent(vehicle, lo, hi)
    if net < 0.0:
        return gamma, net
    tilted = tilted_ascent(vehicle, lo, hi)
    if tilted is not None and tilted.net_n < net:
        return tilted.gamma, tilted.net_n
    return gamma, net


@dataclass(frozen=True)
class TiltedAscent:
    """A steady attitude at which the thrusts balance every roll and pitch torque, and its lift."""

    gamma: FloatArray  # delivered thrusts (8)
    roll: float  # rad
    pitch: float  # rad
    net_n: float  # net downward force along the earth's vertical (negative: rises)


def tilted_ascent(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> TiltedAscent | None:
    """The steady attitude (roll, pitch on a grid of ±60°) and thrusts within ``lo``, ``hi`` that
    rise fastest: per attitude an LP, minimise the earth-vertical force of thrust, weight and
    buoyancy with the thrusts' roll and pitch torques cancelling the restoring moment there (both
    from the model's own dynamics at rest). None if no attitude of the grid can be held."""
    tcm = np.asarray(vehicle.tcm, dtype=float)
    box = [(float(lo[i]), float(hi[i])) for i in range(N_THRUSTERS)]
    best: TiltedAscent | None = None
    for roll in np.radians(ASCENT_TILTS_DEG):
        for pitch in np.radians(ASCENT_TILTS_DEG):
            rest = _rest_wrench(vehicle, float(roll), float(pitch))
            down = np.asarray(down_in_body(float(roll), float(pitch)), dtype=float)
            res = linprog(down @ tcm[0:3], A_eq=tcm[3:5], b_eq=-rest[3:5], bounds=box, method="highs")
            if res.status != 0:
                continue
            gamma = np.clip(np.asarray(res.x, dtype=float), lo, hi)
            net = float(down @ (tcm[0:3] @ gamma + rest[0:3]))
            if best is None or net < best.net_n:
                best = TiltedAscent(gamma, float(roll), float(pitch), net)
    return best


def _rest_wrench(vehicle: VehicleParams, roll: float, pitch: float) -> FloatArray:
    """Body wrench of weight and buoyancy at rest at this attitude, thrusters off: M ⊙ ν̇ of the model."""
    key = vehicle.sha256
    f = _DYNAMICS.get(key)
    if f is None:
        f = _DYNAMICS[key] = dynamics_function(vehicle)
    x = np.zeros(N_STATES)
    x[2], x[3], x[4] = 1.0, roll, pitch  # submerged: away from the surface boundary
    accel = np.asarray(f(x, np.zeros(N_THRUSTERS)), dtype=float).ravel()[6:12]
    return np.concatenate([vehicle.mass_matrix_diag, vehicle.inertia_diag]) * accel


_DYNAMICS: dict[str, Any] = {}


def level_ascent(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> tuple[FloatArray, float]:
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
