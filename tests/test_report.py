"""Mission report: plan-frame transform, playback comparison, files written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ground_station.report import MissionRecord, compare_playback, to_plan_frame, write_report
from odin_fc.model import VehicleModel, default_params
from odin_fc.plan import Plan


@pytest.fixture(autouse=True)
def _headless(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")


def _plan() -> Plan:
    p = default_params()
    t = np.array([0.0, 4.0, 4.0, 8.0])
    g = np.zeros((4, 8))
    g[:2, [0, 6]] = -3.0  # thrusters 1 and 7 negative: forward surge
    g[:2, [2, 4]] = 3.0
    model = VehicleModel(p)
    plan = Plan(t, g, "manual", np.zeros(12), np.zeros(12), params_sha256=p.sha256)
    times, states = model.simulate(np.zeros(12), plan.thrust_at, 8.0, 0.02)
    return Plan(t, g, "manual", np.zeros(12), states[-1], params_sha256=p.sha256,
                predicted_times=times, predicted_states=states)


def test_plan_frame_removes_start_pose_and_heading():
    start = np.zeros(12)
    start[[0, 1, 2, 5]] = [10.0, -2.0, 1.5, np.pi / 2]
    moved = start.copy()
    moved[1] += 1.0  # one metre north (earth y) while heading +90°: straight ahead in the plan frame
    rel = to_plan_frame(np.vstack([start, moved]), start)
    np.testing.assert_allclose(rel[0, :3], 0.0, atol=1e-12)
    np.testing.assert_allclose(rel[1, :3], [1.0, 0.0, 0.0], atol=1e-12)
    assert rel[1, 5] == pytest.approx(0.0)


def test_perfect_execution_matches_the_plan_and_the_report_is_written(tmp_path):
    plan = _plan()
    # A "vehicle" that floats 20 s, then plays the plan exactly, from a start pose away from the origin.
    start = np.zeros(12)
    start[[0, 1, 2]] = [3.0, 1.0, 1.5]
    t_play = 20.0
    times = np.arange(0.0, t_play + plan.duration + 1e-9, 0.02)
    states = np.tile(start, (times.size, 1))
    after = times >= t_play
    states[after] = start + np.array([np.interp(times[after] - t_play, plan.predicted_times,
                                                 plan.predicted_states[:, j]) for j in range(12)]).T
    states[after, 3:] = plan.predicted_states[0, 3:] + states[after, 3:] - start[3:]
    thrust = np.array([plan.thrust_at(t - t_play) if t >= t_play else np.zeros(8) for t in times])
    current = default_params().current(thrust)
    record = MissionRecord(plan, times, states, thrust, current, playback_start=t_play,
                           phases=[(0.0, "DIVE"), (t_play, "PLAYBACK")],
                           outcome="completed: plan played to the end")
    cmp = compare_playback(record)
    assert cmp is not None
    errors = cmp.final_errors()
    assert errors["position_error_m"] < 0.01
    assert errors["consumption_actual_As"] == pytest.approx(errors["consumption_planned_As"], rel=0.02)
    summary = write_report(record, tmp_path / "report")
    page = (tmp_path / "report" / "report.html").read_text()
    # top view, whole-mission consumption, overview; the plan's pose, thrusts, consumption
    assert page.count("<img") == 6
    doc = json.loads((tmp_path / "report" / "report.json").read_text())
    assert doc["plan_id"] == f"{plan.plan_id:#010x}" and f"{plan.plan_id:#010x}" in page
    assert next(iter(doc)) == "verdict" and doc["verdict"] == "reached"
    assert summary["position_error_m"] < 0.01


def test_a_run_that_never_played_has_no_comparison(tmp_path):
    plan = _plan()
    times = np.arange(0.0, 5.0, 0.02)
    record = MissionRecord(plan, times, np.zeros((times.size, 12)), np.zeros((times.size, 8)),
                           np.zeros((times.size, 8)), playback_start=None, outcome="aborted")
    assert compare_playback(record) is None
    summary = write_report(record, tmp_path / "r")
    assert summary["figures"] == ["top_view.png", "consumption_mission.png", "overview.png"]
    assert summary["verdict"] == "failed"
