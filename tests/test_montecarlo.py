"""Monte Carlo campaigns: seeded draws, statistics, and (slow) a Dask LocalCluster campaign killed
halfway that resumes from its journal without losing or repeating a finished case."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ground_station.campaign import CampaignCase, CampaignError, CampaignSettings, CaseResult
from ground_station.montecarlo import (
    DrawOptions,
    Journal,
    draw_case,
    draw_cases,
    reproduce_command,
    statistics,
    statistics_markdown,
    wilson_interval,
)
from odin_fc.plan import Plan
from sim_bridge.faults import Anchor, parse_fault


def plan(duration: float = 30.0, failed: tuple[int, ...] = (2,)) -> Plan:
    return Plan(knot_times=np.array([0.0, duration]), knot_thrusts=np.zeros((2, 8)), criterion="manual",
                x0=np.zeros(12), xT=np.zeros(12), failed=failed)


def test_draws_are_seeded_prefix_stable_and_cover_the_mission():
    a = draw_cases(plan(), 300, DrawOptions(seed=4))
    assert [c.name for c in a[:50]] == [c.name for c in draw_cases(plan(), 50, DrawOptions(seed=4))]
    assert [c.name for c in a] != [c.name for c in draw_cases(plan(), 300, DrawOptions(seed=5))]
    sizes = {len(c.thrusters) for c in a}
    assert sizes == {1, 2, 3} and all(2 not in c.thrusters for c in a)  # the plan's failed one is spared
    kinds = {spec.split(":")[1].split("@")[0].split("=")[0] for c in a for spec in c.specs}
    assert kinds == {"dead", "stuck", "weak", "silent", "phantom"}
    events = [parse_fault(spec, Anchor.PLAYBACK) for c in a for spec in c.specs]
    assert {e.anchor for e in events} == {Anchor.TIME, Anchor.HOLD, Anchor.REPLAN}
    first = [parse_fault(c.specs[0], Anchor.PLAYBACK) for c in a]
    onsets = [e.time for e in first]
    assert all(e.anchor is Anchor.TIME for e in first)
    assert min(onsets) < 8.0 and max(onsets) > 40.0  # dive, settle and playback all drawn
    assert all(abs(t / 0.02 - round(t / 0.02)) < 1e-6 for t in onsets)  # on the control tick
    only_singles = draw_cases(plan(), 40, DrawOptions(seed=1, set_weights=(1, 0, 0), kinds=("stuck",)))
    assert all(len(c.thrusters) == 1 and ":stuck=" in c.specs[0] for c in only_singles)
    with pytest.raises(CampaignError, match="--kinds"):
        DrawOptions(kinds=("melted",))
    with pytest.raises(CampaignError, match="--weights"):
        DrawOptions(set_weights=(0, 0, 0))


def test_reproduce_command_names_every_fault_and_the_case_seed():
    case = draw_case(plan(), 7, DrawOptions(seed=9))
    settings = CampaignSettings(plan_path="p.json", out="o", replanner="rollout")
    cmd = reproduce_command(case, settings)
    assert cmd.startswith("odin-gs mission run p.json --seed ") and f"--seed {case.seed} " in cmd
    assert cmd.count("--fault ") == len(case.specs) and "--replanner rollout" in cmd
    for spec in case.specs:  # the mission CLI reads the same fault back
        assert parse_fault(spec, Anchor.PLAYBACK) in case.faults()


def test_wilson_interval_and_statistics():
    low, high = wilson_interval(95, 100)
    assert 0.88 < low < 0.89 and 0.97 < high < 0.985
    assert wilson_interval(0, 0) == (0.0, 1.0)
    settings = CampaignSettings(plan_path="p.json", out="o")
    rows = [CaseResult(CampaignCase("a", (1,), 0, specs=("1:dead@t=20",)), "reached",
                       detections=[{"thruster": 1, "latency_s": 0.06}], final_position_error_m=0.05),
            CaseResult(CampaignCase("b", (3,), 0, specs=("3:stuck=2@t=5",)), "failed"),
            CaseResult(CampaignCase("c", (4, 5), 0, specs=("4:weak=0.5@t=30", "5:dead@hold+1")), "surfaced")]
    stats = statistics(rows, settings)
    assert stats["safe"] == 2 and stats["verdicts"] == {"failed": 1, "reached": 1, "surfaced": 1}
    assert stats["by_kind"]["stuck"] == {"failed": 1} and stats["by_thruster"]["5"] == {"surfaced": 1}
    assert stats["worst"][0]["case"] == "b" and "--fault 3:stuck=2@t=5" in stats["worst"][0]["command"]
    assert "**2/3 safe**" in statistics_markdown(stats)
    assert stats["unsafe"] == 1 and stats["unsafe_unavoidable"] == 0
    assert "DEFECT" in statistics_markdown(stats)


def test_an_unsafe_case_is_explained_only_when_the_true_faults_leave_no_ascent():
    from ground_station.campaign import case_outlook

    hopeless = CampaignCase("h", (4, 8), 0, specs=("4:stuck=-13.3@t=20", "8:stuck=-14.4@hold+1"))
    assert case_outlook(hopeless, {4, 8}).unavoidable
    # the second fault never happened (no hold came): what is left can hold, so a loss is a defect
    assert not case_outlook(hopeless, {4}).unavoidable
    settings = CampaignSettings(plan_path="p.json", out="o")
    physics = case_outlook(hopeless, {4, 8}).describe()
    rows = [CaseResult(hopeless, "failed", physics=physics, unavoidable=True)]
    text = statistics_markdown(statistics(rows, settings))
    assert "of which 1 physically unavoidable" in text and "unavoidable: physically unavoidable" in text


def test_journal_resumes_and_refuses_other_settings(tmp_path):
    settings = CampaignSettings(plan_path="p.json", out=str(tmp_path))
    journal = Journal(tmp_path, settings, {"random": 3})
    case = CampaignCase("R1", (6,), 0.0, "random", ("6:dead@t=20",), seed=5)
    journal.record(CaseResult(case, "reached", fault_onsets=[(20.0, 6, "dead")], final_position_error_m=0.1))
    with open(journal.path, "a", encoding="utf-8") as fh:
        fh.write('{"case": {"name": "R2", "thr')  # a line cut short by a crash
    again = Journal(tmp_path, settings, {"random": 3})
    assert list(again.done) == ["R1"] and again.done["R1"].case == case
    assert again.done["R1"].fault_onsets == [(20.0, 6, "dead")]
    with pytest.raises(CampaignError, match="other settings"):
        Journal(tmp_path, settings, {"random": 4})


def test_a_journal_started_by_other_code_is_not_resumed(tmp_path):
    from ground_station.montecarlo import code_fingerprint

    settings = CampaignSettings(plan_path="p.json", out=str(tmp_path))
    code = code_fingerprint()
    assert len(code) == 16 and code == code_fingerprint()
    Journal(tmp_path, settings, {"random": 3, "code": code})
    assert Journal(tmp_path, settings, {"random": 3, "code": code}).done == {}
    with pytest.raises(CampaignError, match="other code"):
        Journal(tmp_path, settings, {"random": 3, "code": "0" * 16})


def _results(journal: Path) -> list[dict]:
    lines = journal.read_text().splitlines()[1:] if journal.exists() else []
    out = []
    for line in lines:
        with contextlib.suppress(json.JSONDecodeError):  # the line being written when it was killed
            out.append(json.loads(line))
    return out


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_random_campaign_on_a_dask_local_cluster_resumes_after_being_killed(tmp_path):
    from ground_station.mission.rollout import RolloutPlanner
    from odin_fc.plan import save_plan

    target = np.zeros(12)
    target[:3] = (1.5, 1.0, 0.5)
    plan_path = tmp_path / "plan.json"
    save_plan(RolloutPlanner().plan(np.zeros(12), target, ()), plan_path)
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "ground_station.cli", "campaign", "--random", "20", "--seed", "3",
           "--plan", str(plan_path), "--scheduler", "local", "--workers", "2", "--replanner", "rollout",
           "--out", str(out)]
    env = dict(os.environ, HOME=str(tmp_path), MPLBACKEND="Agg")
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    journal = out / "journal.jsonl"
    try:
        deadline = time.monotonic() + 900
        while len(_results(journal)) < 6:
            assert first.poll() is None, "the campaign ended before it could be killed"
            assert time.monotonic() < deadline, "no progress"
            time.sleep(0.5)
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # the whole campaign: client, scheduler, workers, vehicles
        first.wait(30)
    before = {r["case"]["name"]: r for r in _results(journal)}
    assert 6 <= len(before) < 20
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1200)
    assert second.returncode in (0, 1), second.stderr[-3000:]
    assert f"{len(before)} of 20 cases done" in second.stderr
    after = _results(journal)
    names = [r["case"]["name"] for r in after]
    assert len(names) == len(set(names)) == 20  # every case once: nothing lost, nothing flown twice
    assert all(r == next(a for a in after if a["case"]["name"] == n) for n, r in before.items())
    doc = json.loads((out / "campaign.json").read_text())
    assert doc["cases"] == 20 and doc["monte_carlo"]["cases"] == 20
    assert (out / "campaign.png").stat().st_size > 0
    assert "95 % Wilson interval" in (out / "campaign.md").read_text()
