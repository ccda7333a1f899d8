"""The executor's view of identified thruster faults: bounds and plan checks.

One model of a faulty thruster everywhere (odin_fc.messages.ThrusterFault): delivered =
gain·command + bias in [thrust_min, thrust_max]. Here it becomes

- the per-thruster delivered-thrust bounds of the §2.5 hold test (stuck: fixed at its thrust, a
  disturbance the survivors must cancel; weak: scaled; dead, silent, unknown, THR_UNUSABLE: 0);
- the check that a plan respects them (a replanned plan holds a stuck thruster at its measured
  thrust and a weak one within its scaled bounds);
- (the failsafe's best ascent is vehicle physics: odin_fc.model.ascent).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from odin_fc.messages import ThrusterFault, ThrusterFaultKind
from odin_fc.model.ascent import best_ascent, passive_vertical_force
from odin_fc.model.params import FloatArray, VehicleParams
from odin_fc.plan import Plan

#: A plan's knot for a stuck thruster must be within this (N, plus 3σ of the estimate) of its thrust.
STUCK_PLAN_TOL = 0.3
#: Slack (N) on a weak thruster's scaled bounds for a plan's knots (float32 knots, rounding).
BOUND_PLAN_TOL = 0.05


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


def plan_conflict(plan: Plan, models: Mapping[int, ThrusterFault], pinned: Iterable[int],
                  clip_ns: float = 0.0) -> str:
    """Why ``plan`` cannot be flown with these faults ("" when it can).

    ``pinned`` (not usable at all) must be in the plan's failed set; a stuck thruster must be held at
    its measured thrust by the plan's knots (or be failed, if that thrust is about 0); a weak or
    phantom one must stay within its bounds, or (``clip_ns`` > 0) ask at most that impulse (N·s)
    beyond them over the plan (:func:`plan_excess`: what the allocator clips; a plan made for
    bounds a refinement has since moved by a fraction of a newton is still flyable).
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
            if clip_ns > 0.0 and plan_excess(plan, {i: f}, 0.0).get(i, 0.0) <= clip_ns:
                continue
            problems.append(f"thruster {i} ({f.kind.name.lower()}) delivers only "
                            f"[{f.thrust_min:.2f}, {f.thrust_max:.2f}] N but the plan asks "
                            f"[{float(col.min()):.2f}, {float(col.max()):.2f}] N")
    return "; ".join(problems)


def plan_excess(plan: Plan, models: Mapping[int, ThrusterFault], since: float, dt: float = 0.02
                ) -> dict[int, float]:
    """Per modelled thruster, the impulse (N·s) the rest of ``plan`` (from ``since`` s of playback)
    asks beyond what the model delivers, with the slack of :func:`plan_conflict`.

    What the allocator clips: a plan made for slightly different bounds, asking a fraction of a newton
    more than a refined identification delivers for a moment, has a small excess; one that relies on
    thrust the thruster no longer has, a large one.
    """
    t = np.arange(max(since, 0.0), plan.duration, dt)
    if t.size == 0:
        return {}
    times = np.asarray(plan.knot_times, dtype=float)
    knots = np.asarray(plan.knot_thrusts, dtype=float)
    failed = set(plan.failed)
    out = {}
    for i, f in sorted(models.items()):
        col = np.interp(t, times, knots[:, i - 1])
        if f.kind == ThrusterFaultKind.STUCK:
            sigma = f.bias_sigma if math.isfinite(f.bias_sigma) else 0.0
            lo = hi = f.bias
            tol = STUCK_PLAN_TOL + 3.0 * sigma
        elif f.commanded and i not in failed:
            lo, hi, tol = f.thrust_min, f.thrust_max, BOUND_PLAN_TOL
        else:
            continue
        over = np.maximum(np.maximum(col - hi, lo - col) - tol, 0.0)
        out[i] = float(over.sum() * dt)
    return out


__all__ = ["best_ascent", "fault_bounds", "passive_vertical_force", "plan_conflict", "plan_excess"]
