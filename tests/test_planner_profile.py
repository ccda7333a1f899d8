"""The planner's time profile (bench/planner_profile.py): every IPOPT run records its CPU and the
CPU of its function evaluations, and the benchmark groups them into phases to say what limits a
speed target."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import planner_profile

from ground_station.planner import PlanRequest, solve

XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)


@pytest.mark.parametrize("stage, phase", [
    ("coarse start 3/8", "coarse start"), ("stpp start 1/4", "stpp start"),
    ("homotopy scale 0.5", "homotopy"), ("stpp relaxed radius 0.02", "stpp relaxed"),
    ("stpp time homotopy T = 26.395 s", "stpp time homotopy"), ("refine 40 -> 200", "refine 40 -> 200"),
    ("verify", "verify"),
])
def test_a_phase_groups_the_runs_of_one_stage_kind(stage, phase):
    assert planner_profile.phase_of(stage) == phase


def test_phases_sum_runs_and_name_the_largest_with_its_linear_algebra_share():
    stages = [
        {"stage": "coarse start 1/2", "iterations": 100, "seconds": 1.0, "cpu": 1.0, "eval_cpu": 0.2,
         "workers": 2},
        {"stage": "coarse start 2/2", "iterations": 300, "seconds": 3.0, "cpu": 3.0, "eval_cpu": 0.6,
         "workers": 2},
        {"stage": "multistart", "converged": 2},  # no CPU record: not a run
        {"stage": "refine 40 -> 1000", "iterations": 50, "seconds": 5.0, "cpu": 5.0, "eval_cpu": 0.5},
        {"stage": "verify", "seconds": 0.5, "cpu": 0.5},
    ]
    rows = planner_profile.phases(stages, cpu_total=10.0)
    by = {p.name: p for p in rows}
    coarse = by["coarse start"]
    assert (coarse.runs, coarse.iterations, coarse.in_workers) == (2, 400, True)
    assert coarse.cpu == pytest.approx(4.0) and coarse.solver_cpu == pytest.approx(3.2)
    assert coarse.ms_per_iteration == pytest.approx(10.0)
    assert by["refine 40 -> 1000"].ms_per_iteration == pytest.approx(100.0)
    assert rows[-1].name.startswith("outside") and rows[-1].cpu == pytest.approx(0.5)
    text = planner_profile.limit(rows)
    assert text.startswith("limited by refine 40 -> 1000: 5.00 s CPU, 50% of 10.00 s")
    assert "90% of it inside IPOPT/MUMPS" in text
    assert planner_profile.Phase.from_dict(coarse.as_dict()) == coarse


def test_every_ipopt_run_of_a_solve_records_its_cpu_and_evaluation_cpu():
    res = solve(PlanRequest("min-time", np.zeros(12), XT, n_intervals=60))
    runs = [s for s in res.stages if "iterations" in s and "status" in s]
    assert runs
    for s in runs:
        assert s["cpu"] > 0.0 and 0.0 < s["eval_cpu"] <= s["cpu"] + 1e-3, s
    verify = next(s for s in res.stages if s["stage"] == "verify")
    assert verify["cpu"] > 0.0
    rows = planner_profile.phases(res.stages)
    assert sum(p.iterations for p in rows) == res.iterations
