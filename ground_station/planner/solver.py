"""IPOPT settings (one set for every case), progress callback and honest status reporting."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

# The bundled OpenBLAS would otherwise start threads for MUMPS's small dense fronts; on a 2-core
# machine that costs more than it gains (measured: see docs/planner.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

#: IPOPT statuses that count as a solved problem.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: The one set of IPOPT options used for every case (no per-case tuning).
BASE_OPTIONS: dict[str, Any] = {
    "ipopt.linear_solver": "mumps",
    "ipopt.mu_strategy": "adaptive",
    "ipopt.mu_oracle": "loqo",
    "ipopt.tol": 1e-7,
    "ipopt.constr_viol_tol": 1e-8,
    "ipopt.acceptable_tol": 1e-5,
    "ipopt.acceptable_constr_viol_tol": 1e-7,
    "ipopt.acceptable_iter": 10,
    "ipopt.max_iter": 1500,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
}

#: Extra options for a warm-started solve (the initial point is already near an optimum).
WARM_OPTIONS: dict[str, Any] = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-6,
    "ipopt.warm_start_bound_frac": 1e-6,
    "ipopt.warm_start_slack_bound_push": 1e-6,
    "ipopt.warm_start_slack_bound_frac": 1e-6,
    "ipopt.warm_start_mult_bound_push": 1e-6,
    "ipopt.mu_strategy": "monotone",
    "ipopt.mu_init": 1e-4,
}

#: Extra IPOPT options of a solve, as hashable (name, value) pairs.
IpoptOptions = tuple[tuple[str, Any], ...]

#: IPOPT options of the solves that start far from feasible: the STPP last resort
#: (``stpp.from_min_time``) and the mission replanner (the shooting grid). In the last resort, on
#: the reference grid's dense-column KKT systems, the Hessian perturbation of IPOPT's inertia
#: correction climbed to 1e13–1e15: its Schur pivots (~1/perturbation) fall below
#: MUMPS's relative pivot threshold, MUMPS delays them and the fill-in grows, and one start ran
#: 2 029 s for its 400 iterations. Capping the perturbation (1e4 instead of 1e20; an iterate
#: that needs more goes to the restoration phase) bounds the factorisations: a start's 400
#: iterations then took 2–112 s wall. The converging solves measured needed at most ~1e2, so
#: they run as before. docs/planner.md, "Bounded linear algebra in the last resort" and "... in the
#: replanner".
FAR_START_OPTIONS: IpoptOptions = (("ipopt.max_hessian_perturbation", 1e4),)

#: Iteration cap of one coarse start: a start that has not converged by then is rarely the best.
COARSE_MAX_ITER = 400

Progress = Callable[[dict], None]


class _IterationCallback(ca.Callback):
    """Forwards IPOPT iterations to a ``progress`` function as plain dicts."""

    def __init__(self, name: str, n_w: int, n_g: int, stage: str, progress: Progress,
                 lbg: np.ndarray, ubg: np.ndarray) -> None:
        ca.Callback.__init__(self)
        self.n_w, self.n_g = n_w, n_g
        self.stage, self.progress = stage, progress
        self.lbg, self.ubg = lbg, ubg
        self.iteration = 0
        self.construct(name, {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_w)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.n_g)
        if name == "f":
            return ca.Sparsity.dense(1)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        g = np.asarray(arg[ca.nlpsol_out().index("g")]).ravel()
        inf_pr = float(np.max(np.maximum(self.lbg - g, 0.0) + np.maximum(g - self.ubg, 0.0), initial=0.0))
        self.progress({"stage": self.stage, "iteration": self.iteration,
                       "objective": float(arg[ca.nlpsol_out().index("f")]), "inf_pr": inf_pr})
        self.iteration += 1
        return [0]


@dataclass
class SolveOutcome:
    """What one IPOPT run returned."""

    w: np.ndarray
    lam_w: np.ndarray
    lam_g: np.ndarray
    objective: float
    status: str
    iterations: int
    seconds: float
    success: bool
    info: dict = field(default_factory=dict)
    #: CPU seconds of the run in the process that ran it, and of them the NLP function evaluations
    #: (CasADi's t_proc_nlp_*): the rest is IPOPT itself, mostly the MUMPS factorisations.
    cpu_seconds: float = 0.0
    eval_cpu_seconds: float = 0.0


def evaluation_cpu(stats: dict) -> float:
    """CPU seconds IPOPT spent in the NLP's functions (f, g, gradients, Jacobian, Hessian)."""
    return float(sum(v for k, v in stats.items()
                     if k.startswith("t_proc_nlp_") and isinstance(v, (int, float))))


class Solver:
    """An IPOPT solver for one block NLP, reusable across starts (same structure, new bounds)."""

    def __init__(self, nlp, name: str, warm: bool = False, progress: Progress | None = None,
                 stage: str = "", lbg: np.ndarray | None = None, ubg: np.ndarray | None = None,
                 max_iter: int | None = None, options: IpoptOptions = ()) -> None:
        opts = dict(BASE_OPTIONS)
        if warm:
            opts.update(WARM_OPTIONS)
        if max_iter is not None:
            opts["ipopt.max_iter"] = max_iter
        opts.update(options)  # e.g. FAR_START_OPTIONS
        self._callback = None
        if progress is not None:
            lbg_a = np.zeros(nlp.n_g) if lbg is None else lbg
            ubg_a = np.zeros(nlp.n_g) if ubg is None else ubg
            self._callback = _IterationCallback(f"{name}_cb", nlp.n_w, nlp.n_g, stage, progress,
                                                lbg_a, ubg_a)
            opts["iteration_callback"] = self._callback
        self.n_w, self.n_g = nlp.n_w, nlp.n_g
        self.fn = nlp.nlpsol(name, opts)

    def set_stage(self, stage: str) -> None:
        if self._callback is not None:
            self._callback.stage = stage
            self._callback.iteration = 0

    def run(self, w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray, lbg: np.ndarray | float = 0.0,
            ubg: np.ndarray | float = 0.0, lam_w0: np.ndarray | None = None,
            lam_g0: np.ndarray | None = None) -> SolveOutcome:
        args: dict[str, Any] = {"x0": np.clip(w0, lbw, ubw), "lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg}
        if lam_w0 is not None:
            args["lam_x0"] = lam_w0
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            res = self.fn(**args)
        except RuntimeError as exc:  # an evaluation error inside IPOPT (NaN etc.)
            return SolveOutcome(np.asarray(w0, float), np.zeros(self.n_w), np.zeros(self.n_g), float("nan"),
                                f"Error: {exc}".splitlines()[0][:200], 0, time.perf_counter() - t0, False,
                                cpu_seconds=time.process_time() - c0)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        stats = self.fn.stats()
        status = str(stats.get("return_status", "unknown"))
        return SolveOutcome(
            w=np.asarray(res["x"]).ravel(),
            lam_w=np.asarray(res["lam_x"]).ravel(),
            lam_g=np.asarray(res["lam_g"]).ravel(),
            objective=float(res["f"]),
            status=status,
            iterations=int(stats.get("iter_count", 0)),
            seconds=seconds,
            success=status in SUCCESS_STATUSES,
            cpu_seconds=cpu,
            eval_cpu_seconds=evaluation_cpu(stats),
        )
