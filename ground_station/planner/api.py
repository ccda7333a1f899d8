"""``solve(request)``: validation, the unreachability certificate, dispatch, verification.

A request is refused without solving only when it is certainly impossible (:func:`unreachable`);
the §2.5 pure-direction test is a sufficient condition for holding any pose, not a necessary one
for reaching a target, so it only explains a solve that failed (:func:`hint`).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linprog

from ground_station.planner import full as full_mod
from ground_station.planner import stpp as stpp_mod
from ground_station.planner import verify
from ground_station.planner.errors import NoConvergenceError, PlanningError
from ground_station.planner.solver import Progress
from ground_station.planner.transcription import PITCH_LIMIT
from ground_station.planner.types import CRITERIA, TRANSCRIPTIONS, PlanRequest, PlanResult, Solution
from odin_fc.model import (
    N_STATES,
    N_THRUSTERS,
    VehicleModel,
    VehicleParams,
    controllability,
    default_params,
    thrust_bounds,
)
from odin_fc.model.thrusters import AXIS_NAMES, Bounds, check_thruster_numbers, hold_wrench, wrench_range

#: Largest re-simulated final-state error (Euclidean norm over the 12 components) of a plan
#: reported as a success.
FEASIBILITY_TOL = 0.1
#: Longest horizon of a minimum-time request (s), for the unforced-motion certificate.
HORIZON = 600.0
#: Step (s) of the unforced-motion simulation of :func:`unreachable`.
_CERT_DT = 0.05


def unreachable(params: VehicleParams, x0: np.ndarray, xT: np.ndarray, failed: tuple[int, ...],
                duration: float | None, bounds: Bounds | None = None) -> str | None:
    """A certificate that no admissible thrust history reaches χT, or None (then: solve).

    The certificate: an LP per wrench axis (:func:`wrench_range`) shows that every admissible γ
    gives the same wrench (none at all when the survivors are dead; the stuck thrust when the
    others are dead too), so the motion from χ0 is fixed; simulated (RK4), it passes no closer
    to χT than the planner's own success tolerance (at T for a fixed-T request, over the whole
    horizon for minimum time). Anything else may be reachable: the planner solves it and says
    why when it fails.
    """
    low, high = wrench_range(params, failed, bounds)
    if np.any(high - low > 1e-9):
        return None
    lo, hi = bounds if bounds is not None else thrust_bounds(params, failed)
    fixed = 0.5 * (np.asarray(lo, float) + np.asarray(hi, float))  # every admissible γ: the same wrench
    model = VehicleModel(params)
    horizon = duration if duration is not None else HORIZON
    steps = int(np.ceil(horizon / _CERT_DT))
    x, gap = np.array(x0, float), float(np.linalg.norm(x0 - xT))
    for _ in range(steps):
        x = model.rk4_step(x, fixed, horizon / steps)
        gap = min(gap, float(np.linalg.norm(x - xT))) if duration is None else float(np.linalg.norm(x - xT))
    # between two samples the state moves by at most |ẋ|·dt: keep that much margin
    margin = float(np.linalg.norm(model.derivative(x, fixed))) * horizon / steps
    if gap <= FEASIBILITY_TOL + margin:
        return None
    when = f"at T = {horizon:.3f} s" if duration is not None else f"within {horizon:g} s"
    largest = float(np.max(np.abs(high)))
    what = ("the survivors give no force or moment (LP: largest wrench component 0 N)" if largest <= 1e-9 else
            f"the wrench is fixed whatever the plan does (LP: every component's range is one value, "
            f"largest {largest:.3g})")
    return (f"target unreachable: with thrusters {list(failed)} failed {what}, and the motion from χ0 "
            f"passes {gap:.3g} from χT {when} (tolerance {FEASIBILITY_TOL})")


def grid_that_passes(n_intervals: int, error: float, tol: float = FEASIBILITY_TOL) -> int:
    """The grid N at which a full-problem plan should pass the re-simulation check (an estimate).

    The transcription is RK2, whose global error scales as h² ∝ 1/N², so the error ``error`` at
    ``n_intervals`` would be ``tol``/2 at N · √(2 · error / tol) (rounded up to a multiple of 50;
    the half leaves room for the re-optimised plan using the finer grid differently).
    """
    factor = float(np.sqrt(max(2.0 * error / tol, 1.0)))
    return int(np.ceil(n_intervals * factor / 50.0) * 50)


def uncancelled(params: VehicleParams, bounds: Bounds) -> str | None:
    """Why the thrusters cannot hold level and still against a forced thrust, or None.

    Only for bounds that force a thrust (a box excluding 0: a stuck thruster); the certificate is
    the LP min ‖TCM·γ − hold wrench‖₁ over the box: a positive optimum means no admissible γ holds
    the vehicle level, so the stuck thrust drives it off any target it reaches (and off the hold).
    """
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    forced = [i + 1 for i in range(N_THRUSTERS) if lo[i] > 1e-9 or hi[i] < -1e-9]
    if not forced:
        return None
    tcm, hold = np.asarray(params.tcm), hold_wrench(params)
    # variables [γ (8), e⁺ (6), e⁻ (6)]: TCM·γ − e⁺ + e⁻ = hold; minimise Σ e
    a_eq = np.hstack([tcm, -np.eye(6), np.eye(6)])
    cost = np.concatenate([np.zeros(N_THRUSTERS), np.ones(12)])
    box = [(float(lo[i]), float(hi[i])) for i in range(N_THRUSTERS)] + [(0.0, None)] * 12
    res = linprog(cost, A_eq=a_eq, b_eq=hold, bounds=box, method="highs")
    if res.status != 0 or res.fun <= 1e-6:
        return None
    miss = res.x[N_THRUSTERS:N_THRUSTERS + 6] - res.x[N_THRUSTERS + 6:]
    worst = int(np.argmax(np.abs(miss)))
    return (f"refused: the other thrusters cannot cancel the forced thrust of thruster(s) {forced} "
            f"(bounds {[(round(lo[i - 1], 3), round(hi[i - 1], 3)) for i in forced]} N) while holding level: "
            f"LP certificate min ‖TCM·γ − hold wrench‖₁ = {res.fun:.3g} > 0 over the admissible box "
            f"(largest miss {miss[worst]:+.3g} in {AXIS_NAMES[worst]})")


def request_bounds(request: PlanRequest, params: VehicleParams) -> Bounds | None:
    """The request's per-thruster delivered-thrust bounds, checked (None: Table II with failed at 0)."""
    if request.thrust_bounds is None:
        return None
    try:
        lo_raw, hi_raw = request.thrust_bounds
        lo = np.asarray(lo_raw, dtype=float).reshape(-1)
        hi = np.asarray(hi_raw, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"thrust_bounds must be (min, max), {N_THRUSTERS} numbers each") from exc
    shapes_ok = lo.shape == (N_THRUSTERS,) and hi.shape == (N_THRUSTERS,)
    if not shapes_ok or not np.all(np.isfinite(lo) & np.isfinite(hi)):
        raise PlanningError(f"thrust_bounds must be (min, max), {N_THRUSTERS} finite numbers each")
    tmin, tmax = np.asarray(params.thrust_min, float), np.asarray(params.thrust_max, float)
    for i in range(N_THRUSTERS):
        if lo[i] > hi[i]:
            raise PlanningError(f"thrust_bounds: thruster {i + 1} has min {lo[i]:g} N above max {hi[i]:g} N")
        if lo[i] < tmin[i] - 1e-9 or hi[i] > tmax[i] + 1e-9:
            raise PlanningError(f"thrust_bounds: thruster {i + 1} [{lo[i]:g}, {hi[i]:g}] N is outside its "
                                f"Table II bounds [{tmin[i]:g}, {tmax[i]:g}] N")
    return lo, hi


