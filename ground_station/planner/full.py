"""Min-time and min-consumption on the full problem: multi-start on a coarse grid, then refine.

Strategy (the same for every case; nothing here depends on the boundary states or failures):
1. ``COARSE_N`` intervals, ``N_STARTS`` seeded starts from :func:`initial_guess.starts` (smooth
   path guesses with pose excursions, thrust from inverse dynamics). Cheap: ~0.5 s each.
2. With failed thrusters, one more candidate by homotopy: the fully actuated problem from the
   plain start, then the failed thrusters' bounds shrunk to zero over :data:`HOMOTOPY` warm-started
   solves (the survivors learn to do the failed ones' work gradually; this finds optima that no
   cold start from a path guess reaches, and it needs no per-case setting).
3. The best converged coarse candidate (:func:`multistart.choose`: ties to the lower index) is
   carried to the requested N (for min consumption via ``MID_N``), each a warm-started solve
   (states, thrust and multipliers interpolated).
4. Only when that fails (no coarse start converged, or the refinement did not): the same search
   on the relaxed problem, the final state in a ball of radius ``TERMINAL_RADIUS`` (half the
   success tolerance) around χT instead of on it. A weakly controllable mode (with {1,2,6} or
   {2,5,6} failed, thrusters 4 and 8 give equal roll and pitch torques; only the gyroscopic
   coupling moves roll against pitch) can make the exact target locally infeasible on a fine
   grid while a plan ending within the tolerance exists; the coarse RK2 grid then "reaches" χT
   only through its integration error.

Every budget is an iteration count; the result does not depend on the machine's load or on the
number of worker processes (outcomes are kept in start order).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
from dataclasses import dataclass

import numpy as np

from ground_station.planner import initial_guess as ig
from ground_station.planner.multistart import choose
from ground_station.planner.solver import COARSE_MAX_ITER, Progress, SolveOutcome, Solver
from ground_station.planner.transcription import (
    TERMINAL_RADII,
    TERMINAL_RADIUS,
    Layout,
    bounds,
    full_problem,
    g_bounds,
    homotopy_box,
    reduced_thrusters,
)
from odin_fc.model import VehicleModel, VehicleParams

COARSE_N = 40
MID_N = 200
N_STARTS = 8
T_RANGE = (0.5, 600.0)
#: Scale of the failed thrusters' bounds along the homotopy (1 = fully actuated, then down to 0).
HOMOTOPY = (0.5, 0.25, 0.1, 0.0)


@dataclass
class Level:
    """A solve on one grid."""

    lay: Layout
    outcome: SolveOutcome

    @property
    def duration(self) -> float:
        return float(self.lay.unpack(self.outcome.w)[2].sum())


class FullPlanner:
    """Solves one full-problem request (criterion "time" or "consumption")."""

    def __init__(self, params: VehicleParams, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray,
                 hi: np.ndarray, criterion: str, duration: float | None,
                 progress: Progress | None, stages: list[dict]) -> None:
        self.params, self.model = params, VehicleModel(params)
        self.x0, self.xT, self.lo, self.hi = x0, xT, lo, hi
        self.criterion, self.fixed_T = criterion, duration
        self.progress, self.stages = progress, stages
        #: solve the relaxed problem (terminal ball, step 4 of the module doc), and its final radius
        self.relaxed = False
        self.radius = 0.0

    def _bounds(self, lay: Layout, scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds; ``scale`` gives the failed thrusters ``scale`` × their healthy range."""
        n = lay.n
        h_range = (self.fixed_T / n,) * 2 if self.fixed_T else (T_RANGE[0] / n, T_RANGE[1] / n)
        lo, hi = self.lo, self.hi
        if scale is not None:
            lo, hi = homotopy_box(self.params.thrust_min, self.params.thrust_max, lo, hi, scale)
        return bounds(lay, self.x0, self.xT, lo, hi, h_range)

    def failed_mask(self) -> np.ndarray:
        """Thrusters whose requested box is narrower than the healthy one (failed, stuck, weak)."""
        return reduced_thrusters(self.params.thrust_min, self.params.thrust_max, self.lo, self.hi)

    def _record(self, stage: str, lay: Layout, out: SolveOutcome, extra: dict | None = None) -> None:
        entry = {"stage": stage, "n": lay.n, "status": out.status, "iterations": out.iterations,
                 "seconds": round(out.seconds, 3), "cpu": round(out.cpu_seconds, 3),
                 "eval_cpu": round(out.eval_cpu_seconds, 3), "objective": out.objective,
                 "duration": float(lay.unpack(out.w)[2].sum()) if out.success else None}
        entry.update(extra or {})
        self.stages.append(entry)

    def _start(self, solver: Solver, lay: Layout, n: int, i: int, n_starts: int,
               lbw: np.ndarray, ubw: np.ndarray, full_thrust: bool = False) -> SolveOutcome:
        start = ig.starts(n_starts)[i]
        t_guess = self.fixed_T or ig.estimate_duration(self.x0, self.xT)
        duration = self.fixed_T or t_guess * start.duration_factor
        states = ig.path_guess(self.x0, self.xT, duration, n, start)
        lo, hi = (self.params.thrust_min, self.params.thrust_max) if full_thrust else (self.lo, self.hi)
        thrust = ig.inverse_dynamics_thrust(self.model, states, duration, np.asarray(lo, float),
                                            np.asarray(hi, float))
        solver.set_stage(f"coarse start {i + 1}/{n_starts}")
        lbg, ubg = g_bounds(lay, solver.n_g)
        return solver.run(lay.pack(states, thrust, duration / n), lbw, ubw, lbg, ubg)

    def homotopy(self, lay: Layout, nlp) -> SolveOutcome | None:
        """The fully actuated plain start, then the failed thrusters' bounds shrunk to 0 (warm).

        None when the vehicle has no failed thruster here (the regular starts cover that case).
        """
        if not np.any(self.failed_mask()):
            return None
        cold = Solver(nlp, f"coarse_{self.criterion}_{lay.n}", progress=self.progress,
                      max_iter=COARSE_MAX_ITER)
        lbw, ubw = self._bounds(lay, scale=1.0)
        out = self._start(cold, lay, lay.n, 0, 1, lbw, ubw, full_thrust=True)
        self._record("homotopy scale 1", lay, out)
        warm = Solver(nlp, f"homotopy_{self.criterion}_{lay.n}", warm=True, progress=self.progress,
                      max_iter=COARSE_MAX_ITER)
        for scale in HOMOTOPY:
            if not out.success:
                return out
            lbw, ubw = self._bounds(lay, scale=scale)
            warm.set_stage(f"homotopy scale {scale:g}")
            out = warm.run(out.w, lbw, ubw, *g_bounds(lay, warm.n_g), lam_w0=out.lam_w, lam_g0=out.lam_g)
            self._record(f"homotopy scale {scale:g}", lay, out)
        return out

    def coarse(self, n: int = COARSE_N, n_starts: int = N_STARTS) -> Level | None:
        """Multi-start on a coarse grid; the best converged start, or None if none converged.

        The starts are independent, so they run in ``workers()`` forked processes when that is
        safe; the result does not depend on it (outcomes in start order, then the homotopy
        candidate; best objective, near-ties to the lower index).
        """
        lay, nlp = full_problem(self.params, n, self.criterion, self.relaxed)
        lbw, ubw = self._bounds(lay)
        n_workers = workers()
        outcomes: list[SolveOutcome]
        if n_workers > 1 and n_starts > 1:
            global _WORKER_SELF
            _WORKER_SELF = (self, n, n_starts)
            ctx = mp.get_context("fork")
            with ctx.Pool(n_workers) as pool:
                outcomes = []
                for i, out in enumerate(pool.imap(_coarse_worker, range(n_starts))):
                    outcomes.append(out)
                    if self.progress is not None:
                        self.progress({"stage": f"coarse start {i + 1}/{n_starts}",
                                       "iteration": out.iterations, "objective": out.objective,
                                       "inf_pr": 0.0, "status": out.status})
            _WORKER_SELF = None
        else:
            solver = Solver(nlp, f"coarse_{self.criterion}_{n}", progress=self.progress,
                            max_iter=COARSE_MAX_ITER)
            outcomes = [self._start(solver, lay, n, i, n_starts, lbw, ubw) for i in range(n_starts)]
        for i, out in enumerate(outcomes):
            self._record(f"coarse start {i + 1}/{n_starts}", lay, out,
                         {"compiled": nlp.compile_note, "workers": n_workers})
        chained = self.homotopy(lay, nlp)
        if chained is not None:
            outcomes.append(chained)
        choice = choose(outcomes)
        self.stages.append(choice.summary() | {"homotopy": chained is not None})
        return None if choice.index is None else Level(lay, outcomes[choice.index])

    def refine(self, level: Level, n: int) -> Level:
        """Warm-started solve on ``n`` intervals from a solution on a coarser grid."""
        old, out = level.lay, level.outcome
        lay, nlp = full_problem(self.params, n, self.criterion, self.relaxed)
        lbg, ubg = g_bounds(lay, nlp.n_g)
        solver = Solver(nlp, f"fine_{self.criterion}_{n}" + ("_relaxed" if self.relaxed else ""), warm=True,
                        progress=self.progress, lbg=lbg, ubg=ubg)
        stage = f"refine {old.n} -> {n}" + (" (relaxed)" if self.relaxed else "")
        solver.set_stage(stage)
        lbw, ubw = self._bounds(lay)
        states, _, h = old.unpack(out.w)
        k_old = np.arange(old.n)
        thrust_old = out.w[old.u(k_old)]
        w0 = lay.pack(ig.resample_states(states, n), ig.resample_controls(thrust_old, n), h.sum() / n)
        # Multipliers: the RK2 ones are discrete costates (grid independent); the bound
        # multipliers of the thrust scale with the step h.
        costate = out.lam_g[: 12 * old.n].reshape(old.n, 12)
        costate = ig.resample_states(np.vstack([costate[:1], costate]), n)[1:]
        lam_g0 = np.concatenate([costate.ravel(), np.zeros(nlp.n_g - 12 * n)])
        lam_w0 = np.zeros(lay.size)
        lam_w0[lay.u(np.arange(n))] = ig.resample_controls(out.lam_w[old.u(k_old)], n) * (old.n / n)
        lam_w0[lay.x(0)] = out.lam_w[old.x(0)]
        if old.relaxed == lay.relaxed:  # the multipliers of the end bounds mean the same thing
            end_old, end_new = (old.target(), lay.target()) if lay.relaxed else (old.x(old.n), lay.x(n))
            lam_w0[end_new] = out.lam_w[end_old]
        res = solver.run(w0, lbw, ubw, lbg, ubg, lam_w0=lam_w0, lam_g0=lam_g0)
        self._record(stage, lay, res)
        return Level(lay, res)

    def solve(self, n: int) -> Level | None:
        """The whole strategy; None when no coarse start converged (a failed refinement is returned).

        When the exact problem fails (no converged coarse start, or a failed refinement), the
        relaxed one is tried (step 4 of the module doc): from the exact coarse optimum when there
        is one, else from its own coarse multi-start. Its level is returned when it converges.
        """
        best = self.coarse(min(COARSE_N, n))
        exact = None if best is None else self.carry(best, n)
        if exact is not None and exact.outcome.success:
            return exact
        self.relaxed = True
        why = ("no coarse start converged" if exact is None else
               f"the exact refinement ended {exact.outcome.status}")
        self.stages.append({"stage": "relaxed terminal", "radius": TERMINAL_RADIUS, "reason": why})
        start = best if best is not None else self.coarse(min(COARSE_N, n))
        relaxed = None if start is None else self.carry(start, n)
        if relaxed is not None and relaxed.outcome.success:
            return self.shrink(relaxed)
        self.relaxed = False
        return exact

    def shrink(self, level: Level) -> Level:
        """A converged relaxed level, re-solved (warm) with the ball shrunk through ``TERMINAL_RADII``.

        The smallest radius that still converges is kept (``self.radius``, recorded in the stages).
        """
        lay, nlp = full_problem(self.params, level.lay.n, self.criterion, True)
        solver = Solver(nlp, f"shrink_{self.criterion}_{lay.n}", warm=True, progress=self.progress)
        lbw, ubw = self._bounds(lay)
        self.radius = TERMINAL_RADIUS
        for radius in TERMINAL_RADII:
            if radius >= self.radius:
                continue
            solver.set_stage(f"relaxed radius {radius:g}")
            out = solver.run(level.outcome.w, lbw, ubw, *g_bounds(lay, nlp.n_g, radius),
                             lam_w0=level.outcome.lam_w, lam_g0=level.outcome.lam_g)
            self._record(f"relaxed radius {radius:g}", lay, out)
            if not out.success:
                break
            level, self.radius = Level(lay, out), radius
        self.stages.append({"stage": "relaxed radius", "radius": self.radius})
        return level

    def carry(self, best: Level, n: int) -> Level:
        """Refine a converged solution to ``n`` intervals (min consumption via ``MID_N``)."""
        level = best
        # Min consumption (LP-like, bang-off-bang) converges far better through an intermediate
        # grid (measured 403 vs 654 fine iterations); min time does not need it (74 fine
        # iterations direct vs 51 + 259 on N = 200).
        if self.criterion == "consumption" and n > 1.5 * MID_N and best.lay.n < MID_N:
            mid = self.refine(level, MID_N)
            if mid.outcome.success:
                level = mid
        if level.lay.n != n:
            level = self.refine(level, n)
        return level


