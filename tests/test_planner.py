"""Planner: API, input errors, feasibility and bounds on small grids (quick)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ground_station.planner import PlanningError, PlanRequest, solve, verify
from ground_station.planner.blocknlp import BlockNLP
from odin_fc.model import VehicleModel, default_params, thrust_bounds

P = default_params()
XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)
X0 = np.zeros(12)


def _req(**kw):
    base = {"criterion": "min-time", "x0": X0, "xT": XT, "n_intervals": 60}
    base.update(kw)
    return PlanRequest(**base)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"criterion": "fastest"}, "unknown criterion"),
        ({"x0": np.zeros(11)}, "x0 must be 12"),
        ({"xT": np.full(12, np.nan)}, "xT must be 12 finite"),
        ({"failed": (9,)}, "thruster numbers must be 1..8"),
        ({"failed": tuple(range(1, 9))}, "unreachable: .* no force or moment"),
        ({"criterion": "min-consumption"}, "needs c_t"),
        ({"criterion": "min-consumption", "c_t": 0.9}, "below 1"),
        ({"criterion": "stpp-min-consumption", "c_t": 0.5}, "below 1"),
        ({"criterion": "stpp-min-consumption", "c_t": 1.0, "p": 20}, "no time for the arcs"),
        ({"criterion": "stpp-min-time", "p": -1}, "p \\(number of switching times\\)"),
        ({"criterion": "stpp-min-time", "junction": -1.0}, "junction must be a positive"),
        ({"n_intervals": 3}, "n_intervals"),
        ({"x0": np.array([0, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, 0.0])}, "pitch"),
    ],
)
def test_bad_requests_raise_planning_error_saying_why(kwargs, match):
    with pytest.raises(PlanningError, match=match):
        solve(_req(**kwargs))


def test_unreachable_message_names_the_failed_thrusters_and_the_certificate():
    with pytest.raises(PlanningError) as info:
        solve(_req(criterion="min-consumption", c_t=2.0, failed=tuple(range(1, 9))))
    text = str(info.value)
    assert "[1, 2, 3, 4, 5, 6, 7, 8]" in text and "unreachable" in text and "LP" in text


def test_the_section_2_5_test_refuses_nothing():
    # {1,3} fails the §2.5 pure-direction test, yet no certificate says the target is unreachable:
    # validation passes and the request goes to the solver (which is what decides).
    from ground_station.planner import validate
    from odin_fc.model import controllability

    assert not controllability(P, (1, 3)).controllable
    for failed in [(1, 3), (2, 4), (1, 2, 6), (2, 5, 6), (4, 5, 8), (6, 7, 8), (1, 2, 3, 4, 5, 6, 7)]:
        assert validate(_req(failed=failed), P)[2] == failed


def test_the_unforced_motion_certificate_does_not_refuse_a_target_on_it():
    # All thrusters failed, but the target is where the unforced motion goes: no certificate.
    from ground_station.planner.api import unreachable

    model = VehicleModel(P)
    x = np.zeros(12)
    for _ in range(100):
        x = model.rk4_step(x, np.zeros(8), 0.05)
    assert unreachable(P, np.zeros(12), x, tuple(range(1, 9)), 5.0) is None
    assert unreachable(P, np.zeros(12), XT, tuple(range(1, 9)), 5.0) is not None
    assert unreachable(P, np.zeros(12), XT, (1, 2, 3, 4, 5, 6, 7), None) is None  # thruster 8 is left


def _check_plan(res, x0, failed=()):
    assert res.success, res.status
    assert res.final_state_error < 0.1
    lo, hi = thrust_bounds(P, failed)
    assert np.all(res.knot_thrusts >= lo - 1e-6) and np.all(res.knot_thrusts <= hi + 1e-6)
    for i in failed:
        np.testing.assert_allclose(res.knot_thrusts[:, i - 1], 0.0, atol=1e-9)
    np.testing.assert_allclose(res.states[0], x0, atol=1e-9)
    np.testing.assert_allclose(res.states[-1], XT, atol=1e-6)
    assert res.times.shape == (res.states.shape[0],)
    assert res.knot_times[0] == 0.0 and res.knot_times[-1] == pytest.approx(res.duration)
    assert np.all(np.diff(res.knot_times) >= -1e-12)
    assert res.n_variables > 0 and res.iterations > 0 and res.stages


def test_min_time_coarse_grid_is_feasible_and_piecewise_constant():
    events = []
    res = solve(_req(), progress=events.append)
    _check_plan(res, X0)
    assert 16.5 < res.duration < 18.5
    # two knots per interval, equal values: a piecewise-constant plan, not smoothed
    assert res.knot_times.shape == (2 * 60,)
    np.testing.assert_array_equal(res.knot_thrusts[0::2], res.knot_thrusts[1::2])
    assert res.consumption == pytest.approx(verify.consumption(P, res.knot_times, res.knot_thrusts))
    assert events and {"stage", "iteration", "objective", "inf_pr"} <= set(events[0])
    assert any(e["stage"].startswith("coarse start") for e in events)


def test_min_time_with_a_failed_thruster_keeps_it_at_zero():
    res = solve(_req(failed=(3,)))
    _check_plan(res, X0, failed=(3,))
    assert res.duration > 17.0


def test_min_time_from_a_moving_initial_state():
    x0 = np.array([0.0, 0.0, 0.0, 0.05, -0.05, 0.2, 0.3, -0.2, 0.1, 0.1, 0.05, -0.1])
    res = solve(_req(x0=x0))
    _check_plan(res, x0)


def test_min_consumption_coarse_grid():
    res = solve(_req(criterion="min-consumption", c_t=2.0, n_intervals=150))
    _check_plan(res, X0)
    assert res.duration == pytest.approx(2.0 * P.tmin_reference)
    assert 140.0 < res.consumption < 185.0


def test_resimulation_catches_a_wrong_plan():
    # The same knots applied from a different initial state must miss the target.
    res = solve(_req())
    model = VehicleModel(P)
    moved = verify.resimulate(model, X0 + np.eye(12)[0], res.knot_times, res.knot_thrusts)
    assert np.linalg.norm(moved - XT) > 0.5


def test_exact_consumption_of_a_ramp_through_zero():
    times = np.array([0.0, 2.0])
    thrusts = np.zeros((2, 8))
    thrusts[:, 0] = [4.0, -8.0]  # crosses zero at t = 2/3
    exact = verify.consumption(P, times, thrusts)
    t = np.linspace(0.0, 2.0, 200001)
    g = np.interp(t, times, thrusts[:, 0])
    quad = np.trapezoid(P.current(g), t)
    assert exact == pytest.approx(quad, rel=1e-6)


def test_thrust_at_follows_the_later_knot_at_a_jump():
    kt = np.array([0.0, 1.0, 1.0, 2.0])
    kg = np.array([[1.0] * 8, [1.0] * 8, [3.0] * 8, [3.0] * 8])
    assert verify.thrust_at(kt, kg, 0.5)[0] == 1.0
    assert verify.thrust_at(kt, kg, 1.0)[0] == 3.0
    assert verify.thrust_at(kt, kg, 1.5)[0] == 3.0


def test_block_nlp_derivatives_match_casadi():
    import casadi as ca

    nlp = BlockNLP(5)
    idx = np.array([[0, 1, 2], [2, 3, 4]])
    nlp.add_constraints("c", lambda z, c: ca.vertcat(z[0] * z[1] ** 2 + c[0], ca.sin(z[2]) * z[0]), 3, idx,
                        np.array([[1.0, 2.0]]))
    nlp.add_objective("o", lambda z, c: z[0] ** 2 * z[1], 2, np.array([[0, 4], [4, 1]]))
    fns = nlp.functions()
    w = ca.MX.sym("w", 5)
    g_ref = ca.vertcat(w[0] * w[1] ** 2 + 1, ca.sin(w[2]) * w[0], w[2] * w[3] ** 2 + 2, ca.sin(w[4]) * w[2])
    f_ref = w[0] ** 2 * w[4] + w[4] ** 2 * w[1]
    lam = ca.MX.sym("lam", 4)
    lf = ca.MX.sym("lf")
    h_ref = ca.triu(ca.hessian(lf * f_ref + ca.dot(lam, g_ref), w)[0])
    ref = ca.Function("ref", [w, lf, lam],
                      [f_ref, ca.gradient(f_ref, w), g_ref, ca.jacobian(g_ref, w), h_ref])
    rng = np.random.default_rng(0)
    wv, lv, lfv = rng.normal(size=5), rng.normal(size=4), 0.7
    f0, gr, g0, j0, h0 = (np.array(ca.densify(v)) for v in ref(wv, lfv, lv))
    f1, gr1 = (np.array(ca.densify(v)) for v in fns["grad_f"](wv, []))
    g1, j1 = (np.array(ca.densify(v)) for v in fns["jac_g"](wv, []))
    h1 = np.array(ca.densify(fns["hess_lag"](wv, [], lfv, lv)))
    np.testing.assert_allclose(f1, f0)
    np.testing.assert_allclose(gr1, gr)
    np.testing.assert_allclose(g1, g0)
    np.testing.assert_allclose(j1, j0)
    np.testing.assert_allclose(h1, h0, atol=1e-12)


def test_stpp2_min_time_quick():
    res = solve(PlanRequest("stpp-min-time", X0, XT, p=2))
    _check_plan(res, X0)
    assert res.knot_times.shape == (6,)
    np.testing.assert_allclose(res.knot_thrusts[0::2], res.knot_thrusts[1::2])
    np.testing.assert_allclose(res.knot_times[2::2] - res.knot_times[1:-1:2], P.junction_duration)
    assert 17.3 < res.duration < 30.0


def test_grid_that_passes_scales_with_the_rk2_error_order():
    from ground_station.planner.api import FEASIBILITY_TOL, grid_that_passes

    # error 8× the tolerance at N = 100: h² scaling needs N·√16 = 400 for half the tolerance
    assert grid_that_passes(100, 8 * FEASIBILITY_TOL) == 400
    # barely failing: at least the next multiple of 50 above N·√2
    assert grid_that_passes(100, 1.01 * FEASIBILITY_TOL) == 150
    # a passing error never asks for a coarser grid than the one used
    assert grid_that_passes(1000, 0.0) == 1000


def test_homotopy_box_moves_every_reduced_thruster_from_healthy_to_requested():
    from ground_station.planner.transcription import homotopy_box, reduced_thrusters

    full_lo, full_hi = np.array([-10.0, -10.0, -10.0]), np.array([5.0, 5.0, 5.0])
    lo = np.array([0.0, 2.0, -10.0])  # failed, stuck at 2 N, healthy
    hi = np.array([0.0, 2.0, 5.0])
    assert reduced_thrusters(full_lo, full_hi, lo, hi).tolist() == [True, True, False]
    l1, h1 = homotopy_box(full_lo, full_hi, lo, hi, 1.0)
    assert l1.tolist() == full_lo.tolist() and h1.tolist() == full_hi.tolist()
    l0, h0 = homotopy_box(full_lo, full_hi, lo, hi, 0.0)
    assert l0.tolist() == lo.tolist() and h0.tolist() == hi.tolist()
    lh, hh = homotopy_box(full_lo, full_hi, lo, hi, 0.5)
    assert lh.tolist() == [-5.0, -4.0, -10.0] and hh.tolist() == [2.5, 3.5, 5.0]


def test_relaxed_layout_frees_the_final_state_and_pins_a_copy_of_the_target():
    from ground_station.planner.transcription import TERMINAL_RADIUS, Layout, bounds, full_problem, g_bounds

    exact, relaxed = Layout(10, False), Layout(10, False, relaxed=True)
    assert relaxed.size == exact.size + 12
    lo, hi = thrust_bounds(P, ())
    lbw, ubw = bounds(relaxed, X0, XT, lo, hi, (0.01, 1.0))
    np.testing.assert_array_equal(lbw[relaxed.target()], XT)
    np.testing.assert_array_equal(ubw[relaxed.target()], XT)
    free = np.delete(relaxed.x(10), 4)  # the pitch keeps its Euler-singularity bound
    assert np.all(np.isinf(lbw[free])) and np.all(np.isinf(ubw[free]))
    _, nlp = full_problem(P, 10, "time", relaxed=True)
    lbg, ubg = g_bounds(relaxed, nlp.n_g)
    assert lbg[-1] == -np.inf and ubg[-1] == pytest.approx(TERMINAL_RADIUS ** 2)
    assert not np.any(lbg[:-1]) and not np.any(ubg[:-1])
    # the ball row is ‖x_N − χT‖²: zero on the target, r² at distance r
    w = relaxed.pack(np.zeros((11, 12)), np.zeros((10, 8)), 0.1)
    w[relaxed.target()] = XT
    w[relaxed.x(10)] = XT + TERMINAL_RADIUS * np.eye(12)[3]
    fns = nlp.functions()
    g = np.asarray(ca.Function("g", [fns["w"]], [fns["g"]])(w)).ravel()
    assert g[-1] == pytest.approx(TERMINAL_RADIUS ** 2)


def test_stretched_stpp_plan_scales_the_arcs_to_the_new_t_and_keeps_the_node_states():
    from ground_station.planner.stpp import REFERENCE_GRID, StppLayout, StppSolution, stretched

    lay = StppLayout(2, False, REFERENCE_GRID)
    xi = np.array([3.0, 5.0, 2.0])
    states = np.arange(lay.n_nodes * 12, dtype=float).reshape(lay.n_nodes, 12)
    sol = StppSolution(success=True, status="ok", n_variables=lay.size, times=lay.node_times(xi, 1.2),
                       states=states, knot_times=np.zeros(0), knot_thrusts=np.zeros((0, 8)),
                       durations=xi, levels=np.zeros((3, 8)))
    longer = stretched(sol, lay, 22.4, 1.2)
    # the arcs keep their proportions and fill T − 2δ; the junctions keep δ
    np.testing.assert_allclose(longer.durations, xi * 2.0)
    assert longer.times[-1] == pytest.approx(22.4)
    np.testing.assert_allclose(np.diff(longer.times[lay.junction_steps[0][[0, -1]]]),
                               np.diff(sol.times[lay.junction_steps[0][[0, -1]]]))
    np.testing.assert_array_equal(longer.states, states)
    np.testing.assert_array_equal(sol.durations, xi)  # the original is untouched


def test_only_the_stpp_last_resort_solves_with_the_last_resort_ipopt_options(monkeypatch):
    # the exact and relaxed fixed-T searches (the rows that solved before) keep IPOPT's defaults;
    # the min-time searches of the last resort get solver.FAR_START_OPTIONS
    from ground_station.planner import stpp
    from ground_station.planner.errors import NoConvergenceError
    from ground_station.planner.solver import FAR_START_OPTIONS

    calls: list[tuple[str, bool, tuple]] = []

    def no_plan(prob, *args, **kwargs):
        policy = args[5]  # multistart(prob, x0, xT, lo, hi, duration, policy, ...)
        calls.append((prob[0], prob[1].relaxed, policy.solver_options))
        raise NoConvergenceError(f"no plan ({prob[0]})")

    monkeypatch.setattr(stpp, "problem", lambda params, p, junction, criterion, grid=stpp.REFERENCE_GRID:
                        (criterion, grid))
    monkeypatch.setattr(stpp, "multistart", no_plan)
    lo, hi = thrust_bounds(P, (1, 2, 6))
    req = PlanRequest(criterion="stpp-min-consumption", x0=X0, xT=XT, failed=(1, 2, 6), c_t=1.5, p=2)
    with pytest.raises(NoConvergenceError, match=r"minimum time .* did not converge either"):
        stpp.solve_request(P, req, X0, XT, lo, hi, None, [])
    # the last of them: the widened relaxed search (the request would fail otherwise)
    assert calls == [("consumption", False, ()), ("consumption", True, ()),
                     ("time", False, FAR_START_OPTIONS), ("time", True, FAR_START_OPTIONS),
                     ("time", True, FAR_START_OPTIONS)]


class _ContinuedError(Exception):
    """Raised by the fake consumption problem: the last resort went on to its continuation in T."""


def _last_resort(monkeypatch, t_mins, n_starts=4):
    """``from_min_time`` with fake searches: ``t_mins[(relaxed, first_start)]`` is each one's T_min.

    None: that search converges nowhere. Returns (what happened, the searches run, the stages).
    """
    from types import SimpleNamespace

    from ground_station.planner import stpp
    from ground_station.planner.errors import NoConvergenceError

    runs: list[tuple[bool, int, int, bool]] = []

    class Consumption:
        def bounds(self, *args):
            raise _ContinuedError

    def fake_problem(params, p, junction, criterion, grid=stpp.REFERENCE_GRID):
        return SimpleNamespace(criterion=criterion, grid=grid) if criterion == "time" else Consumption()

    def fake_multistart(prob, x0, xT, lo, hi, duration, policy, progress, stages, initial=None):
        runs.append((prob.grid.relaxed, policy.first_start, policy.n_starts, policy.homotopy))
        t_min = t_mins[(prob.grid.relaxed, policy.first_start)]
        if t_min is None:
            raise NoConvergenceError("no candidate converged")
        xi = np.full(3, (t_min - 2 * P.junction_duration) / 3)
        return stpp.StppSolution(success=True, status="ok", n_variables=0, times=np.zeros(1),
                                 states=np.zeros((1, 12)), knot_times=np.zeros(0),
                                 knot_thrusts=np.zeros((0, 8)), durations=xi, levels=np.zeros((3, 8)))

    monkeypatch.setattr(stpp, "problem", fake_problem)
    monkeypatch.setattr(stpp, "multistart", fake_multistart)
    lo, hi = thrust_bounds(P, (6, 7, 8))
    policy = stpp.MultistartPolicy(n_starts=n_starts, homotopy=True)
    stages: list[dict] = []
    try:
        stpp.from_min_time(P, 2, P.junction_duration, X0, XT, lo, hi, 25.962, policy, None, stages, "why")
    except _ContinuedError:
        return "continued", runs, stages
    except NoConvergenceError as exc:
        return str(exc), runs, stages
    raise AssertionError("the fake continuation was not reached")


def test_stpp_last_resort_widens_its_search_only_when_the_request_would_fail(monkeypatch):
    from ground_station.planner.stpp import WIDE_STARTS

    # the exact T_min fits T: continued as before, nothing more is searched
    what, runs, _ = _last_resort(monkeypatch, {(False, 0): 24.0})
    assert what == "continued" and runs == [(False, 0, 4, True)]
    # exact too long, relaxed fits: as before
    what, runs, _ = _last_resort(monkeypatch, {(False, 0): 30.0, (True, 0): 25.5})
    assert what == "continued" and runs == [(False, 0, 4, True), (True, 0, 4, True)]
    # both too long: the relaxed search goes on from seeded start 5 (the first 4 are not run
    # again, nor the homotopy), and a widened T_min that fits T is continued in T
    what, runs, stages = _last_resort(monkeypatch, {(False, 0): 30.0, (True, 0): 27.0, (True, 4): 25.9})
    assert what == "continued"
    assert runs == [(False, 0, 4, True), (True, 0, 4, True), (True, 4, WIDE_STARTS, False)]
    assert [s.get("t_min") for s in stages if "t_min" in s] == [30.0, 27.0, pytest.approx(25.9)]
    # the request asked for as many starts as the widened search has: nothing to widen
    what, runs, _ = _last_resort(monkeypatch, {(False, 0): 30.0, (True, 0): 27.0}, n_starts=WIDE_STARTS)
    assert "needs T ≥ 27.000 s" in what and len(runs) == 2


def test_a_failed_stpp_request_says_when_its_switches_are_spent():
    """planner9 (session 9): {1,2,6} cT 1.5's shortest STPP_2 plan has arcs (23.902, 0.093, 0) s,
    one constant arc and the two junctions back to back; STPP_3 reaches T there."""
    from types import SimpleNamespace

    from ground_station.planner.stpp import _switch_hint

    spent = _switch_hint(SimpleNamespace(durations=np.array([23.902, 0.093, 0.0])), 2, 1.2)
    assert spent == ("2 of its 3 arcs are shorter than half a junction, so its switches are spent; "
                     "one more switching time (--p 3) may reach T")
    assert _switch_hint(SimpleNamespace(durations=np.array([8.0, 7.0, 9.0, 1.0])), 3, 1.2) == \
        "one more switching time (--p 4) may reach T"


def test_stpp_last_resort_failure_names_the_widened_search_and_its_minimum(monkeypatch):
    # nothing converges exactly; the widened relaxed search finds a shorter T_min, still > T:
    # the failure's headline is the smallest, and every search is listed
    what, runs, _ = _last_resort(monkeypatch, {(False, 0): None, (True, 0): 35.84, (True, 4): 35.051})
    assert runs[-1][:2] == (True, 4)
    assert what.startswith("the best STPP_2 plan found needs T ≥ 35.051 s > T = 25.962 s")
    assert "35.840 s with the final state within 0.05 of χT; 35.051 s with the final state within 0.05 " \
           "of χT from seeded starts 5–16" in what
    # ... with the arcs of the shortest plan and what they suggest (the fake's arcs are equal)
    assert "its arcs are (10.884, 10.884, 10.884) s: one more switching time (--p 3) may reach T" in what
    # no search converged anywhere: the message says so
    what, runs, _ = _last_resort(monkeypatch, {(False, 0): None, (True, 0): None, (True, 4): None})
    assert "did not converge either" in what and len(runs) == 3


def test_stpp_multistart_from_a_later_start_runs_only_the_rest_of_the_seeded_sequence():
    from types import SimpleNamespace

    from ground_station.planner import initial_guess as ig
    from ground_station.planner import stpp
    from ground_station.planner.errors import NoConvergenceError
    from ground_station.planner.solver import SolveOutcome

    guessed: list[ig.Start] = []
    prob = SimpleNamespace(
        lay=None, p=2, junction=1.2, grid=stpp.REFERENCE_GRID, nlp=SimpleNamespace(compile_note="fake"),
        bounds=lambda *a: SimpleNamespace(fixed_T=None),
        guess=lambda x0, xT, duration, start, lo, hi: guessed.append(start) or np.zeros(1),
        solver=lambda *a, **k: SimpleNamespace(set_stage=lambda stage: None),
        run=lambda solver, w0, b: SolveOutcome(w0, w0, w0, 1.0, "Maximum_Iterations_Exceeded", 400, 0.0,
                                               False))
    policy = stpp.MultistartPolicy(n_starts=16, first_start=4, parallel=False)
    stages: list[dict] = []
    with pytest.raises(NoConvergenceError, match="none of 12 candidates converged"):
        stpp.multistart(prob, X0, XT, None, None, None, policy, None, stages)
    want = ig.starts(16)[4:]
    assert [g.duration_factor for g in guessed] == [w.duration_factor for w in want]
    np.testing.assert_array_equal([g.excursion for g in guessed], [w.excursion for w in want])
    assert [s["stage"] for s in stages if s["stage"].startswith("stpp start")] == \
        [f"stpp start {i}/16" for i in range(5, 17)]


def test_the_mission_replanner_shooting_grid_solves_with_the_bounded_perturbation(monkeypatch):
    # replans start wherever the vehicle is, where MUMPS stalled as in the last resort
    from ground_station.planner import stpp
    from ground_station.planner.errors import NoConvergenceError
    from ground_station.planner.solver import FAR_START_OPTIONS

    seen: list[tuple] = []

    def no_plan(prob, *args, **kwargs):
        seen.append(args[5].solver_options)
        raise NoConvergenceError("no plan")

    monkeypatch.setattr(stpp, "multistart", no_plan)
    lo, hi = thrust_bounds(P, (3,))
    req = PlanRequest(criterion="stpp-min-time", x0=X0, xT=XT, failed=(3,), p=2, transcription="shooting",
                      n_starts=4, start_iterations=100, enough_converged=2)
    with pytest.raises(NoConvergenceError):
        stpp.solve_request(P, req, X0, XT, lo, hi, None, [])
    assert seen == [FAR_START_OPTIONS]
