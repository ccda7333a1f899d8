"""STPP_p: p switching times, p+1 constant-thrust arcs joined by linear junctions of fixed length δ.

Decision variables: the states at the nodes of a :class:`StppGrid`, the arc levels γ⁽ʲ⁾ (split
into γ⁻ and γ⁺ for the consumption criterion) and the arc durations ξ_j ≥ 0, with
Σ ξ_j + p·δ = T. Arc j has ``arc_nodes`` intervals of ξ_j / arc_nodes, each junction
``junction_nodes`` intervals of δ / junction_nodes; each interval is integrated with
``substeps`` explicit steps (RK2 or RK4) inside its constraint, the thrust interpolated linearly
in time inside a junction.

Two grids are used (the NLP code is the same):

- :data:`REFERENCE_GRID`, the paper's transcription: an RK2 step per interval, 60 intervals an
  arc. Every node state is a variable, so each arc's level and duration touch ~60 constraints:
  dense columns, ~40 ms an IPOPT iteration for p = 2, and now and then a start that stalls.
- :func:`replan_grid`, multiple shooting: few intervals an arc, each integrated with 4 RK4
  steps. A few hundred variables, a fast and robust solve: what the in-mission replanner uses.
  RK4 at h ≤ :data:`MAX_SUBSTEP` is more accurate than the reference RK2 grid; both are checked
  by the same independent fine re-simulation.

Consumption: an arc costs ξ_j Σ Amps(γ⁽ʲ⁾) exactly. A junction is costed in the NLP as the ramp of
the split parts, δ/2 Σ (Amps(γ⁽ʲ⁾) + Amps(γ⁽ʲ⁺¹⁾)): exact unless a thruster changes sign inside
the junction, where it is an upper bound (smooth, so IPOPT sees no kink at zero). The plan's
reported consumption is always the exact integral of the executed piecewise-linear thrust.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ground_station.planner import initial_guess as ig
from ground_station.planner import verify
from ground_station.planner.blocknlp import BlockNLP
from ground_station.planner.errors import NoConvergenceError, PlanningError
from ground_station.planner.full import HOMOTOPY, workers
from ground_station.planner.multistart import choose
from ground_station.planner.solver import COARSE_MAX_ITER, Progress, SolveOutcome, Solver
from ground_station.planner.transcription import (
    PITCH_LIMIT,
    relaxed_bounds,
    thrust_box,
    thrust_regularisation,
)
from ground_station.planner.types import PlanRequest
from odin_fc.model import N_STATES, N_THRUSTERS, VehicleModel, VehicleParams, dynamics_function

NX, NU = N_STATES, N_THRUSTERS
N_STARTS = 4
T_MAX = 600.0
#: Longest integration step of a shooting grid (s): RK4 on ODIN's dynamics is accurate and
#: stable well beyond it (fastest eigenvalues ≈ −5 s⁻¹ at mission speeds).
MAX_SUBSTEP = 0.35
#: Node bounds of a shooting grid on |body velocity| (m/s) and |body rate| (rad/s): far above
#: what ODIN reaches under its thrust limits (min-time plans peak at 0.33 m/s and 1 rad/s), they
#: keep a wild iterate inside the RK4 stability region (cubic drag stiffens the dynamics fast).
SHOOTING_SPEED_LIMIT = 0.6
SHOOTING_RATE_LIMIT = 1.2


@dataclass(frozen=True)
class StppGrid:
    """How STPP arcs and junctions are discretised (see the module doc)."""

    arc_nodes: int = 60
    junction_nodes: int = 8
    substeps: int = 1
    method: str = "rk2"  # or "rk4"

    @property
    def shooting(self) -> bool:
        """True for multiple-shooting grids (several steps an interval)."""
        return not (self.method == "rk2" and self.substeps == 1)

    @property
    def max_arc(self) -> float:
        """Longest arc allowed (s): T_MAX on the reference grid, else MAX_SUBSTEP per step."""
        return MAX_SUBSTEP * self.arc_nodes * self.substeps if self.shooting else T_MAX


#: The paper's transcription (one RK2 step per interval), used for ``odin-gs plan stpp``.
REFERENCE_GRID = StppGrid()


def replan_grid(longest_arc: float, junction: float, substeps: int = 1) -> StppGrid:
    """An RK4 shooting grid whose arcs may last up to ``longest_arc`` s, every step ≤ MAX_SUBSTEP."""
    nodes = max(2, int(np.ceil(longest_arc / (MAX_SUBSTEP * substeps))))
    junction_nodes = max(1, int(np.ceil(junction / (MAX_SUBSTEP * substeps))))
    return StppGrid(arc_nodes=nodes, junction_nodes=junction_nodes, substeps=substeps, method="rk4")


class StppLayout:
    """Indices of states, levels and durations in the STPP variable vector."""

    def __init__(self, p: int, split: bool, grid: StppGrid = REFERENCE_GRID) -> None:
        self.p, self.split, self.grid = p, split, grid
        self.nu = 2 * NU if split else NU
        a, jn = grid.arc_nodes, grid.junction_nodes
        self.n_steps = (p + 1) * a + p * jn
        self.n_nodes = self.n_steps + 1
        self.size = self.n_nodes * NX + (p + 1) * self.nu + (p + 1)
        # the intervals of each arc and each junction, in time order
        self.arc_steps: list[np.ndarray] = []
        self.junction_steps: list[np.ndarray] = []
        k = 0
        for j in range(p + 1):
            self.arc_steps.append(np.arange(k, k + a))
            k += a
            if j < p:
                self.junction_steps.append(np.arange(k, k + jn))
                k += jn

    def x(self, k) -> np.ndarray:
        return (np.asarray(k) * NX)[..., None] + np.arange(NX)

    def level(self, j) -> np.ndarray:
        return (self.n_nodes * NX + np.asarray(j) * self.nu)[..., None] + np.arange(self.nu)

    def xi(self, j) -> np.ndarray:
        return self.n_nodes * NX + (self.p + 1) * self.nu + np.asarray(j)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(node states, levels γ (p+1, 8), durations ξ (p+1,))."""
        w = np.asarray(w, dtype=float).ravel()
        states = w[self.x(np.arange(self.n_nodes))]
        lv = w[self.level(np.arange(self.p + 1))]
        gamma = lv[:, :NU] + lv[:, NU:] if self.split else lv
        return states, gamma, w[self.xi(np.arange(self.p + 1))]

    def node_times(self, xi: np.ndarray, junction: float) -> np.ndarray:
        steps = np.empty(self.n_steps)
        for j, ks in enumerate(self.arc_steps):
            steps[ks] = xi[j] / self.grid.arc_nodes
        for ks in self.junction_steps:
            steps[ks] = junction / self.grid.junction_nodes
        return np.concatenate([[0.0], np.cumsum(steps)])