def hint(params: VehicleParams, failed: tuple[int, ...], bounds: Bounds | None = None) -> str:
    """Why a solve with ``failed`` (or ``bounds``) may be hard: what the §2.5 test says (not a refusal)."""
    if not failed and bounds is None:
        return ""
    ctrl = controllability(params, failed, bounds=bounds)
    missing = ctrl.missing_directions()
    parts = [f"§2.5 hint for thrusters {list(failed)} failed: "
             + ("the survivors can hold depth and attitude level" if ctrl.can_hold else
                f"the survivors cannot hold level against the buoyancy offset ({ctrl.hold:.0%} of it)")]
    if missing:
        parts.append(f"no pure {', '.join(missing)} while holding (the plan must turn or combine motions)")
    return "; ".join(parts)


def _vector(value, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"{name} must be {N_STATES} numbers") from exc
    if arr.shape != (N_STATES,) or not np.all(np.isfinite(arr)):
        raise PlanningError(f"{name} must be {N_STATES} finite numbers (x, y, z, φ, θ, ψ, u, v, w, p, q, r)")
    if abs(arr[4]) >= PITCH_LIMIT:
        raise PlanningError(f"{name}: pitch θ = {arr[4]:.3f} rad is beyond ±{PITCH_LIMIT} rad, where the "
                            "Euler-angle kinematics are singular")
    return arr


