"""Replanning speed after a thruster failure: the STPP replanner (and the collocation form, optional).

    python bench/bench_replan.py                  # 24 cases, shooting replanner, ~1.5 min
    python bench/bench_replan.py --collocation    # also the paper's collocation grid (~5 min more)
    python bench/bench_replan.py --campaign-tail  # also the campaign's 14 slowest replans (~2 min more)

Cases: the committed mission plan ``plans/stpp2-ct2.json`` (STPP_2, cT = 2, to (5, 4, 1)) at 25 %,
50 % and 75 % of its duration; each single thruster failed. The vehicle's state there is the
plan's predicted state with its velocities scaled by 0.1 (what is left after FAULT_HOLD has
stopped the vehicle: the replan starts from a slowly moving state, not from rest). Each case is
one :func:`ground_station.mission.replan.replan` call, as the mission runner makes it: §2.5 test,
frame change, solve, independent fine re-simulation, conversion to a plan. The wall time
excludes the one-off build and compilation (done first, reported separately). The upload is
measured by bench_upload.py (a 6-knot plan: ~0.02 s).

``--campaign-tail``: the 14 replans of the 1 000-mission campaign that took over 5 s CPU (of
1 273; ``bench/replan-campaign-tail.json``), through the same replanner: the tail the 24 cases do
not reach (double and triple failures, identified bounds, a vehicle far from the plan).

Writes bench/results/replan.json; the issue's target is replan + upload ≤ 5 s wall. After the
summary it prints the profile (``bench/planner_profile.py``) of the median and the slowest case.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from ground_station.mission.replan import ReplanError, StppReplanner, replan  # noqa: E402
from ground_station.planner import PlanRequest, solve  # noqa: E402
from odin_fc.plan import load_plan  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
import planner_profile  # noqa: E402  (bench/planner_profile.py)

TARGET_S = 5.0
#: The planner issue's targets for the mid-mission replan alone: median and max (s).
REPLAN_MEDIAN_S, REPLAN_MAX_S = 1.0, 2.0
FRACTIONS = (0.25, 0.5, 0.75)


def cases() -> list[tuple[float, int, np.ndarray]]:
    """(fraction, failed thruster, vehicle state in the mission frame)."""
    plan = load_plan(ROOT / "plans" / "stpp2-ct2.json")
    t, states = plan.predicted_times, plan.predicted_states
    if t.size == 0:
        raise SystemExit("plans/stpp2-ct2.json has no predicted trajectory")
    out = []
    for frac in FRACTIONS:
        state = states[int(np.searchsorted(t, frac * t[-1]))].copy()
        state[6:] *= 0.1
        out += [(frac, k, state) for k in range(1, 9)]
    return out


def run_shooting(target: np.ndarray) -> list[dict[str, Any]]:
    """The mission's STPP replanner on every case."""
    replanner = StppReplanner()
    rows = []
    for frac, k, state in cases():
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            result = replan(replanner, state, target, (k,))
            row = {"duration_s": result.plan.duration, "ok": True}
        except ReplanError as exc:
            row = {"ok": False, "error": str(exc)}
        row.update(fraction=frac, failed=k, wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0)
        rows.append(_profiled(row, replanner))
        print(f"  {frac:.2f} T{k}: {row['wall_s']:.2f} s {'' if row['ok'] else row['error']}", flush=True)
    return rows


def run_campaign_tail() -> list[dict[str, Any]]:
    """The campaign's slowest replan requests (plan frame, as logged) through the same replanner."""
    replanner = StppReplanner()
    rows = []
    for i, case in enumerate(json.loads((ROOT / "bench" / "replan-campaign-tail.json").read_text())["cases"]):
        b = case["bounds"]
        bounds = None if b is None else (np.array(b[0]), np.array(b[1]))
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            plan = replanner.make(np.array(case["x0"]), np.array(case["xT"]), tuple(case["failed"]), bounds)
            row = {"duration_s": plan.duration, "ok": True}
        except ReplanError as exc:
            row = {"ok": False, "error": str(exc)}
        row.update(fraction=float("nan"), failed=case["failed"], case=i,
                   campaign_cpu_s=case["campaign_cpu_s"], wall_s=time.perf_counter() - t0,
                   cpu_s=time.process_time() - c0)
        rows.append(_profiled(row, replanner))
        print(f"  tail {i} {case['failed']}: {row['wall_s']:.2f} s wall, {row['cpu_s']:.2f} s CPU "
              f"(campaign: {case['campaign_cpu_s']:.1f} s CPU) {'' if row['ok'] else row['error']}",
              flush=True)
    return rows


