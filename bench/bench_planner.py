"""Planner benchmark: solve time, IPOPT iterations and problem size.

    python bench/bench_planner.py [--repeat 3] [--out bench/results/planner.json] [--cases a,b]

Cases: min-time at N = 250, 500, 1000, 2000 (fully actuated, rest to (5, 4, 1)) and STPP_2
min-consumption at c_T = 2. Reports medians over the repeats, the machine, the library
versions and the load average (other processes on this 2-core machine skew timings).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import casadi as ca

from ground_station.planner import PlanRequest, solve

XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)
CASES = {
    "min-time-250": PlanRequest("min-time", np.zeros(12), XT, n_intervals=250),
    "min-time-500": PlanRequest("min-time", np.zeros(12), XT, n_intervals=500),
    "min-time-1000": PlanRequest("min-time", np.zeros(12), XT, n_intervals=1000),
    "min-time-2000": PlanRequest("min-time", np.zeros(12), XT, n_intervals=2000),
    "stpp2-min-consumption": PlanRequest("stpp-min-consumption", np.zeros(12), XT, c_t=2.0, p=2),
}
TARGETS = {"min-time-1000": 10.0, "stpp2-min-consumption": 2.0}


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


def run_case(name: str, request: PlanRequest, repeat: int) -> dict:
    runs = []
    for _ in range(repeat):
        load_before = os.getloadavg()
        res = solve(request)
        coarse = sum(s.get("seconds", 0.0) for s in res.stages if "start" in s["stage"])
        refine = sum(s.get("seconds", 0.0) for s in res.stages if s["stage"].startswith("refine"))
        runs.append({
            "success": res.success, "status": res.status, "solve_time": res.solve_time,
            "iterations": res.iterations, "n_variables": res.n_variables, "duration": res.duration,
            "consumption": res.consumption, "final_state_error": res.final_state_error,
            "coarse_seconds": coarse, "refine_seconds": refine,
            "refine_iterations": [s["iterations"] for s in res.stages if s["stage"].startswith("refine")],
            "load_before": load_before, "load_after": os.getloadavg(),
        })
    med = {k: statistics.median(r[k] for r in runs)
           for k in ("solve_time", "iterations", "duration", "consumption", "final_state_error",
                     "coarse_seconds", "refine_seconds")}
    return {"case": name, "criterion": request.criterion, "n_intervals": request.n_intervals,
            "n_variables": runs[0]["n_variables"], "all_success": all(r["success"] for r in runs),
            "median": med, "target_seconds": TARGETS.get(name), "runs": runs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="bench/results/planner.json")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    args = ap.parse_args(argv)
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
    print(f"{'case':24} {'N':>5} {'vars':>7} {'median s':>9} {'iters':>6} {'T s':>8} {'C A·s':>8} "
          f"{'err':>8} {'target':>7} ok")
    for name in names:
        r = run_case(name, CASES[name], args.repeat)
        results.append(r)
        m = r["median"]
        tgt = r["target_seconds"]
        print(f"{name:24} {r['n_intervals']:5d} {r['n_variables']:7d} {m['solve_time']:9.2f} "
              f"{m['iterations']:6.0f} {m['duration']:8.4f} {m['consumption']:8.2f} "
              f"{m['final_state_error']:8.1e} {(f'{tgt:.0f} s') if tgt else '-':>7} {r['all_success']}",
              flush=True)
    out = {"benchmark": "planner", "repeat": args.repeat, "machine": machine(), "warmup_seconds": warmup,
           "loadavg_end": os.getloadavg(), "results": results}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