def validate(request: PlanRequest, params: VehicleParams) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Check a request; raise PlanningError saying which field is wrong and why."""
    if request.criterion not in CRITERIA:
        raise PlanningError(f"unknown criterion {request.criterion!r}: expected one of {', '.join(CRITERIA)}")
    x0 = _vector(request.x0, "x0")
    xT = _vector(request.xT, "xT")
    try:
        failed = check_thruster_numbers(request.failed)
    except (TypeError, ValueError) as exc:
        raise PlanningError(f"failed thrusters: {exc}") from exc
    if not isinstance(request.n_intervals, int | np.integer) or request.n_intervals < 10:
        raise PlanningError(f"n_intervals must be an integer ≥ 10, got {request.n_intervals!r}")
    stpp = request.criterion.startswith("stpp")
    if stpp:
        if not isinstance(request.p, int | np.integer) or request.p < 0:
            raise PlanningError(f"p (number of switching times) must be an integer ≥ 0, got {request.p!r}")
        if request.junction is not None and not (np.isfinite(request.junction) and request.junction > 0):
            raise PlanningError(f"junction must be a positive number of seconds, got {request.junction!r}")
        if request.transcription not in TRANSCRIPTIONS:
            raise PlanningError(f"transcription {request.transcription!r}: expected one of "
                                f"{', '.join(TRANSCRIPTIONS)}")
        if request.n_starts is not None and (not isinstance(request.n_starts, int | np.integer)
                                             or request.n_starts < 1):
            raise PlanningError(f"n_starts must be an integer ≥ 1, got {request.n_starts!r}")
        for name in ("start_iterations", "enough_converged"):
            value = getattr(request, name)
            if value is not None and (not isinstance(value, int | np.integer) or value < 1):
                raise PlanningError(f"{name} must be an integer ≥ 1, got {value!r}")
        agree = request.agree_stop
        if agree is not None and (not isinstance(agree, int | np.integer) or agree < 0):
            raise PlanningError(f"agree_stop must be an integer ≥ 0, got {agree!r}")
    elif request.transcription != "collocation":
        raise PlanningError(f"transcription {request.transcription!r} exists only for the STPP criteria")
    if request.criterion.endswith("min-consumption"):
        if request.c_t is None:
            raise PlanningError(f"{request.criterion} needs c_t (T = c_t · {params.tmin_reference} s)")
        if not np.isfinite(request.c_t) or request.c_t < 1.0:
            raise PlanningError(
                f"c_t = {request.c_t} is below 1: T = c_t · Tmin would be shorter than the fully actuated "
                f"minimum time Tmin = {params.tmin_reference} s, so no thrust history can reach χT in time")
        if stpp:
            junction = request.junction if request.junction is not None else params.junction_duration
            if request.c_t * params.tmin_reference <= request.p * junction:
                raise PlanningError(
                    f"T = {request.c_t * params.tmin_reference:.3f} s leaves no time for the arcs: "
                    f"{request.p} junctions of {junction} s already take {request.p * junction:.3f} s")
    duration = None
    if request.criterion.endswith("min-consumption"):
        duration = float(request.c_t) * params.tmin_reference  # type: ignore[arg-type]
    bounds = request_bounds(request, params)
    if bounds is not None:
        loose = [i for i in failed if bounds[0][i - 1] != 0.0 or bounds[1][i - 1] != 0.0]
        if loose:
            raise PlanningError(f"thrust_bounds: failed thruster(s) {loose} must have bounds [0, 0] (failed "
                                "means held at 0 N; a stuck or weak thruster is not failed, its bounds say "
                                "what it delivers)")
    reason = unreachable(params, x0, xT, failed, duration, bounds)
    if reason is None and bounds is not None:
        reason = uncancelled(params, bounds)
    if reason is not None:
        raise PlanningError(reason)
    return x0, xT, failed


def solve(request: PlanRequest, params: VehicleParams | None = None,
          progress: Progress | None = None) -> PlanResult:
    """Plan one request. Raises :class:`PlanningError` for bad or infeasible requests.

    A solve that did not converge returns a result with ``success = False`` and IPOPT's status.
    ``progress`` receives {"stage", "iteration", "objective", "inf_pr"} dicts: every IPOPT
    iteration of a stage run in this process, and one dict per finished start when the
    multi-start runs in worker processes (then with "status" too).
    """
    params = params or default_params()
    x0, xT, failed = validate(request, params)
    bounds = request_bounds(request, params)
    lo, hi = bounds if bounds is not None else thrust_bounds(params, failed)
    t0 = time.perf_counter()
    stages: list[dict] = []
    try:
        plan: Solution
        if request.criterion.startswith("stpp"):
            plan = stpp_mod.solve_request(params, request, x0, xT, lo, hi, progress, stages)
        else:
            plan = _full(params, request, x0, xT, lo, hi, progress, stages)
    except PlanningError as exc:
        why = hint(params, failed, bounds)
        raise type(exc)(f"{exc}; {why}" if why else str(exc)) from None
    model = VehicleModel(params)
    v0, vc0 = time.perf_counter(), time.process_time()
    final = verify.resimulate(model, x0, plan.knot_times, plan.knot_thrusts)
    verify_wall, verify_cpu = time.perf_counter() - v0, time.process_time() - vc0
    err = float(np.linalg.norm(final - xT))
    success, status = plan.success, plan.status
    if success and err > FEASIBILITY_TOL:
        success = False
        status = f"{status}; re-simulated final-state error {err:.3g} exceeds {FEASIBILITY_TOL}"
        if not request.criterion.startswith("stpp"):
            status += (f" (the RK2 grid is too coarse: --grid {grid_that_passes(request.n_intervals, err)} "
                       "or finer should pass, estimated from the error's h² scaling)")
    if not success and (failed or bounds is not None):
        status = f"{status}; {hint(params, failed, bounds)}"
    stages.append({"stage": "verify", "final_state_error": err, "fine_dt": verify.FINE_DT,
                   "seconds": round(verify_wall, 3), "cpu": round(verify_cpu, 3)})
    return PlanResult(
        request=request, success=success, status=status,
        iterations=int(sum(s.get("iterations", 0) for s in stages)),
        solve_time=time.perf_counter() - t0, n_variables=plan.n_variables,
        duration=float(plan.knot_times[-1]),
        consumption=verify.consumption(params, plan.knot_times, plan.knot_thrusts),
        times=plan.times, states=plan.states, knot_times=plan.knot_times,
        knot_thrusts=plan.knot_thrusts, final_state_error=err, stages=stages,
    )


def _full(params, request, x0, xT, lo, hi, progress, stages) -> Solution:
    n = int(request.n_intervals)
    if request.criterion == "min-time":
        planner = full_mod.FullPlanner(params, x0, xT, lo, hi, "time", None, progress, stages)
        level = planner.solve(n)
        if level is None:
            raise NoConvergenceError(
                f"min-time: none of the {full_mod.N_STARTS} coarse starts converged (statuses: "
                + ", ".join(sorted({s['status'] for s in stages})) + "); the target may be unreachable")
    else:
        duration = float(request.c_t) * params.tmin_reference
        planner = full_mod.FullPlanner(params, x0, xT, lo, hi, "consumption", duration, progress, stages)
        level = planner.solve(n)
        if level is None:
            tmin = _coarse_min_time(params, x0, xT, lo, hi, progress, stages)
            if tmin is not None and duration < tmin:
                raise PlanningError(
                    f"T = {duration:.3f} s (c_t = {request.c_t}) is unreachable: the minimum time for "
                    f"this request is about {tmin:.3f} s (coarse estimate) with thrusters "
                    f"{list(request.failed) or 'none'} failed")
            raise NoConvergenceError(
                f"min-consumption: none of the {full_mod.N_STARTS} coarse starts converged at "
                f"T = {duration:.3f} s "
                "(statuses: " + ", ".join(sorted({s['status'] for s in stages})) + ")")
    states, gamma, h = level.lay.unpack(level.outcome.w)
    times = np.concatenate([[0.0], np.cumsum(h)])
    knot_times, knot_thrusts = verify.grid_knots(times, gamma)
    status = level.outcome.status
    if level.lay.relaxed:
        status += (f" (relaxed target: ‖χ(T) − χT‖ ≤ {planner.radius:g} instead of = χT, because the exact "
                   "target was not reached: "
                   + next(s["reason"] for s in stages if s["stage"] == "relaxed terminal") + ")")
    return Solution(success=level.outcome.success, status=status, n_variables=level.lay.size,
                    times=times, states=states, knot_times=knot_times, knot_thrusts=knot_thrusts)


def _coarse_min_time(params, x0, xT, lo, hi, progress, stages) -> float | None:
    planner = full_mod.FullPlanner(params, x0, xT, lo, hi, "time", None, progress, stages)
    best = planner.coarse()
    return best.duration if best is not None else None