def _gamma(u: ca.SX, split: bool) -> ca.SX:
    return u[0:NU] + u[NU:2 * NU] if split else u


def _integrate(f: ca.Function, grid: StppGrid, x: ca.SX, thrust, h) -> ca.SX:
    """``grid.substeps`` explicit steps of h; ``thrust(s)`` is the thrust at fraction s of the interval."""
    n = grid.substeps
    for i in range(n):
        def at(frac: float, i: int = i) -> ca.SX:
            return thrust((i + frac) / n)
        if grid.method == "rk2":
            x = x + h * f(x + 0.5 * h * f(x, at(0.0)), at(0.5))
        else:
            k1 = f(x, at(0.0))
            k2 = f(x + 0.5 * h * k1, at(0.5))
            k3 = f(x + 0.5 * h * k2, at(0.5))
            k4 = f(x + h * k3, at(1.0))
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@lru_cache(maxsize=16)
def stpp_problem(params: VehicleParams, p: int, junction: float, criterion: str,
                 grid: StppGrid = REFERENCE_GRID) -> tuple[StppLayout, BlockNLP]:
    split = criterion == "consumption"
    lay = StppLayout(p, split, grid)
    nu = lay.nu
    nlp = BlockNLP(lay.size)
    f = dynamics_function(params)

    def arc_expr(z: ca.SX, c: ca.SX) -> ca.SX:
        x, u, xi, xn = z[0:NX], z[NX:NX + nu], z[NX + nu], z[NX + nu + 1:2 * NX + nu + 1]
        g = _gamma(u, split)
        # c[0] = 1 / (steps an arc), a constant rather than a literal: the compiled library
        # then serves every node count (one compilation per vehicle, criterion and method)
        return xn - _integrate(f, grid, x, lambda _s: g, xi * c[0])

    rows = []
    for j, ks in enumerate(lay.arc_steps):
        jj = np.full(ks.size, j)
        rows.append(np.hstack([lay.x(ks), lay.level(jj), lay.xi(jj)[:, None], lay.x(ks + 1)]))
    arc_idx = np.vstack(rows)
    arc_const = np.full((1, arc_idx.shape[0]), 1.0 / (grid.arc_nodes * grid.substeps))
    nlp.add_constraints("arc", arc_expr, arc_idx.shape[1], arc_idx, arc_const)

    n_j = grid.junction_nodes
    h_j = junction / (n_j * grid.substeps)
    if p > 0:
        def junction_expr(z: ca.SX, c: ca.SX) -> ca.SX:
            x = z[0:NX]
            ga = _gamma(z[NX:NX + nu], split)
            gb = _gamma(z[NX + nu:NX + 2 * nu], split)
            xn = z[NX + 2 * nu:2 * NX + 2 * nu]

            def thrust(s: float) -> ca.SX:
                frac = c[0] + s / n_j  # c[0]: fraction of the junction where the interval starts
                return (1 - frac) * ga + frac * gb
            return xn - _integrate(f, grid, x, thrust, h_j)

        rows, consts = [], []
        for j, ks in enumerate(lay.junction_steps):
            jj = np.full(ks.size, j)
            rows.append(np.hstack([lay.x(ks), lay.level(jj), lay.level(jj + 1), lay.x(ks + 1)]))
            consts.append((np.arange(n_j) / n_j)[None, :])
        j_idx = np.vstack(rows)
        nlp.add_constraints("junction", junction_expr, j_idx.shape[1], j_idx, np.hstack(consts))

    nlp.add_constraints("total", lambda z, c: ca.sum1(z), p + 1, lay.xi(np.arange(p + 1))[None, :])

    jj = np.arange(p + 1)
    if criterion == "time":
        nlp.add_objective("time", lambda z, c: z[0], 1, lay.xi(jj)[:, None])
    else:
        a_n, a_p = params.current_per_newton_negative, params.current_per_newton_positive

        def cost(u: ca.SX) -> ca.SX:
            return -a_n * ca.sum1(u[0:NU]) + a_p * ca.sum1(u[NU:2 * NU])

        nlp.add_objective("arc_amps", lambda z, c: z[nu] * cost(z[0:nu]), nu + 1,
                          np.hstack([lay.level(jj), lay.xi(jj)[:, None]]))
        if p > 0:
            jk = np.arange(p)
            nlp.add_objective("junction_amps",
                              lambda z, c: 0.5 * junction * (cost(z[0:nu]) + cost(z[nu:2 * nu])),
                              2 * nu, np.hstack([lay.level(jk), lay.level(jk + 1)]))
    nlp.add_objective("reg", thrust_regularisation(nu, split), nu + 1,
                      np.hstack([lay.level(jj), lay.xi(jj)[:, None]]))
    # everything but the node counts: instance counts do not enter the compiled functions
    nlp.compile(("stpp", params.sha256, p, junction, criterion, grid.method, grid.substeps,
                 grid.junction_nodes, grid.shooting))
    return lay, nlp


