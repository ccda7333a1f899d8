"""Whole SITL missions (slow) with a thruster that keeps delivering something: stuck at +2.5 N or
−2 N, weak at half its thrust. The vehicle identifies it (ODIN_THRUSTER_FAULT), the ground station
replans with that thruster's real delivered thrust, and the mission ends within 0.3 m of the
target, or surfaces with the reason said. Needs the flight controller's identification (fcfault)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

PLAN = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"
TOLERANCE = 0.3


def _fly(tmp_path: Path, monkeypatch, fault: str):
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from sim_bridge.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    options = MissionOptions(plan_path=PLAN, plan=load_plan(PLAN), out=tmp_path / "run",
                             faults=[parse_fault(fault, Anchor.PLAYBACK)], end_hold=2.0, seed=3,
                             target_tolerance=TOLERANCE)
    runner = MissionRunner(options)
    return runner, runner.run()


@pytest.mark.slow
@pytest.mark.parametrize(("fault", "thruster", "kind", "truth"), [
    ("3:stuck=2.5@8", 3, "stuck", 2.5),
    ("6:stuck=-2@8", 6, "stuck", -2.0),
    ("7:weak=0.5@8", 7, "weak", 0.5),  # thrusters 3, 6, 7 are the ones the plan uses then
], ids=["stuck+2.5", "stuck-2", "weak0.5"])
def test_a_thruster_that_still_delivers_is_replanned_with_what_it_delivers(tmp_path, monkeypatch, fault,
                                                                          thruster, kind, truth):
    runner, outcome = _fly(tmp_path, monkeypatch, fault)
    s = outcome.summary
    if s["verdict"] == "surfaced":  # allowed, if the vehicle says why
        assert "FAILSAFE" in outcome.outcome or "cannot" in outcome.outcome, outcome.outcome
        return
    assert s["verdict"] == "reached", outcome.outcome
    assert outcome.exit_code == 0 and s["final_position_error_m"] <= TOLERANCE
    (row,) = s["failures"]
    assert row["thruster"] == thruster and 0.0 < row["latency_s"] <= 2.0
    (ident,) = runner.monitor.faults.values()
    # A weak thruster at a constant command delivers a constant thrust: the vehicle may call it stuck
    # at that thrust (one operating point cannot tell the two apart); either is what it delivers.
    assert ident.kind == kind or (kind == "weak" and ident.kind == "stuck"), ident.describe()
    (rec,) = runner.recoveries
    assert rec.succeeded and rec.replan is not None and rec.bounds is not None
    plan = rec.replan.plan
    assert thruster not in plan.failed  # planned with what it delivers, not as dead
    col = plan.knot_thrusts[:, thruster - 1]
    lo, hi = rec.bounds[0][thruster - 1], rec.bounds[1][thruster - 1]
    assert np.all(col >= lo - 1e-6) and np.all(col <= hi + 1e-6)
    if ident.kind == "stuck":
        from sim_bridge.truth import load_truth

        data = load_truth(tmp_path / "run" / "vehicle" / "truth.npz")
        k = int(np.searchsorted(data["time"], ident.detected))
        delivered = float(data["thrust"][k, thruster - 1])  # what it truly delivered when identified
        assert abs(ident.bias - delivered) <= 0.2
        if kind == "stuck":
            assert abs(ident.bias - truth) <= 0.2
        np.testing.assert_allclose(col, ident.bias, atol=1e-6)
    else:
        assert abs(ident.gain - truth) <= 0.1
    assert np.max(np.abs(col)) > 0.1  # it is planned with what it delivers, not as a dead one
    page = (tmp_path / "run" / "report" / "report.html").read_text()
    assert "Verdict: <b>REACHED</b>" in page and f"thruster {thruster} {kind}" in page