_WORKER_SELF: tuple[FullPlanner, int, int] | None = None


def workers() -> int:
    """Processes for the coarse multi-start: $ODIN_PLANNER_WORKERS, default min(2, cores).

    Forking is only used from a single-threaded process on a platform that has it.
    """
    try:
        wanted = int(os.environ.get("ODIN_PLANNER_WORKERS", "0"))
    except ValueError:
        wanted = 0
    if wanted <= 0:
        wanted = min(2, os.cpu_count() or 1)
    if wanted > 1 and ("fork" not in mp.get_all_start_methods() or threading.active_count() > 1):
        return 1
    return wanted


def _coarse_worker(i: int) -> SolveOutcome:
    assert _WORKER_SELF is not None
    planner, n, n_starts = _WORKER_SELF
    lay, nlp = full_problem(planner.params, n, planner.criterion, planner.relaxed)
    key = (planner.criterion, n, planner.relaxed)
    solver = _WORKER_SOLVERS.get(key)
    if solver is None:
        solver = Solver(nlp, f"coarse_{planner.criterion}_{n}", max_iter=COARSE_MAX_ITER)
        _WORKER_SOLVERS[key] = solver
    lbw, ubw = planner._bounds(lay)
    return planner._start(solver, lay, n, i, n_starts, lbw, ubw)


_WORKER_SOLVERS: dict[tuple[str, int, bool], Solver] = {}
