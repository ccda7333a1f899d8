"""The planner is deterministic: the same request gives the same plan bit for bit (hash of the knots).

Budgets are counts (starts, IPOPT iterations), never wall time; starts are seeded; the multi-start
keeps outcomes in start order whatever the number of worker processes. The committed plans in
plans/ are re-planned by the command their ``note`` records and compared bit for bit.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ground_station.cli import main
from ground_station.mission.replan import StppReplanner, replan_frame
from ground_station.planner import PlanRequest, solve
from ground_station.planner_io import recorded_command
from ground_station.sweep import knots_hash
from odin_fc.plan import load_plan

ROOT = Path(__file__).resolve().parents[1]
XT = np.array([5.0, 4.0, 1.0] + [0.0] * 9)


def _hash(obj) -> str:
    return knots_hash(obj.knot_times, obj.knot_thrusts)


def _mid_mission_state(fraction: float) -> np.ndarray:
    """The committed mission plan's predicted state at ``fraction`` of it, slowed as after FAULT_HOLD."""
    plan = load_plan(ROOT / "plans" / "stpp2-ct2.json")
    state = plan.predicted_states[int(np.searchsorted(plan.predicted_times,
                                                      fraction * plan.predicted_times[-1]))].copy()
    state[6:] *= 0.1
    return state


def test_replanner_from_a_mid_mission_state_is_bit_identical():
    x0, xT = replan_frame(_mid_mission_state(0.5), XT)
    replanner = StppReplanner()
    first = replanner.make(x0, xT, (6,))
    second = StppReplanner().make(x0, xT, (6,))
    assert _hash(first) == _hash(second)
    np.testing.assert_array_equal(first.knot_thrusts, second.knot_thrusts)
    assert np.all(first.knot_thrusts[:, 5] == 0.0)


def test_replanner_gives_the_same_plan_on_a_loaded_machine():
    # Two busy processes compete for the cores during the second replan: a wall-time budget would
    # run fewer starts or cut one short; counts do not care.
    x0, xT = replan_frame(_mid_mission_state(0.25), XT)
    quiet = StppReplanner().make(x0, xT, (7,))
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        loaded = StppReplanner().make(x0, xT, (7,))
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    assert _hash(quiet) == _hash(loaded)


@pytest.mark.slow
def test_full_problem_multistart_does_not_depend_on_the_number_of_workers(monkeypatch):
    # The coarse multi-start in 2 forked workers and in this process: the same plan bit for bit.
    request = PlanRequest(criterion="min-time", x0=np.zeros(12), xT=XT, failed=(3,), n_intervals=60)
    monkeypatch.setenv("ODIN_PLANNER_WORKERS", "2")
    parallel = solve(request)
    monkeypatch.setenv("ODIN_PLANNER_WORKERS", "1")
    sequential = solve(request)
    assert parallel.success and sequential.success
    assert _hash(parallel) == _hash(sequential)
    summary = [s for s in parallel.stages if s.get("stage") == "multistart"]
    assert summary and summary[0]["homotopy"] is True and summary[0]["converged"] >= 1


def _recorded_command(path: Path) -> list[str]:
    note = load_plan(path).note
    command = recorded_command(note)
    assert command is not None, f"{path.name}: the note does not record its command: {note!r}"
    return shlex.split(command)[1:]


def test_every_committed_plan_records_the_command_that_made_it():
    for path in sorted((ROOT / "plans").glob("*.json")):
        args = _recorded_command(path)
        assert args[0] == "plan" and args[1] in ("min-time", "min-consumption", "stpp"), path.name


@pytest.mark.slow
@pytest.mark.parametrize("name", ["stpp2-ct2.json", "pool-stpp2-failed23-ct1.75.json"])
def test_a_committed_plan_is_replanned_bit_for_bit_by_its_own_command(name, tmp_path):
    committed = load_plan(ROOT / "plans" / name)
    out = tmp_path / name
    assert main([*_recorded_command(ROOT / "plans" / name), "--out", str(out), "--quiet"]) == 0
    again = load_plan(out)
    assert _hash(again) == _hash(committed), f"{name}: {again.predicted_consumption} vs " \
                                             f"{committed.predicted_consumption} A·s"
