"""Per-thruster delivered-thrust bounds in the planner, the plan file and the replanners: a stuck
thruster is planned at its thrust at every knot (a disturbance the others cancel), a weak one
within its scaled bounds, and a stuck thrust the others cannot cancel is refused with a certificate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ground_station.link.transfer import prepare_upload
from ground_station.mission.replan import RolloutReplanner, StppReplanner, replan
from ground_station.planner import PlanningError, PlanRequest, solve
from ground_station.planner.api import unreachable, validate
from ground_station.planner_io import plan_command, plan_from_result
from odin_fc.model import VehicleModel, default_params
from odin_fc.model.thrusters import controllability, hold_capability, wrench_range
from odin_fc.plan import PlanError, load_plan, plan_from_dict, plan_to_dict, validate_plan

P = default_params()
TMIN, TMAX = np.asarray(P.thrust_min, float), np.asarray(P.thrust_max, float)
PLANS = Path(__file__).resolve().parents[1] / "plans"


def bounds_with(**pins: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Table II bounds with thrusters ``t3=(lo, hi)`` etc. replaced."""
    lo, hi = TMIN.copy(), TMAX.copy()
    for name, (a, b) in pins.items():
        i = int(name[1:]) - 1
        lo[i], hi[i] = a, b
    return lo, hi


def shooting_request(bounds, failed, xT=None) -> PlanRequest:
    target = np.zeros(12)
    target[:3] = (2.0, 1.5, 0.3) if xT is None else xT
    return PlanRequest(criterion="stpp-min-time", x0=np.zeros(12), xT=target, failed=failed, p=2,
                       transcription="shooting", n_starts=4, start_iterations=100, enough_converged=2,
                       thrust_bounds=(tuple(bounds[0]), tuple(bounds[1])))


def resimulated_error(plan) -> float:
    _, states = VehicleModel(P).simulate(plan.x0, plan.thrust_at, plan.duration, 0.01)
    return float(np.linalg.norm(states[-1] - plan.xT))


@pytest.mark.parametrize("stuck", [2.5, -2.0])
def test_a_stuck_thruster_is_planned_at_its_thrust_at_every_knot(stuck):
    bounds = bounds_with(t3=(stuck, stuck))
    result = solve(shooting_request(bounds, ()), P)
    assert result.success, result.status
    np.testing.assert_array_equal(result.knot_thrusts[:, 2], stuck)
    plan = plan_from_result(result, P, note="test")
    np.testing.assert_array_equal(plan.knot_thrusts[:, 2], stuck)
    # Not "failed" (held at 0 N): its knots are what it delivers (the flight controller's contract).
    assert plan.failed == () and plan.thrust_bounds is not None
    # The stuck thrust is part of the dynamics the plan was checked with: it still reaches the target.
    assert resimulated_error(plan) < 0.1
    # The same knots with the thruster at 0 N (what the old planner assumed) miss the target.
    dead = plan.knot_thrusts.copy()
    dead[:, 2] = 0.0

    def thrust(t: float) -> np.ndarray:
        return np.array([np.interp(t, plan.knot_times, dead[:, i]) for i in range(8)])

    _, states = VehicleModel(P).simulate(plan.x0, thrust, plan.duration, 0.01)
    assert np.linalg.norm(states[-1][:3] - plan.xT[:3]) > 0.3


def test_a_weak_thruster_stays_within_its_scaled_bounds():
    g = 0.5
    bounds = bounds_with(t6=(g * TMIN[5], g * TMAX[5]))
    result = solve(shooting_request(bounds, (), xT=(2.0, -1.0, 0.5)), P)
    assert result.success, result.status
    col = result.knot_thrusts[:, 5]
    assert np.all(col >= g * TMIN[5] - 1e-6) and np.all(col <= g * TMAX[5] + 1e-6)
    assert np.max(np.abs(col)) > 0.1  # it is used, not dropped
    plan = plan_from_result(result, P)
    assert resimulated_error(plan) < 0.1


def test_a_stuck_thrust_the_others_cannot_cancel_is_refused_with_a_certificate():
    bounds = bounds_with(t2=(-8.0, -8.0))
    assert hold_capability(P, (), bounds=bounds) == float("-inf")
    refusal = r"cannot cancel the forced thrust of thruster\(s\) \[2\].*LP certificate"
    with pytest.raises(PlanningError, match=refusal):
        validate(shooting_request(bounds, ()), P)
    # The same thruster dead is not refused (the survivors hold without it).
    validate(shooting_request(bounds_with(t2=(0.0, 0.0)), (2,)), P)
    # A failed thruster is held at 0 N: bounds that say otherwise contradict the request.
    with pytest.raises(PlanningError, match=r"failed thruster\(s\) \[2\] must have bounds \[0, 0\]"):
        validate(shooting_request(bounds, (2,)), P)


