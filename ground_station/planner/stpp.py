"""STPP_p: p switching times, p+1 constant-thrust arcs joined by linear junctions of fixed length δ.

Decision variables: the states at every RK2 node, the arc levels γ⁽ʲ⁾ (split into γ⁻ and γ⁺ for
the consumption criterion) and the arc durations ξ_j ≥ 0, with Σ ξ_j + p·δ = T. Arc j is
integrated with ``ARC_STEPS`` RK2 steps of h = ξ_j / ARC_STEPS, each junction with
``JUNCTION_STEPS`` steps of δ / JUNCTION_STEPS with the thrust interpolated linearly inside the
step (RK2 stages at the step start and midpoint).

Consumption: an arc costs ξ_j Σ Amps(γ⁽ʲ⁾) exactly. A junction is costed in the NLP as the ramp of
the split parts, δ/2 Σ (Amps(γ⁽ʲ⁾) + Amps(γ⁽ʲ⁺¹⁾)): exact unless a thruster changes sign inside
the junction, where it is an upper bound (smooth, so IPOPT sees no kink at zero). The plan's
reported consumption is always the exact integral of the executed piecewise-linear thrust.
"""

from __future__ import annotations

import multiprocessing as mp
from functools import lru_cache

import casadi as ca
import numpy as np

from ground_station.planner import initial_guess as ig
from ground_station.planner import verify
from ground_station.planner.blocknlp import BlockNLP
from ground_station.planner.errors import PlanningError
from ground_station.planner.full import workers
from ground_station.planner.solver import COARSE_MAX_ITER, Progress, SolveOutcome, Solver
from ground_station.planner.transcription import PITCH_LIMIT, thrust_regularisation
from ground_station.planner.types import PlanRequest
from odin_fc.model import N_STATES, N_THRUSTERS, VehicleModel, VehicleParams, dynamics_function

NX, NU = N_STATES, N_THRUSTERS
ARC_STEPS = 60
JUNCTION_STEPS = 8
N_STARTS = 4
T_MAX = 600.0


class StppLayout:
    """Indices of states, levels and durations in the STPP variable vector."""

    def __init__(self, p: int, split: bool) -> None:
        self.p, self.split = p, split
        self.nu = 2 * NU if split else NU
        self.n_steps = (p + 1) * ARC_STEPS + p * JUNCTION_STEPS
        self.n_nodes = self.n_steps + 1
        self.size = self.n_nodes * NX + (p + 1) * self.nu + (p + 1)
        # step k belongs to segment seg[k]: arcs 0..p as ("arc", j), junctions ("junction", j)
        self.arc_steps: list[np.ndarray] = []
        self.junction_steps: list[np.ndarray] = []
        k = 0
        for j in range(p + 1):
            self.arc_steps.append(np.arange(k, k + ARC_STEPS))
            k += ARC_STEPS
            if j < p:
                self.junction_steps.append(np.arange(k, k + JUNCTION_STEPS))
                k += JUNCTION_STEPS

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
            steps[ks] = xi[j] / ARC_STEPS
        for ks in self.junction_steps:
            steps[ks] = junction / JUNCTION_STEPS
        return np.concatenate([[0.0], np.cumsum(steps)])


def _gamma(u: ca.SX, split: bool) -> ca.SX:
    return u[0:NU] + u[NU:2 * NU] if split else u


@lru_cache(maxsize=16)
def stpp_problem(params: VehicleParams, p: int, junction: float,
                 criterion: str) -> tuple[StppLayout, BlockNLP]:
    split = criterion == "consumption"
    lay = StppLayout(p, split)
    nu = lay.nu
    nlp = BlockNLP(lay.size)
    f = dynamics_function(params)

    def arc_expr(z: ca.SX, _c: ca.SX) -> ca.SX:
        x, u, xi, xn = z[0:NX], z[NX:NX + nu], z[NX + nu], z[NX + nu + 1:2 * NX + nu + 1]
        g = _gamma(u, split)
        h = xi / ARC_STEPS
        return xn - x - h * f(x + 0.5 * h * f(x, g), g)

    rows = []
    for j, ks in enumerate(lay.arc_steps):
        jj = np.full(ks.size, j)
        rows.append(np.hstack([lay.x(ks), lay.level(jj), lay.xi(jj)[:, None], lay.x(ks + 1)]))
    arc_idx = np.vstack(rows)
    nlp.add_constraints("arc", arc_expr, arc_idx.shape[1], arc_idx)

    h_j = junction / JUNCTION_STEPS
    if p > 0:
        def junction_expr(z: ca.SX, c: ca.SX) -> ca.SX:
            x = z[0:NX]
            ga = _gamma(z[NX:NX + nu], split)
            gb = _gamma(z[NX + nu:NX + 2 * nu], split)
            xn = z[NX + 2 * nu:2 * NX + 2 * nu]
            g0 = (1 - c[0]) * ga + c[0] * gb
            g1 = (1 - c[1]) * ga + c[1] * gb
            return xn - x - h_j * f(x + 0.5 * h_j * f(x, g0), g1)

        rows, consts = [], []
        for j, ks in enumerate(lay.junction_steps):
            jj = np.full(ks.size, j)
            rows.append(np.hstack([lay.x(ks), lay.level(jj), lay.level(jj + 1), lay.x(ks + 1)]))
            i = np.arange(JUNCTION_STEPS)
            consts.append(np.stack([i / JUNCTION_STEPS, (i + 0.5) / JUNCTION_STEPS]))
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
    nlp.compile()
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