def _profiled(row: dict[str, Any], replanner: StppReplanner) -> dict[str, Any]:
    """``row`` with the profile of the replanner's last solve."""
    stages = replanner.last_result.stages if replanner.last_result is not None else []
    row["profile"] = [ph.as_dict() for ph in planner_profile.phases(stages, row["cpu_s"])]
    return row


def run_collocation(target: np.ndarray) -> list[dict[str, Any]]:
    """The same requests on the paper's collocation grid (4 starts, in parallel workers)."""
    from ground_station.mission.replan import replan_frame

    rows = []
    for frac, k, state in cases():
        x0, xT = replan_frame(state, target)
        t0, c0 = time.perf_counter(), time.process_time()
        result = solve(PlanRequest(criterion="stpp-min-time", x0=x0, xT=xT, failed=(k,), p=2))
        rows.append({"fraction": frac, "failed": k, "wall_s": time.perf_counter() - t0,
                     "cpu_s": time.process_time() - c0,
                     "ok": result.success, "duration_s": result.duration})
        print(f"  {frac:.2f} T{k}: {rows[-1]['wall_s']:.2f} s", flush=True)
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Median, quartiles and max of the wall times; how many cases met the target."""
    walls = sorted(r["wall_s"] for r in rows)
    cpus = sorted(r["cpu_s"] for r in rows)
    q = statistics.quantiles(walls, n=4)
    median = statistics.median(walls)
    return {"n": len(rows), "ok": sum(r["ok"] for r in rows), "median_s": median,
            "q1_s": q[0], "q3_s": q[2], "max_s": walls[-1],
            "cpu_median_s": statistics.median(cpus), "cpu_max_s": cpus[-1],
            "replan_targets_met": all(r["ok"] for r in rows) and median <= REPLAN_MEDIAN_S
            and walls[-1] <= REPLAN_MAX_S,
            "within_target": sum(w <= TARGET_S for w in walls), "rows": rows}


def print_profiles(name: str, rows: list[dict[str, Any]]) -> None:
    """The profile of the median and of the slowest case (what limits the two replan targets)."""
    by_wall = sorted(rows, key=lambda r: r["wall_s"])
    for label, r in (("median", by_wall[(len(by_wall) - 1) // 2]), ("max", by_wall[-1])):
        ph = [planner_profile.Phase.from_dict(d) for d in r["profile"]]
        where = f"case {r['case']}" if "case" in r else f"{r['fraction']:.2f} T"
        print(f"\n{name}, {label} case ({where}, failed {r['failed']}): wall {r['wall_s']:.2f} s, "
              f"CPU {r['cpu_s']:.2f} s; profile:")
        print(planner_profile.table(ph))
        print(f"    {planner_profile.limit(ph)}")


def main() -> int:
    """Run the cases, print the summary, write bench/results/replan.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--collocation", action="store_true", help="also time the collocation grid")
    parser.add_argument("--campaign-tail", action="store_true",
                        help="also the campaign's slowest replans (bench/replan-campaign-tail.json)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "replan.json")
    args = parser.parse_args()
    target = np.array([5.0, 4.0, 1.0] + [0.0] * 9)
    t0 = time.perf_counter()
    StppReplanner().prepare()
    setup = time.perf_counter() - t0
    print(f"set-up (build + compile or load the shooting blocks): {setup:.1f} s")
    results = {"shooting": summary(run_shooting(target))}
    if args.collocation:
        results["collocation"] = summary(run_collocation(target))
    if args.campaign_tail:
        results["campaign-tail"] = summary(run_campaign_tail())
    report = {
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": os.cpu_count(), "load_average": os.getloadavg()},
        "target_s": TARGET_S, "setup_s": setup, "cases": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    for name, r in results.items():
        print(f"{name:<12} {r['ok']}/{r['n']} solved; wall median {r['median_s']:.2f} s "
              f"(q1 {r['q1_s']:.2f}, q3 {r['q3_s']:.2f}, max {r['max_s']:.2f}); "
              f"{r['within_target']}/{r['n']} within {TARGET_S:g} s; CPU median {r['cpu_median_s']:.2f} s, "
              f"max {r['cpu_max_s']:.2f} s; "
              f"ok (median ≤ {REPLAN_MEDIAN_S:g} s, max ≤ {REPLAN_MAX_S:g} s wall) {r['replan_targets_met']}")
    for name in ("shooting", "campaign-tail"):
        if name in results:
            print_profiles(name, results[name]["rows"])
    print(f"-> {args.out}")
    shoot = results["shooting"]
    return 0 if shoot["ok"] == shoot["n"] and shoot["within_target"] == shoot["n"] else 1


if __name__ == "__main__":
    sys.exit(main())
