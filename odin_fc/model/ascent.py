"""What a vehicle with given delivered-thrust bounds can do to rise: physics of the one model.

Used by the flight controller's failsafe (odin_fc.executor) and by the ground station, which
explains a campaign's unsafe outcomes with the same numbers (a vehicle that sinks at its best
ascent could not have been saved).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from odin_fc.model.dynamics import VehicleModel, dynamics_function
from odin_fc.model.frames import down_in_body
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.model.thrusters import hold_wrench, linprog

#: Weight of the roll/pitch torque error (per N·m) against upward force (per N) in the best ascent.
ASCENT_TORQUE_WEIGHT = 10.0
#: Roll and pitch (deg) of the steady attitudes a tilted ascent may take (15° grid, 81 LPs, ≈ 0.25 s).
ASCENT_TILTS_DEG = np.arange(-60.0, 60.1, 15.0)
#: Each candidate ascent is flown in the model for this long (s) from the vehicle's state, and the
#: one that climbs most is taken: without attitude control the vehicle settles wherever the constant
#: thrust and the restoring moment balance, which need not be the LP's grid attitude. (R00131 of the
#: seed-1216 campaign: the LP's best, rolled and pitched 60°, settled at −20°/37° and sank 1 m a
#: minute; other candidates climb 14 m a minute.) One rollout costs about 4 ms.
ASCENT_ROLLOUT_S = 60.0
ASCENT_ROLLOUT_DT = 0.05
#: A level ascent is kept when its rollout climbs at least this much (m) over ASCENT_ROLLOUT_S.
ASCENT_LEVEL_MIN_CLIMB_M = 0.05
#: Start of the rollouts when the vehicle's state is not known: at rest, level, this deep (m).
ASCENT_ROLLOUT_DEPTH = 5.0


def passive_vertical_force(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> float:
    """Net downward force (N, level vehicle) with every thruster commanded 0: buoyancy plus the stuck ones.

    Negative: the vehicle rises by buoyancy alone. A thruster whose bounds are a single value is stuck
    at it; the others deliver 0.
    """
    stuck = np.where(np.isclose(lo, hi), lo, 0.0)
    return float(vehicle.net_weight + np.asarray(vehicle.tcm)[2] @ stuck)


def best_ascent(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray,
                start: FloatArray | None = None) -> tuple[FloatArray, float]:
    """Delivered thrusts (8) for the failsafe ascent, and the net downward force (N, earth vertical)
    they leave at the attitude the vehicle settles at (negative: the vehicle rises).

    The level ascent (:func:`level_ascent`) when it climbs; else the candidate that climbs most
    when each is flown in the model from ``start`` (the vehicle's state; None: at rest, level) for
    ASCENT_ROLLOUT_S: the level one and the steady tilted attitudes of the grid
    (:func:`tilted_candidates`). A vehicle that surfaces rolled over is better than a level one
    that sinks (a thruster stuck pushing down, seen in the Monte Carlo).
    """
    x0 = _rollout_start(start)
    gamma, _ = level_ascent(vehicle, lo, hi)
    climb, end = _rollout(vehicle, gamma, x0)
    if climb < ASCENT_LEVEL_MIN_CLIMB_M:
        for tilted in tilted_candidates(vehicle, lo, hi):
            c, e = _rollout(vehicle, tilted.gamma, x0)
            if c > climb:
                gamma, climb, end = tilted.gamma, c, e
    return gamma, settled_net_force(vehicle, gamma, float(end[3]), float(end[4]))


def settled_net_force(vehicle: VehicleParams, gamma: FloatArray, roll: float, pitch: float) -> float:
    """Net downward force (N, earth vertical) of thrusts ``gamma``, weight and buoyancy at this attitude."""
    tcm = np.asarray(vehicle.tcm, dtype=float)
    down = np.asarray(down_in_body(roll, pitch), dtype=float)
    return float(down @ (tcm[0:3] @ gamma + _rest_wrench(vehicle, roll, pitch)[0:3]))


def _rollout_start(start: FloatArray | None) -> FloatArray:
    x0 = np.zeros(N_STATES)
    if start is None:
        x0[2] = ASCENT_ROLLOUT_DEPTH
    else:
        x0[:] = np.asarray(start, dtype=float)
        x0[0:2] = 0.0  # where it is in the horizontal plane does not matter
    return x0


def _rollout(vehicle: VehicleParams, gamma: FloatArray, x0: FloatArray) -> tuple[float, FloatArray]:
    """Climb (m, positive: up) of the model over ASCENT_ROLLOUT_S at constant ``gamma``, and the end state."""
    model = _MODELS.get(vehicle.sha256)
    if model is None:
        model = _MODELS[vehicle.sha256] = VehicleModel(vehicle)
    g = np.asarray(gamma, dtype=float)
    _, states = model.simulate(x0, lambda _t: g, ASCENT_ROLLOUT_S, ASCENT_ROLLOUT_DT)
    return float(x0[2] - states[-1, 2]), states[-1]


_MODELS: dict[str, VehicleModel] = {}


@dataclass(frozen=True)
class TiltedAscent:
    """A steady attitude at which the thrusts balance every roll and pitch torque, and its lift."""

    gamma: FloatArray  # delivered thrusts (8)
    roll: float  # rad
    pitch: float  # rad
    net_n: float  # net downward force along the earth's vertical (negative: rises)


def tilted_candidates(vehicle: VehicleParams, lo: FloatArray, hi: FloatArray) -> list[TiltedAscent]:
    """Per steady attitude (roll, pitch on a grid of ±60°) that can be held, the thrusts within
    ``lo``, ``hi`` that rise fastest there: an LP, minimise the earth-vertical force of thrust,
    weight and buoyancy with the thrusts' roll and pitch torques cancelling the restoring moment
    there (both from the model's own dynamics at rest)."""
    tcm = np.asarray(vehicle.tcm, dtype=float)
    box = [(float(lo[i]), float(hi[i])) for i in range(N_THRUSTERS)]
    found: list[TiltedAscent] = []
    for roll in np.radians(ASCENT_TILTS_DEG):
        for pitch in np.radians(ASCENT_TILTS_DEG):
            rest = _rest_wrench(vehicle, float(roll), float(pitch))
            down = np.asarray(down_in_body(float(roll), float(pitch)), dtype=float)
            res = linprog(down @ tcm[0:3], A_eq=tcm[3:5], b_eq=-rest[3:5], bounds=box, method="highs")
            if res.status != 0:
                continue
            gamma = np.clip(np.asarray(res.x, dtype=float), lo, hi)
            net = float(down @ (tcm[0:3] @ gamma + rest[0:3]))
            found.append(TiltedAscent(gamma, float(roll), float(pitch), net))
    return found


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