def _guess(lay: StppLayout, model: VehicleModel, x0, xT, duration, junction, start, lo, hi) -> np.ndarray:
    p = lay.p
    arc_total = max(duration - p * junction, 0.5 * (p + 1))
    xi = np.full(p + 1, arc_total / (p + 1))
    total = arc_total + p * junction
    n_fine = 200
    path = ig.path_guess(x0, xT, total, n_fine, start)
    t_fine = np.linspace(0.0, total, n_fine + 1)
    t_nodes = lay.node_times(xi, junction)
    states = np.stack([np.interp(t_nodes, t_fine, path[:, i]) for i in range(NX)], axis=1)
    n_coarse = 40
    coarse = ig.resample_states(path, n_coarse)
    thrust = ig.inverse_dynamics_thrust(model, coarse, total, lo, hi)
    t_mid = (np.arange(n_coarse) + 0.5) * total / n_coarse
    w = np.zeros(lay.size)
    w[lay.x(np.arange(lay.n_nodes))] = states
    start_t = 0.0
    for j in range(p + 1):
        sel = (t_mid >= start_t) & (t_mid <= start_t + xi[j])
        level = thrust[sel].mean(axis=0) if np.any(sel) else np.zeros(NU)
        if lay.split:
            level = np.concatenate([np.minimum(level, 0), np.maximum(level, 0)])
        w[lay.level(j)] = level
        w[lay.xi(j)] = xi[j]
        start_t += xi[j] + junction
    return w


