"""``odin-gs campaign``: the case table, the summary files, option errors and (slow) a real case."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ground_station.campaign import (
    CampaignCase,
    CampaignError,
    CampaignSettings,
    CaseResult,
    default_cases,
    parse_fractions,
    parse_sets,
    run_campaign,
    write_summary,
)
from ground_station.cli import main
from odin_fc.plan import Plan
from sim_bridge.faults import FaultKind


def plan(duration: float = 40.0, failed: tuple[int, ...] = ()) -> Plan:
    thrust = np.zeros((2, 8))
    return Plan(knot_times=np.array([0.0, duration]), knot_thrusts=thrust, criterion="manual",
                x0=np.zeros(12), xT=np.zeros(12), failed=failed)


def test_default_table_has_every_single_at_three_times_and_the_sets():
    cases = default_cases(plan())
    singles = [c for c in cases if len(c.thrusters) == 1]
    assert len(singles) == 24 and {c.thrusters[0] for c in singles} == set(range(1, 9))
    assert sorted({c.at for c in singles}) == [10.0, 20.0, 30.0]
    assert [c.thrusters for c in cases[24:]] == [(2, 3), (1, 2, 3)] and all(c.at == 20.0 for c in cases[24:])
    faults = cases[-1].faults()
    assert [f.thruster for f in faults] == [1, 2, 3] and all(f.spec.kind == FaultKind.DEAD for f in faults)
    # Thrusters the plan already does without are not failed again.
    assert all(3 not in c.thrusters or len(c.thrusters) > 1 for c in default_cases(plan(failed=(3,))))


def test_option_parsing_names_the_option():
    assert parse_sets("2,3; 1,2,3") == [(2, 3), (1, 2, 3)] and parse_sets("none") == []
    with pytest.raises(CampaignError, match=r"--sets: thruster 9 does not exist \(thrusters are 1\.\.8\)"):
        parse_sets("9")
    with pytest.raises(CampaignError, match="--sets: '-' names no thruster"):
        parse_sets("2,3;-")
    assert parse_fractions("0.2,0.8") == [0.2, 0.8]
    with pytest.raises(CampaignError, match="--at"):
        parse_fractions("0.5,1.5")


def test_cli_reports_bad_options_in_one_line(tmp_path, capsys):
    assert main(["campaign", "--out", str(tmp_path), "--sets", "2,x"]) == 2
    assert "odin-gs campaign: --sets" in capsys.readouterr().err
    assert main(["campaign", "--out", str(tmp_path), "--plan", str(tmp_path / "missing.json")]) == 2


def test_summary_files_carry_every_row(tmp_path):
    settings = CampaignSettings(plan_path="p.json", out=str(tmp_path))
    results = [
        CaseResult(CampaignCase("T6@20", (6,), 20.0), "reached",
                   detections=[{"thruster": 6, "latency_s": 0.06}], final_position_error_m=0.01,
                   final_depth_m=1.5, consumption_As=250.0, replan_s=[1.6]),
        CaseResult(CampaignCase("T1,2,3@20", (1, 2, 3), 20.0), "surfaced",
                   detections=[{"thruster": 1, "latency_s": 0.04}, {"thruster": 2, "latency_s": None}]),
        CaseResult(CampaignCase("T4@10", (4,), 10.0), "failed"),
    ]
    doc = write_summary(results, settings, tmp_path)
    assert doc["cases"] == 3 and doc["safe"] == 2 and doc["verdicts"] == {"failed": 1, "reached": 1,
                                                                          "surfaced": 1}
    assert doc["detection_latency_s"]["max"] == pytest.approx(0.06)
    md = (tmp_path / "campaign.md").read_text()
    assert "| T6@20 | T6 60 ms | reached | 0.010 |" in md and "T2 not seen (surfacing)" in md
    assert md.count("| NO |") == 1
    assert json.loads((tmp_path / "campaign.json").read_text())["results"][2]["safe"] is False
    assert len((tmp_path / "campaign.csv").read_text().splitlines()) == 4


@pytest.mark.slow
def test_one_case_campaign_through_the_sweep_executor(tmp_path, monkeypatch):
    from ground_station.mission.rollout import RolloutPlanner
    from ground_station.sweep import open_executor
    from odin_fc.plan import save_plan

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    target = np.zeros(12)
    target[:3] = (2.0, 1.5, 0.5)
    path = tmp_path / "plan.json"
    mission = RolloutPlanner().plan(np.zeros(12), target, ())
    save_plan(mission, path)
    cases = [CampaignCase("T5@8", (5,), 8.0)]
    settings = CampaignSettings(plan_path=str(path), out=str(tmp_path / "c"), end_hold=1.0)
    with open_executor(None, 1) as executor:
        results = run_campaign(cases, settings, executor)
    r = results[0]
    assert r.verdict == "reached", r.outcome
    assert r.detections and 0 < r.detections[0]["latency_s"] <= 0.2
    assert r.final_position_error_m is not None and r.final_position_error_m < 0.5
    assert r.replan_s and r.consumption_As and r.consumption_As > 0


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_campaign_table_is_the_same_with_one_or_two_workers(tmp_path, monkeypatch):
    """The lockstep clock makes every case machine-independent: same table, 1 or 2 workers."""
    from pathlib import Path

    from ground_station.sweep import open_executor

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan_path = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"
    cases = [CampaignCase("T6@12", (6,), 12.0), CampaignCase("T1@20", (1,), 20.0),
             CampaignCase("T2,3@15", (2, 3), 15.0)]
    tables = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        settings = CampaignSettings(plan_path=str(plan_path), out=str(out), end_hold=1.0)
        with open_executor(None, workers) as executor:
            results = run_campaign(cases, settings, executor)
        write_summary(results, settings, out)
        assert all(r.verdict != "error" for r in results), [r.outcome for r in results]
        tables.append(((out / "campaign.md").read_text(), (out / "campaign.csv").read_text()))
    assert tables[0] == tables[1]
    # Rows carry the true onsets (the simulator's truth), exactly at the requested playback times.
    for r in results:
        assert [i for _t, i, _k in r.fault_onsets] == list(r.case.thrusters)