_JOB = None
_WORKER_SOLVER: list = []


def _stpp_worker(i: int) -> SolveOutcome:
    assert _JOB is not None
    run_start, make_solver = _JOB
    if not _WORKER_SOLVER:
        _WORKER_SOLVER.append(make_solver())
    return run_start(i, _WORKER_SOLVER[0])


def plan(params: VehicleParams, request: PlanRequest, x0, xT, lo, hi, progress: Progress | None,
         stages: list[dict]) -> dict:
    """Solve an STPP request; returns the pieces of a PlanResult."""
    p = int(request.p)
    junction = float(request.junction if request.junction is not None else params.junction_duration)
    criterion = "time" if request.criterion == "stpp-min-time" else "consumption"
    fixed_T = None if criterion == "time" else float(request.c_t or 0.0) * params.tmin_reference
    lay, nlp = stpp_problem(params, p, junction, criterion)
    model = VehicleModel(params)

    lbw = np.full(lay.size, -np.inf)
    ubw = np.full(lay.size, np.inf)
    jj = np.arange(p + 1)
    if lay.split:
        lbw[lay.level(jj)] = np.concatenate([lo, np.zeros(NU)])
        ubw[lay.level(jj)] = np.concatenate([np.zeros(NU), hi])
    else:
        lbw[lay.level(jj)] = lo
        ubw[lay.level(jj)] = hi
    lbw[lay.xi(jj)] = 0.0
    ubw[lay.xi(jj)] = T_MAX
    pitch = lay.x(np.arange(lay.n_nodes))[:, 4]
    lbw[pitch], ubw[pitch] = -PITCH_LIMIT, PITCH_LIMIT
    lbw[lay.x(0)] = ubw[lay.x(0)] = x0
    lbw[lay.x(lay.n_nodes - 1)] = ubw[lay.x(lay.n_nodes - 1)] = xT
    lbg = np.zeros(nlp.n_g)
    ubg = np.zeros(nlp.n_g)
    if fixed_T is None:
        lbg[-1], ubg[-1] = 0.0, T_MAX
    else:
        lbg[-1] = ubg[-1] = fixed_T - p * junction

    t_guess = fixed_T or ig.estimate_duration(x0, xT) * 1.1 + p * junction

    def run_start(i: int, solver: Solver) -> SolveOutcome:
        start = ig.starts(N_STARTS)[i]
        duration = fixed_T or t_guess * start.duration_factor
        w0 = _guess(lay, model, x0, xT, duration, junction, start, lo, hi)
        solver.set_stage(f"stpp start {i + 1}/{N_STARTS}")
        return solver.run(w0, lbw, ubw, lbg, ubg)

    n_workers = workers()
    if n_workers > 1:
        global _JOB
        _JOB = (run_start, lambda: Solver(nlp, f"stpp_{criterion}_{p}", max_iter=COARSE_MAX_ITER))
        with mp.get_context("fork").Pool(n_workers) as pool:
            outcomes = []
            for i, out in enumerate(pool.imap(_stpp_worker, range(N_STARTS))):
                outcomes.append(out)
                if progress is not None:
                    progress({"stage": f"stpp start {i + 1}/{N_STARTS}", "iteration": out.iterations,
                              "objective": out.objective, "inf_pr": 0.0, "status": out.status})
        _JOB = None
    else:
        solver = Solver(nlp, f"stpp_{criterion}_{p}", progress=progress, max_iter=COARSE_MAX_ITER,
                        lbg=lbg, ubg=ubg)
        outcomes = [run_start(i, solver) for i in range(N_STARTS)]
    best = None
    for i, out in enumerate(outcomes):
        stages.append({"stage": f"stpp start {i + 1}/{N_STARTS}", "status": out.status,
                       "iterations": out.iterations, "seconds": round(out.seconds, 3),
                       "objective": out.objective, "compiled": nlp.compile_note, "workers": n_workers})
        if out.success and (best is None or out.objective < best.objective):
            best = out
    if best is None:
        what = f"T = {fixed_T:.3f} s" if fixed_T else "any T"
        raise PlanningError(
            f"STPP_{p}: no plan with {p} switching times and {junction} s junctions reaches χT in {what} "
            f"(none of {N_STARTS} starts converged; statuses: "
            + ", ".join(sorted({s['status'] for s in stages if 'status' in s})) + ")")
    states, gamma, xi = lay.unpack(best.w)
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
            "states": states, "knot_times": knot_times, "knot_thrusts": knot_thrusts}
