"""The public reference values of shared/docs/odin-model.md ("Public reference values").

Every case uses the same code, solver settings and initial-guess strategy. Each plan is also
re-simulated with fine RK4 from its knots (the final-state error is asserted small).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from ground_station.planner import NoConvergenceError, PlanningError, PlanRequest, solve
from odin_fc.model import default_params

P = default_params()
X0 = np.zeros(12)
XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)
N = 1000

pytestmark = pytest.mark.slow


def _solve(criterion, **kw):
    res = solve(PlanRequest(criterion, X0, XT, n_intervals=N, **kw))
    assert res.success, res.status
    assert res.final_state_error < 0.02, res.final_state_error
    return res


def test_min_time_fully_actuated():
    res = _solve("min-time")
    assert res.duration <= 17.43 * 1.01


def test_min_time_thruster_3_failed():
    res = _solve("min-time", failed=(3,))
    assert res.duration <= 18.4164 * 1.01
    np.testing.assert_allclose(res.knot_thrusts[:, 2], 0.0, atol=1e-9)


@pytest.mark.parametrize(("c_t", "paper"), [(1.5, 211.9413), (2.0, 160.6891), (2.5, 151.5259)])
def test_min_consumption(c_t, paper):
    res = _solve("min-consumption", c_t=c_t)
    assert res.duration == pytest.approx(c_t * P.tmin_reference)
    assert res.consumption <= paper * 1.02  # within 2 %, or lower (and feasible: checked above)


@pytest.mark.parametrize(("c_t", "paper"), [(2.0, 173.8771), (2.5, 163.0436)])
def test_stpp2_min_consumption(c_t, paper):
    res = _solve("stpp-min-consumption", c_t=c_t, p=2)
    assert res.duration == pytest.approx(c_t * P.tmin_reference)
    assert res.consumption <= paper * 1.02
    # 3 arcs: 6 knots, equal pairs (constant arcs), junctions of 1.2 s between them
    assert res.knot_times.shape == (6,)
    np.testing.assert_allclose(res.knot_thrusts[0::2], res.knot_thrusts[1::2])
    np.testing.assert_allclose(res.knot_times[2::2] - res.knot_times[1:-1:2], P.junction_duration)


def test_pool_experiment_stpp2_thrusters_2_and_3_failed():
    res = _solve("stpp-min-consumption", c_t=1.75, p=2, failed=(2, 3))
    np.testing.assert_allclose(res.knot_thrusts[:, [1, 2]], 0.0, atol=1e-9)


def test_stpp_min_time_exceeds_full_min_time():
    res = _solve("stpp-min-time", p=2)
    assert 17.3 < res.duration < 30.0


def test_unreachable_t_with_a_failed_thruster_is_a_clear_error():
    # Thruster 3 failed: Tmin ≈ 18.42 s > T = 1.0 · 17.3083 s.
    with pytest.raises(PlanningError, match="unreachable"):
        solve(PlanRequest("min-consumption", X0, XT, failed=(3,), c_t=1.0, n_intervals=200))


@pytest.mark.parametrize("failed", [(1, 2, 6), (2, 5, 6)])
def test_min_time_with_only_two_diagonal_vertical_thrusters_reaches_the_target_within_tolerance(failed):
    # 4 and 8 left: equal roll and pitch torques. The exact target is locally infeasible on the
    # fine grid; the relaxed problem (final state within TERMINAL_RADIUS) gives a plan that the
    # independent re-simulation puts within the success tolerance.
    from ground_station.planner.api import FEASIBILITY_TOL
    from ground_station.planner.transcription import TERMINAL_RADIUS

    res = solve(PlanRequest("min-time", X0, XT, n_intervals=N, failed=failed))
    assert res.success, res.status
    assert "relaxed target" in res.status
    assert res.final_state_error <= TERMINAL_RADIUS * 1.05 < FEASIBILITY_TOL
    np.testing.assert_allclose(res.knot_thrusts[:, [i - 1 for i in failed]], 0.0, atol=1e-9)


def test_stpp_fixed_t_below_the_stpp_minimum_time_fails_with_that_minimum():
    # cT 1 (T = 17.308 s) is above the full problem's fully actuated minimum time on the paper's
    # grid but below STPP_2's (junctions cost time): no candidate converges, exactly or relaxed,
    # and the last resort, STPP_2 min time from the same starts, says which T it needs.
    with pytest.raises(NoConvergenceError) as info:
        solve(PlanRequest("stpp-min-consumption", X0, XT, p=2, c_t=1.0))
    msg = str(info.value)
    m = re.search(r"best STPP_2 plan found needs T ≥ ([0-9.]+) s > T = 17\.308 s", msg)
    exact = re.search(r"minimum time from the same starts: ([0-9.]+) s exactly", msg)
    assert m is not None and exact is not None, msg
    assert "not a certificate" in msg
    # the exact number is STPP_2's minimum time, the one an stpp-min-time request finds; the
    # headline is the smallest found (the relaxed ball may need a little less)
    res = _solve("stpp-min-time", p=2)
    assert float(exact.group(1)) == pytest.approx(res.duration, abs=2e-3)
    assert float(m.group(1)) <= float(exact.group(1))


def test_stpp_continuation_in_t_from_the_min_time_plan_reaches_the_fixed_t_optimum():
    # The last resort's second half, where it is checkable: fully actuated STPP_2 at cT 2, from
    # STPP_2's minimum-time plan (18.34 s) continued in T to 34.617 s, against the seeded search.
    from ground_station.planner import stpp
    from ground_station.planner.api import validate
    from odin_fc.model import thrust_bounds

    request = PlanRequest("stpp-min-consumption", X0, XT, p=2, c_t=2.0)
    x0, xT, _ = validate(request, P)
    lo, hi = thrust_bounds(P, ())
    policy = stpp.MultistartPolicy.for_request(request, homotopy=True)
    duration = 2.0 * P.tmin_reference
    stages: list[dict] = []
    sol, grid = stpp.from_min_time(P, 2, P.junction_duration, x0, xT, lo, hi, duration, policy, None,
                                   stages, "test")
    assert sol.success and not grid.relaxed
    assert sum(s["stage"].startswith("stpp time homotopy") for s in stages) == len(stpp.TIME_HOMOTOPY)
    assert sol.durations.sum() + 2 * P.junction_duration == pytest.approx(duration, abs=1e-6)
    seeded = stpp.multistart(stpp.problem(P, 2, P.junction_duration, "consumption"), x0, xT, lo, hi,
                             duration, policy, None, [])
    assert sol.objective <= seeded.objective * 1.005


@pytest.mark.timeout(900)
def test_stpp_last_resort_of_a_triple_failure_finishes_and_says_which_t_it_needs():
    # STPP_2 {1,2,6} at cT 1.5: the exact and relaxed fixed-T searches fail (docs/planner.md), so
    # the request reaches the last resort. Its min-time starts are far from feasible; with IPOPT's
    # default MUMPS settings one of them (relaxed grid, start 1) ran 162 iterations in 11 min and a
    # regeneration spent > 60 min in one start. With solver.FAR_START_OPTIONS (the Hessian
    # perturbation capped) every start ends within its iteration cap in seconds (≈ 37 s CPU for
    # the first searches, measured; then the widened relaxed search over seeded starts 5–16: 180 s
    # wall for this test at load 3–5): the request finishes, failed, with STPP_2's own minimum time.
    from dataclasses import replace

    from ground_station.planner import stpp
    from ground_station.planner.api import validate
    from ground_station.planner.solver import FAR_START_OPTIONS
    from odin_fc.model import thrust_bounds

    request = PlanRequest("stpp-min-consumption", X0, XT, failed=(1, 2, 6), p=2, c_t=1.5)
    x0, xT, _ = validate(request, P)
    lo, hi = thrust_bounds(P, (1, 2, 6))
    policy = replace(stpp.MultistartPolicy.for_request(request, homotopy=True, agree_stop=stpp.AGREE_STOP),
                     parallel=False, solver_options=FAR_START_OPTIONS)
    stages: list[dict] = []
    with pytest.raises(NoConvergenceError) as info:
        stpp.from_min_time(P, 2, P.junction_duration, x0, xT, lo, hi, 1.5 * P.tmin_reference, policy, None,
                           stages, "test")
    msg = str(info.value)
    m = re.search(r"needs T ≥ ([0-9.]+) s > T = 25\.962 s .*: ([0-9.]+) s with the final state within 0\.05",
                  msg)
    assert m is not None, msg
    # the relaxed STPP_2 minimum time T_min = Σξ + 2δ (measured 26.395 s; no exact candidate)
    assert float(m.group(1)) == float(m.group(2)) == pytest.approx(26.395, abs=1e-3)
    choice = [s for s in stages if s["stage"] == "multistart"]
    # exact (nothing), relaxed (26.395 s), then, the request failing, the widened relaxed search over
    # seeded starts 5–16, which finds nothing shorter (docs/planner.md, session 8)
    assert [c["converged"] > 0 for c in choice] == [False, True, True]
    assert choice[2]["starts"] == stpp.WIDE_STARTS - policy.n_starts
    wide = [s["t_min"] for s in stages if s.get("search", "").endswith("from seeded starts 5–16")]
    assert wide == [pytest.approx(26.395, abs=1e-3)]
    starts = [s for s in stages if s["stage"].startswith(("stpp start", "stpp homotopy"))]
    assert starts and all(s["iterations"] <= policy.start_iterations for s in starts)