def _from_result(lay: StppLayout, result: dict, junction: float) -> np.ndarray:
    """A variable vector on ``lay`` from an earlier solution (levels, durations, states interpolated)."""
    xi = np.asarray(result["durations"], dtype=float)
    w = np.zeros(lay.size)
    t_nodes = lay.node_times(xi, junction)
    old_t, old_x = np.asarray(result["times"]), np.asarray(result["states"])
    w[lay.x(np.arange(lay.n_nodes))] = np.stack([np.interp(t_nodes, old_t, old_x[:, i]) for i in range(NX)],
                                                axis=1)
    for j in range(lay.p + 1):
        level = np.asarray(result["levels"][j], dtype=float)
        w[lay.level(j)] = np.concatenate([np.minimum(level, 0), np.maximum(level, 0)]) if lay.split else level
        w[lay.xi(j)] = xi[j]
    return w


_JOB = None
_WORKER_SOLVER: list = []


def _stpp_worker(i: int) -> SolveOutcome:
    assert _JOB is not None
    run_start, make_solver = _JOB
    if not _WORKER_SOLVER:
        _WORKER_SOLVER.append(make_solver())
    return run_start(i, _WORKER_SOLVER[0])


def solve_request(params: VehicleParams, request: PlanRequest, x0, xT, lo, hi,
                  progress: Progress | None, stages: list[dict]) -> dict:
    """An STPP request on the grid its ``transcription`` names; returns the pieces of a PlanResult.

    Shooting: the arcs' longest allowed duration comes from a duration estimate; as soon as a
    start converges with an arc at that bound (the estimate was short), the multi-start goes on
    on a grid with room for 1.6× longer arcs, from that plan. Every budget is a count (starts,
    IPOPT iterations), never a wall time, so the plan does not depend on the machine's load.
    """
    n_starts = int(request.n_starts or N_STARTS)
    if request.transcription == "collocation":
        return plan(params, request, x0, xT, lo, hi, progress, stages, REFERENCE_GRID, n_starts,
                    homotopy=True)
    p = int(request.p)
    junction = float(request.junction if request.junction is not None else params.junction_duration)
    if request.criterion == "stpp-min-time":
        longest = max(3.0, 0.8 * ig.estimate_duration(x0, xT) * 1.3)
    else:
        longest = max(3.0, float(request.c_t or 0.0) * params.tmin_reference - p * junction)
    grid = replan_grid(longest, junction)
    out = plan(params, request, x0, xT, lo, hi, progress, stages, grid, n_starts, parallel=False,
               stop_at_bound=True)
    if not out["hit_bound"]:
        return out
    stages.append({"stage": "stpp regrid", "reason": f"an arc reached the grid's {grid.max_arc:.2f} s: "
                   "going on with room for 1.6× longer arcs, from that plan"})
    return plan(params, request, x0, xT, lo, hi, progress, stages, replan_grid(1.6 * longest, junction),
                n_starts, parallel=False, initial=out)