def test_a_fixed_wrench_is_an_unreachability_certificate_with_the_stuck_thrust_in_it():
    lo = np.zeros(8)
    lo[2] = 2.5  # every thruster dead but 3, which is stuck: the wrench is TCM[:, 2] · 2.5 whatever happens
    low, high = wrench_range(P, (), bounds=(lo, lo))
    np.testing.assert_allclose(low, high)
    assert np.max(np.abs(high)) > 1.0
    xT = np.zeros(12)
    xT[:3] = (-3.0, 2.0, 1.0)
    why = unreachable(P, np.zeros(12), xT, (1, 2, 4, 5, 6, 7, 8), 10.0, bounds=(lo, lo))
    assert why is not None and "fixed whatever the plan does" in why


def test_controllability_sees_the_stuck_thrust_as_a_disturbance():
    dead = controllability(P, (6,))
    stuck = controllability(P, (), bounds=bounds_with(t6=(4.0, 4.0)))  # not failed: it pushes 4 N
    assert dead.can_hold and not stuck.can_hold
    assert stuck.hold < 1.0


def test_request_bounds_are_validated():
    for bad, why in [((TMIN[:7], TMAX), "8 finite numbers"), ((TMAX, TMIN), "above max"),
                     (bounds_with(t1=(TMIN[0] - 1.0, 0.0)), "outside its Table II bounds")]:
        with pytest.raises(PlanningError, match=why):
            validate(shooting_request(bad, ()), P)


def test_plan_file_records_the_bounds_and_the_command_and_old_files_load(tmp_path):
    bounds = bounds_with(t3=(2.5, 2.5), t6=(0.0, 0.0))
    result = solve(shooting_request(bounds, (6,)), P)
    plan = plan_from_result(result, P)
    doc = plan_to_dict(plan)
    assert doc["thrust_bounds"]["min"][2] == 2.5 and doc["thrust_bounds"]["max"][2] == 2.5
    again = plan_from_dict(json.loads(json.dumps(doc)), P)
    np.testing.assert_array_equal(again.thrust_bounds[0], bounds[0])
    # The command that reproduces a plan carries the bounds.
    cmd = plan_command(shooting_request(bounds, (6,)))
    assert "--thrust-min" in cmd and "2.5" in cmd.split("--thrust-max")[0]
    # A knot outside the recorded bounds is rejected, naming the field.
    doc2 = plan_to_dict(plan)
    doc2["knots"]["thrust"][1][2] = 1.0
    del doc2["checksum"]
    with pytest.raises(PlanError, match="outside its bounds"):
        plan_from_dict(doc2, P)
    # A failed thruster must be at 0 N, with or without bounds.
    doc3 = plan_to_dict(plan)
    doc3["knots"]["thrust"][1][5] = 0.5
    doc3["thrust_bounds"]["max"][5] = 1.0
    del doc3["checksum"]
    with pytest.raises(PlanError, match="failed thruster 6 must be at 0 N"):
        plan_from_dict(doc3, P)
    # Every committed plan (written before the field existed) loads unchanged.
    for path in sorted(PLANS.glob("*.json")):
        assert load_plan(path).thrust_bounds is None


def test_upload_checks_the_float32_knots_against_the_bounds():
    bounds = bounds_with(t3=(2.5, 2.5))
    plan = plan_from_result(solve(shooting_request(bounds, ()), P), P)
    wire = prepare_upload(plan, P)
    assert wire.failed == ()
    np.testing.assert_allclose(wire.thrusts[:, 2], 2.5, rtol=1e-6)


@pytest.mark.parametrize("replanner", [StppReplanner, RolloutReplanner], ids=["stpp", "rollout"])
def test_replanners_plan_with_the_identified_bounds(replanner):
    state = np.zeros(12)
    state[:3] = (2.0, 1.0, 0.8)
    target = np.zeros(12)
    target[:3] = (5.0, 4.0, 1.0)
    bounds = bounds_with(t3=(-2.0, -2.0))
    result = replan(replanner(), state, target, (), P, bounds)
    plan = result.plan
    np.testing.assert_allclose(plan.knot_thrusts[:, 2], -2.0)
    assert plan.thrust_bounds is not None and result.bounds is not None
    assert "3: [-2.000, -2.000] N" in plan.note
    validate_plan(plan, P)
    assert resimulated_error(plan) < 0.3
