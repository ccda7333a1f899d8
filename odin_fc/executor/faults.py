"""The executor's view of identified thruster faults: bounds, plan checks, and the best ascent.

One model of a faulty thruster everywhere (odin_fc.messages.ThrusterFault): delivered =
gain·command + bias in [thrust_min, thrust_max]. Here it becomes

- the per-thruster delivered-thrust bounds of the §2.5 hold test (stuck: fixed at its thrust, a
  disturbance the survivors must cancel; weak: scaled; dead, silent, unknown, THR_UNUSABLE: 0);
- the check that a plan respects them (a replanned plan holds a stuck thruster at its measured
  thrust and a weak one within its scaled bounds);
- the failsafe's best ascent when the survivors cannot hold against a stuck thrust.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np
from scipy.optimize import linprog

from odin_fc.messages import ThrusterFault, ThrusterFaultKind
from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.plan import Plan

#: A plan's knot for a stuck thruster must be within this (N, plus 3σ of the estimate) of its thrust.
STUCK_PLAN_TOL = 0.3
#: Slack (N) on a weak thruster's scaled bounds for a plan's knots (float32 knots, rounding).
BOUND_PLAN_TOL = 0.05
#: Weight of the roll/pitch torque error (per N·m) against upward force (per N) in the best ascent.
ASCENT_TORQUE_WEIGHT = 10.0


def fault_bounds(vehicle: VehicleParams, models: Mapping[int, ThrusterFault], pinned: Iterable[int]
                 ) -> tuple[FloatArray, FloatArray]:
    """Delivered-thrust bounds (8, 8): Table II, ``pinned`` thrusters at 0, identified ones their model's."""
    lo = np.array(vehicle.thrust_min, dtype=float)
    hi = np.array(vehicle.thrust_max, dtype=float)
    for i in pinned:
        lo[i - 1] = hi[i - 1] = 0.0
    for i, f in models.items():
        if f.kind == ThrusterFaultKind.STUCK or f.commanded:
            lo[i - 1], hi[i - 1] = f.thrust_min, f.thrust_max
        else:
            lo[i - 1] = hi[i - 1] = 0.0
    return lo, hi


def plan_conflict(plan: Plan, models: Mapping[int, ThrusterFault], pinned: Iterable[int]) -> str:
    """Why ``plan`` cannot be flown with these faults ("" when it can).

    ``pinned`` (not usable at all) must be in the plan's failed set; a stuck thruster must be held at
    its measured thrust by the plan's knots (or be failed, if that thrust is about 0); a weak or
    phantom one must stay within its bounds.
    """
    failed = set(plan.failed)
    problems = []
    missing = sorted(set(pinned) - failed)
    if missing:
        problems.append(f"the plan uses thruster(s) {missing} which are unusable "
                        f"(plan assumes failed: {list(plan.failed) or 'none'})")
    knots = np.asarray(plan.knot_thrusts, dtype=float)
    for i, f in sorted(models.items()):
        col = knots[:, i - 1]
        if f.kind == ThrusterFaultKind.STUCK:
            sigma = f.bias_sigma if math.isfinite(f.bias_sigma) else 0.0
            tol = STUCK_PLAN_TOL + 3.0 * sigma
            if i in failed and abs(f.bias) <= tol:
                continue
            worst = float(np.max(np.abs(col - f.bias)))
            if i in failed or worst > tol:
                how = "assumes it failed (0 N)" if i in failed else f"asks up to {worst:.2f} N off it"
                problems.append(f"thruster {i} is stuck at {f.bias:.2f} N but the plan {how}")
        elif f.commanded and i not in failed and (np.any(col < f.thrust_min - BOUND_PLAN_TOL)
                                                  or np.any(col > f.thrust_max + BOUND_PLAN_TOL)):
            problems.append(f"thruster {i} ({f.kind.name.lower()}) delivers only "
                            f"[{f.thrust_min:.2f}, {f.thrust_max:.2f}] N but the plan asks "
                            f"[{float(col.min()):.2f}, {float(col.max()):.2f}] N")
    return "; ".join(problems)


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
    from odin_fc.model import hold_wrench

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