def plan(params: VehicleParams, request: PlanRequest, x0, xT, lo, hi, progress: Progress | None,
         stages: list[dict], grid: StppGrid = REFERENCE_GRID, n_starts: int = N_STARTS,
         parallel: bool = True, initial: dict | None = None, stop_at_bound: bool = False,
         homotopy: bool = False) -> dict:
    """Solve an STPP request on ``grid``; returns the pieces of a PlanResult.

    ``n_starts`` starts (the plain path first, then perturbed ones), in worker processes when
    ``parallel`` and more than one core is free, else one after the other in this process. Each
    start may take ``request.start_iterations`` IPOPT iterations (default COARSE_MAX_ITER);
    ``request.enough_converged`` ends the multi-start early once that many starts have converged.
    Outcomes stay in start order and the choice is :func:`multistart.choose`, so the plan is the
    same whatever the load or the number of workers.
    ``initial``, an earlier result of this function, replaces the first start's guess.
    ``stop_at_bound``: stop the (sequential) multi-start at the first converged start with an
    arc at the grid's longest; the result then says ``hit_bound``.
    ``homotopy``: with failed thrusters, one more candidate: the fully actuated plain start, then
    the failed thrusters' bounds shrunk to zero over ``full.HOMOTOPY`` warm-started solves.
    """
    p = int(request.p)
    junction = float(request.junction if request.junction is not None else params.junction_duration)
    criterion = "time" if request.criterion == "stpp-min-time" else "consumption"
    fixed_T = None if criterion == "time" else float(request.c_t or 0.0) * params.tmin_reference
    lay, nlp = stpp_problem(params, p, junction, criterion, grid)
    model = VehicleModel(params)

    lbw = np.full(lay.size, -np.inf)
    ubw = np.full(lay.size, np.inf)
    jj = np.arange(p + 1)
    lbw[lay.level(jj)], ubw[lay.level(jj)] = thrust_box(lo, hi, lay.split)
    lbw[lay.xi(jj)] = 0.0
    ubw[lay.xi(jj)] = grid.max_arc
    nodes = lay.x(np.arange(lay.n_nodes))
    lbw[nodes[:, 4]], ubw[nodes[:, 4]] = -PITCH_LIMIT, PITCH_LIMIT
    if grid.shooting:
        lbw[nodes[:, 6:9]], ubw[nodes[:, 6:9]] = -SHOOTING_SPEED_LIMIT, SHOOTING_SPEED_LIMIT
        lbw[nodes[:, 9:12]], ubw[nodes[:, 9:12]] = -SHOOTING_RATE_LIMIT, SHOOTING_RATE_LIMIT
    lbw[lay.x(0)] = ubw[lay.x(0)] = x0
    lbw[lay.x(lay.n_nodes - 1)] = ubw[lay.x(lay.n_nodes - 1)] = xT
    lbg = np.zeros(nlp.n_g)
    ubg = np.zeros(nlp.n_g)
    if fixed_T is None:
        lbg[-1], ubg[-1] = 0.0, T_MAX
    else:
        lbg[-1] = ubg[-1] = fixed_T - p * junction
        if fixed_T - p * junction > (p + 1) * grid.max_arc:
            raise PlanningError(f"T = {fixed_T:.3f} s is longer than this STPP grid allows "
                                f"({p + 1} arcs of at most {grid.max_arc:.1f} s)")

    t_guess = fixed_T or ig.estimate_duration(x0, xT) * 1.1 + p * junction

    def run_start(i: int, solver: Solver) -> SolveOutcome:
        start = ig.starts(n_starts)[i]
        duration = fixed_T or t_guess * start.duration_factor
        if i == 0 and initial is not None:
            w0 = _from_result(lay, initial, junction)
        else:
            w0 = _guess(lay, model, x0, xT, duration, junction, start, lo, hi)
        solver.set_stage(f"stpp start {i + 1}/{n_starts}")
        return solver.run(w0, lbw, ubw, lbg, ubg)

    name = f"stpp_{criterion}_{p}" + ("_shooting" if grid.shooting else "")
    max_iter = int(request.start_iterations or COARSE_MAX_ITER)
    n_workers = min(workers(), n_starts) if parallel and request.enough_converged is None else 1
    hit_bound = False
    if n_workers > 1:
        global _JOB
        _JOB = (run_start, lambda: Solver(nlp, name, max_iter=max_iter))
        with mp.get_context("fork").Pool(n_workers) as pool:
            outcomes = []
            for i, out in enumerate(pool.imap(_stpp_worker, range(n_starts))):
                outcomes.append(out)
                if progress is not None:
                    progress({"stage": f"stpp start {i + 1}/{n_starts}", "iteration": out.iterations,
                              "objective": out.objective, "inf_pr": 0.0, "status": out.status})
        _JOB = None
    else:
        solver = Solver(nlp, name, progress=progress, max_iter=max_iter, lbg=lbg, ubg=ubg)
        outcomes = []
        for i in range(n_starts):
            outcomes.append(run_start(i, solver))
            # converged or not: an iterate pressed against the grid's longest arc says the grid
            # is too short for this manoeuvre (a failed start here is usually just that)
            if stop_at_bound and np.max(lay.unpack(outcomes[-1].w)[2]) >= 0.99 * grid.max_arc:
                hit_bound = True
                break
            enough = request.enough_converged
            if enough is not None and choose(outcomes).converged >= enough:
                stages.append({"stage": "stpp early stop",
                               "reason": f"{enough} starts converged after {i + 1} starts"})
                break
    for i, out in enumerate(outcomes):
        stages.append({"stage": f"stpp start {i + 1}/{n_starts}", "status": out.status,
                       "iterations": out.iterations, "seconds": round(out.seconds, 3),
                       "objective": out.objective, "compiled": nlp.compile_note, "workers": n_workers,
                       "grid": f"{grid.method}: {grid.arc_nodes} nodes an arc × {grid.substeps} steps"})
    healthy = np.asarray(params.thrust_max, float) > np.asarray(params.thrust_min, float)
    failed_mask = healthy & (hi <= lo)
    if homotopy and np.any(failed_mask) and not hit_bound:
        full_lo, full_hi = np.asarray(params.thrust_min, float), np.asarray(params.thrust_max, float)
        lb_h, ub_h = lbw.copy(), ubw.copy()
        lb_h[lay.level(jj)], ub_h[lay.level(jj)] = thrust_box(full_lo, full_hi, lay.split)
        cold = Solver(nlp, name, progress=progress, max_iter=max_iter, lbg=lbg, ubg=ubg)
        cold.set_stage("stpp homotopy scale 1")
        w0 = _guess(lay, model, x0, xT, fixed_T or t_guess, junction, ig.starts(1)[0], full_lo, full_hi)
        chained = cold.run(w0, lb_h, ub_h, lbg, ubg)
        stages.append({"stage": "stpp homotopy scale 1", "status": chained.status,
                       "iterations": chained.iterations, "seconds": round(chained.seconds, 3),
                       "objective": chained.objective})
        warm = Solver(nlp, name + "_homotopy", warm=True, progress=progress, max_iter=max_iter,
                      lbg=lbg, ubg=ubg)
        for scale in HOMOTOPY:
            if not chained.success:
                break
            lb_h[lay.level(jj)], ub_h[lay.level(jj)] = thrust_box(
                *relaxed_bounds(full_lo, full_hi, lo, hi, failed_mask, scale), lay.split)
            warm.set_stage(f"stpp homotopy scale {scale:g}")
            chained = warm.run(chained.w, lb_h, ub_h, lbg, ubg, lam_w0=chained.lam_w, lam_g0=chained.lam_g)
            stages.append({"stage": f"stpp homotopy scale {scale:g}", "status": chained.status,
                           "iterations": chained.iterations, "seconds": round(chained.seconds, 3),
                           "objective": chained.objective})
        outcomes.append(chained)
    choice = choose(outcomes)
    stages.append(choice.summary() | {"homotopy": homotopy and bool(np.any(failed_mask))})
    best = None if choice.index is None else outcomes[choice.index]
    if best is None and hit_bound:
        # the caller regrids; hand it the last iterate to start from
        _, gamma, xi = lay.unpack(outcomes[-1].w)
        return {"hit_bound": True, "durations": np.maximum(xi, 0.0), "levels": gamma,
                "times": lay.node_times(np.maximum(xi, 0.0), junction),
                "states": lay.unpack(outcomes[-1].w)[0]}
    if best is None:
        what = f"T = {fixed_T:.3f} s" if fixed_T else "any T"
        raise NoConvergenceError(
            f"STPP_{p}: no plan with {p} switching times and {junction} s junctions reaches χT in {what} "
            f"(none of {len(outcomes)} candidates converged; statuses: "
            + ", ".join(sorted({s['status'] for s in stages if 'status' in s})) + ")")
    states, gamma, xi = lay.unpack(best.w)
    # IPOPT may end a hair outside a bound (bound_relax_factor): an arc of −1e-8 s is an arc of 0 s
    xi = np.maximum(xi, 0.0)
    times = lay.node_times(xi, junction)
    kt, kg = [], []
    t = 0.0
    for j in range(p + 1):
        kt += [t, t + xi[j]]
        kg += [gamma[j], gamma[j]]
        t += xi[j] + junction
    knot_times = np.array(kt)
    knot_thrusts = np.array(kg)
    stages.append({"stage": "stpp solution", "durations": xi.tolist(), "levels": gamma.tolist(),
                   "consumption_exact": verify.consumption(params, knot_times, knot_thrusts),
                   "objective_nlp": best.objective})
    return {"success": best.success, "status": best.status, "n_variables": lay.size, "times": times,
            "states": states, "knot_times": knot_times, "knot_thrusts": knot_thrusts, "durations": xi,
            "levels": gamma, "hit_bound": hit_bound or bool(np.max(xi) >= 0.99 * grid.max_arc)}
