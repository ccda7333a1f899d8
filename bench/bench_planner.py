"""Planner benchmark: solve time, IPOPT iterations and problem size; NLP solvers side by side.

    python bench/bench_planner.py [--repeat 3] [--out bench/results/planner.json] [--cases a,b]
    python bench/bench_planner.py --solvers ipopt,fatrop,sqp-hpipm --solver-grid 100
    python bench/bench_planner.py --stpp-layouts

Cases: min-time at N = 250, 500, 1000, 2000 (fully actuated, rest to (5, 4, 1)), minimum
consumption at c_T = 2, N = 1000, and STPP_2 min-consumption at c_T = 2. Reports medians (wall and
CPU) over the repeats, the machine, the library versions and the load average (other processes on
this 2-core machine skew wall timings; CPU seconds are steadier). ``ok`` means every run solved
*and* the median wall time met the case's target (cases without a target: every run solved).

``--solvers``: the same RK2 minimum-time transcription (states, thrust and step per interval, the
step linked interval to interval, as ``ground_station/planner/transcription.py``), from the same
initial guess, solved cold by IPOPT+MUMPS, fatrop (structure detected) and SQP with hpipm QPs; one
line per solver with its ratio to IPOPT. ``--warm``: the planner's own situation instead, the
fine-grid refinement started from the coarse (N = 40) multi-start optimum, each solver from the
same resampled point, plus the planner's block-NLP IPOPT refinement (``ipopt-block``) for
reference; set-up (building the solver: expansion, structure detection) is timed apart.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import casadi as ca

from ground_station.planner import PlanRequest, solve

sys.path.insert(0, str(Path(__file__).resolve().parent))
import planner_profile  # bench/planner_profile.py

XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)
CASES = {
    "min-time-250": PlanRequest("min-time", np.zeros(12), XT, n_intervals=250),
    "min-time-500": PlanRequest("min-time", np.zeros(12), XT, n_intervals=500),
    "min-time-1000": PlanRequest("min-time", np.zeros(12), XT, n_intervals=1000),
    "min-time-2000": PlanRequest("min-time", np.zeros(12), XT, n_intervals=2000),
    "min-consumption-1000": PlanRequest("min-consumption", np.zeros(12), XT, c_t=2.0, n_intervals=1000),
    "stpp2-min-consumption": PlanRequest("stpp-min-consumption", np.zeros(12), XT, c_t=2.0, p=2),
}
TARGETS = {"min-time-1000": 10.0, "min-consumption-1000": 20.0, "stpp2-min-consumption": 2.0}
SOLVERS = ("ipopt", "fatrop", "sqp-hpipm")


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    libs = glob.glob(os.path.join(os.path.dirname(ca.__file__), "libipopt.so.*.*"))
    ipopt = "unknown"
    if libs:
        # libipopt.so.3.14.19 -> 3.14.19
        ipopt = sorted(libs, key=len)[-1].split("libipopt.so.")[-1]
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "casadi": ca.__version__, "ipopt": ipopt,
            "linear_solver": "mumps", "numpy": np.__version__}


def _children_cpu() -> float:
    """User + system CPU seconds of this process's finished (waited-for) children."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_case(name: str, request: PlanRequest, repeat: int) -> dict:
    runs = []
    for _ in range(repeat):
        load_before = os.getloadavg()
        cpu0, kids0 = time.process_time(), _children_cpu()
        res = solve(request)
        cpu = time.process_time() - cpu0  # this process only
        cpu_all = cpu + _children_cpu() - kids0  # + the multi-start worker processes (reaped at pool exit)
        profile = planner_profile.phases(res.stages, cpu_all)
        coarse = sum(s.get("seconds", 0.0) for s in res.stages if "start" in s["stage"])
        refine = sum(s.get("seconds", 0.0) for s in res.stages if s["stage"].startswith("refine"))
        runs.append({
            "success": res.success, "status": res.status, "solve_time": res.solve_time,
            "iterations": res.iterations, "n_variables": res.n_variables, "duration": res.duration,
            "consumption": res.consumption, "final_state_error": res.final_state_error, "cpu_seconds": cpu,
            "cpu_seconds_with_workers": cpu_all,
            "coarse_seconds": coarse, "refine_seconds": refine,
            "refine_iterations": [s["iterations"] for s in res.stages if s["stage"].startswith("refine")],
            "load_before": load_before, "load_after": os.getloadavg(),
            "profile": [ph.as_dict() for ph in profile], "limit": planner_profile.limit(profile),
        })
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("solve_time", "iterations", "duration", "consumption", "final_state_error",
                     "coarse_seconds", "refine_seconds", "cpu_seconds", "cpu_seconds_with_workers")}
    target = TARGETS.get(name)
    solved = all(r["success"] for r in runs)
    # the run at the median wall time stands for the case in the profile
    median_run = sorted(range(len(runs)), key=lambda i: runs[i]["solve_time"])[(len(runs) - 1) // 2]
    return {"median_run": median_run, "case": name, "criterion": request.criterion,
            "n_intervals": request.n_intervals,
            "n_variables": runs[0]["n_variables"], "all_success": solved,
            "ok": solved and (target is None or med["solve_time"] <= target),
            "median": med, "target_seconds": target, "runs": runs}


def print_targets(results: list[dict]) -> None:
    """For every case with a target: met or not, and the median run's profile with what limits it."""
    for r in results:
        tgt = r["target_seconds"]
        if tgt is None:
            continue
        run = r["runs"][r["median_run"]]
        verdict = "met" if r["ok"] else "NOT met"
        print(f"\ntarget {r['case']}: median wall {r['median']['solve_time']:.2f} s ≤ {tgt:g} s {verdict} "
              f"(CPU incl. workers {r['median']['cpu_seconds_with_workers']:.2f} s, load "
              f"{run['load_before'][0]:.1f}); profile of the median run:")
        print(planner_profile.table([planner_profile.Phase.from_dict(d) for d in run["profile"]]))
        print(f"    {run['limit']}")


def min_time_nlp(n: int, warm_from: Any = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """The RK2 min-time transcription in plain SX (stage order x_k, h_k, γ_k) and its bounds/guess.

    ``warm_from``: a coarse ``full.Level`` whose states and thrust, resampled to ``n``, are the guess.
    """
    from ground_station.planner import initial_guess as ig
    from ground_station.planner.transcription import PITCH_LIMIT, REGULARISATION
    from odin_fc.model import VehicleModel, default_params, dynamics_function

    params = default_params()
    f, model = dynamics_function(params), VehicleModel(params)
    lo, hi = np.array(params.thrust_min, float), np.array(params.thrust_max, float)
    t0 = ig.estimate_duration(np.zeros(12), XT)
    states = ig.path_guess(np.zeros(12), XT, t0, n)
    thrust = ig.inverse_dynamics_thrust(model, states, t0, lo, hi)
    if warm_from is not None:
        coarse_states, coarse_thrust, coarse_h = warm_from.lay.unpack(warm_from.outcome.w)
        states, thrust = ig.resample_states(coarse_states, n), ig.resample_controls(coarse_thrust, n)
        t0 = float(coarse_h.sum())
    xs = [ca.SX.sym(f"x{k}", 12) for k in range(n + 1)]
    hs = [ca.SX.sym(f"h{k}") for k in range(n + 1)]
    us = [ca.SX.sym(f"u{k}", 8) for k in range(n)]
    w: list[Any] = []
    g: list[Any] = []
    lbw: list[float] = []
    ubw: list[float] = []
    w0: list[float] = []
    cost: Any = 0
    for k in range(n + 1):
        w += [xs[k], hs[k]]
        if k in (0, n):
            fixed = list(np.zeros(12) if k == 0 else XT)
            lbw += fixed
            ubw += fixed
        else:
            lbw += [-np.inf] * 4 + [-PITCH_LIMIT] + [-np.inf] * 7
            ubw += [np.inf] * 4 + [PITCH_LIMIT] + [np.inf] * 7
        lbw.append(0.5 / n)
        ubw.append(600.0 / n)
        w0 += [*states[k], t0 / n]
        if k < n:
            w.append(us[k])
            lbw += list(lo)
            ubw += list(hi)
            w0 += list(thrust[k])
            x, h, u = xs[k], hs[k], us[k]
            g += [xs[k + 1] - (x + h * f(x + 0.5 * h * f(x, u), u)), hs[k + 1] - h]
            cost += h + REGULARISATION * h * ca.sumsqr(u / 10.0)
    nlp = {"x": ca.vertcat(*w), "f": cost, "g": ca.vertcat(*g)}
    n_g = int(nlp["g"].shape[0])
    return nlp, {"x0": w0, "lbx": lbw, "ubx": ubw, "lbg": [0.0] * n_g, "ubg": [0.0] * n_g}


def _coarse_level() -> Any:
    """The planner's coarse min-time optimum (fully actuated, N = 40 multi-start)."""
    from ground_station.planner import full
    from odin_fc.model import default_params, thrust_bounds

    params = default_params()
    lo, hi = thrust_bounds(params, ())
    return full.FullPlanner(params, np.zeros(12), XT, lo, hi, "time", None, None, []).coarse()


def _block_refinement(n: int, coarse: Any) -> dict[str, Any]:
    """The planner's own refinement (block NLP, IPOPT+MUMPS, warm multipliers) from ``coarse``."""
    from ground_station.planner import full
    from odin_fc.model import default_params, thrust_bounds

    params = default_params()
    lo, hi = thrust_bounds(params, ())
    planner = full.FullPlanner(params, np.zeros(12), XT, lo, hi, "time", None, None, [])
    cpu0 = time.process_time()
    full.full_problem(params, n, "time")  # build (cached compiled blocks) apart from the solve
    setup = time.process_time() - cpu0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    level = planner.refine(coarse, n)
    return {"solver": "ipopt-block", "n_intervals": n, "success": level.outcome.success,
            "status": level.outcome.status, "iterations": level.outcome.iterations, "T": level.duration,
            "setup_cpu_s": setup, "wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0,
            "load": os.getloadavg()[0]}


def compare_solvers(n: int, names: list[str], warm: bool = False) -> list[dict[str, Any]]:
    """Each NLP solver on the same transcription and guess: status, iterations, T, wall and CPU.

    ``warm``: from the planner's coarse optimum (see the module doc); the block-NLP refinement added.
    """
    coarse = _coarse_level() if warm else None
    nlp, args = min_time_nlp(n, coarse)
    n_g = len(args["lbg"])
    rows: list[dict[str, Any]] = []
    opts: dict[str, Any]
    for name in names:
        setup0 = time.process_time()
        if name == "ipopt":
            opts = {"ipopt.linear_solver": "mumps", "ipopt.mu_strategy": "adaptive", "ipopt.tol": 1e-7,
                    "ipopt.max_iter": 3000, "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
            if warm:  # the planner's warm options (solver.WARM_OPTIONS), primal point only
                opts.update({"ipopt.mu_strategy": "monotone", "ipopt.mu_init": 1e-4,
                             "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6})
            solver = ca.nlpsol("cmp_ipopt", "ipopt", nlp, opts)
        elif name == "fatrop":
            opts = {"structure_detection": "auto", "equality": [True] * n_g, "expand": True,
                    "print_time": False, "fatrop.print_level": 0, "fatrop.max_iter": 3000, "fatrop.tol": 1e-7}
            solver = ca.nlpsol("cmp_fatrop", "fatrop", nlp, opts)
        elif name == "sqp-hpipm":
            qp = {"N": n, "nx": [13] * (n + 1), "nu": [8] * n + [0], "ng": [0] * (n + 1),
                  "hpipm.iter_max": 200, "error_on_fail": False}
            opts = {"qpsol": "hpipm", "qpsol_options": qp, "expand": True, "max_iter": 300,
                    "convexify_strategy": "regularize", "convexify_margin": 1e-6, "print_time": False,
                    "print_iteration": False, "print_header": False, "print_status": False}
            solver = ca.nlpsol("cmp_sqp", "sqpmethod", nlp, opts)
        else:
            raise SystemExit(f"unknown solver {name!r}: one of {', '.join(SOLVERS)}")
        setup = time.process_time() - setup0
        wall0, cpu0 = time.perf_counter(), time.process_time()
        res = solver(**args)
        stats = solver.stats()
        x = np.asarray(res["x"]).ravel()
        steps = x[12 + np.arange(n) * 21]  # stage k: x_k (12), h_k, γ_k (8)
        rows.append({"solver": name, "n_intervals": n, "success": bool(stats.get("success")),
                     "status": str(stats.get("return_status")),
                     "iterations": int(stats.get("iter_count", -1)),
                     "T": float(steps.sum()), "objective": float(res["f"]), "setup_cpu_s": setup,
                     "wall_s": time.perf_counter() - wall0,
                     "cpu_s": time.process_time() - cpu0, "load": os.getloadavg()[0]})
    if coarse is not None:
        rows.append(_block_refinement(n, coarse))
    base = next((r for r in rows if r["solver"] == "ipopt"), None)
    for r in rows:
        r["cpu_ratio_to_ipopt"] = None if base is None else r["cpu_s"] / base["cpu_s"]
    return rows


def compare_stpp_layouts(starts: int = 2) -> list[dict[str, Any]]:
    """STPP_2 C2 (fully actuated, reference grid) on the plain and the banded layout, same starts."""
    from dataclasses import replace

    from ground_station.planner import stpp
    from odin_fc.model import default_params, thrust_bounds

    params = default_params()
    lo, hi = thrust_bounds(params, ())
    rows: list[dict[str, Any]] = []
    for banded in (False, True):
        grid = replace(stpp.REFERENCE_GRID, banded=banded)
        prob = stpp.problem(params, 2, params.junction_duration, "consumption", grid)
        policy = stpp.MultistartPolicy(n_starts=starts, parallel=False)
        stages: list[dict] = []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        duration = 2.0 * params.tmin_reference
        sol = stpp.multistart(prob, np.zeros(12), XT, lo, hi, duration, policy, None, stages)
        cpu = time.process_time() - cpu0
        iters = sum(s.get("iterations", 0) for s in stages)
        rows.append({"layout": "banded" if banded else "plain", "n_variables": prob.lay.size,
                     "n_constraints": prob.nlp.n_g, "iterations": iters, "objective": sol.objective,
                     "wall_s": time.perf_counter() - wall0, "cpu_s": cpu,
                     "cpu_ms_per_iteration": 1e3 * cpu / iters,
                     "load": os.getloadavg()[0]})
    for r in rows:
        r["cpu_ratio_to_plain"] = r["cpu_s"] / rows[0]["cpu_s"]
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="bench/results/planner.json")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    ap.add_argument("--solvers", default=None, help="compare NLP solvers instead: e.g. " + ",".join(SOLVERS))
    ap.add_argument("--solver-grid", type=int, default=100, help="N of the solver comparison (default 100)")
    ap.add_argument("--warm", action="store_true",
                    help="solver comparison from the planner's coarse optimum (its refinement stage)")
    ap.add_argument("--stpp-layouts", action="store_true",
                    help="compare the plain and banded STPP layouts instead (same starts, CPU per iteration)")
    args = ap.parse_args(argv)
    if args.stpp_layouts:
        layouts = compare_stpp_layouts()
        print(f"{'layout':8} {'vars':>6} {'cons':>6} {'iters':>6} {'C A·s':>9} {'cpu s':>7} {'ms/iter':>8} "
              f"{'cpu/plain':>9} load")
        for r in layouts:
            print(f"{r['layout']:8} {r['n_variables']:6d} {r['n_constraints']:6d} {r['iterations']:6d} "
                  f"{r['objective']:9.3f} {r['cpu_s']:7.2f} {r['cpu_ms_per_iteration']:8.1f} "
                  f"{r['cpu_ratio_to_plain']:9.2f} {r['load']:.1f}")
        path = Path(args.out).with_name("planner-stpp-layouts.json")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"machine": machine(), "rows": layouts}, indent=2))
        print(f"wrote {path}")
        return 0
    if args.solvers:
        compared = compare_solvers(args.solver_grid, [s for s in args.solvers.split(",") if s], args.warm)
        print(f"{'solver':11} {'N':>5} {'status':28} {'iters':>6} {'T s':>9} {'setup s':>8} {'wall s':>8} "
              f"{'cpu s':>7} {'cpu/ipopt':>9} load")
        for r in compared:
            ratio = "-" if r["cpu_ratio_to_ipopt"] is None else f"{r['cpu_ratio_to_ipopt']:.2f}"
            print(f"{r['solver']:11} {r['n_intervals']:5d} {r['status'][:28]:28} {r['iterations']:6d} "
                  f"{r['T']:9.4f} {r['setup_cpu_s']:8.2f} {r['wall_s']:8.2f} {r['cpu_s']:7.2f} {ratio:>9} "
                  f"{r['load']:.1f}")
        solvers_path = Path(args.out).with_name("planner-solvers" + ("-warm" if args.warm else "") + ".json")
        solvers_path.parent.mkdir(parents=True, exist_ok=True)
        solvers_path.write_text(json.dumps({"machine": machine(), "rows": compared}, indent=2))
        print(f"wrote {solvers_path}")
        return 0
    names = [c for c in args.cases.split(",") if c]
    unknown = [c for c in names if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {unknown}")
    # Warm-up: compiles (or loads from the cache) the block libraries, so timings exclude it.
    t0 = time.perf_counter()
    solve(PlanRequest("min-time", np.zeros(12), XT, n_intervals=40))
    solve(PlanRequest("stpp-min-consumption", np.zeros(12), XT, c_t=2.0, p=2))
    warmup = time.perf_counter() - t0
    results = []
    print(f"{'case':24} {'N':>5} {'vars':>7} {'median s':>9} {'cpu s':>7} {'cpu+w':>7} {'iters':>6} "
          f"{'T s':>8} {'C A·s':>8} {'err':>8} {'target':>7} ok")
    for name in names:
        r = run_case(name, CASES[name], args.repeat)
        results.append(r)
        m = r["median"]
        tgt = r["target_seconds"]
        print(f"{name:24} {r['n_intervals']:5d} {r['n_variables']:7d} {m['solve_time']:9.2f} "
              f"{m['cpu_seconds']:7.2f} {m['cpu_seconds_with_workers']:7.2f} {m['iterations']:6.0f} "
              f"{m['duration']:8.4f} {m['consumption']:8.2f} "
              f"{m['final_state_error']:8.1e} {(f'{tgt:.0f} s') if tgt else '-':>7} {r['ok']}",
              flush=True)
    print_targets(results)
    out = {"benchmark": "planner", "repeat": args.repeat, "machine": machine(), "warmup_seconds": warmup,
           "loadavg_end": os.getloadavg(), "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
