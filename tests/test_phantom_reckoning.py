"""SITL: the two mechanisms that take out a phantom thruster's accumulated position error.

- The FC redoes its dead reckoning of x, y when the phantom's model changes
  (odin_fc.health.reckoning): a phantom latched on the wrong twin had the estimator integrate the
  wrong force for 40 s, and the mission ended "on target" by the estimate, 1.1 m off in truth.
- The ground station replans once more when a plan ends with the vehicle's own estimate more than
  half the tolerance from the target (MissionRunner closing replan): a small phantom found late
  bends the open-loop plan, and the estimate sees it.

Both from the session-5 Monte Carlo (faults and seeds as it drew them); before either mechanism
the two missions ended 1.12 m and 0.58 m from the target (missed).
"""

from __future__ import annotations

from pathlib import Path

import pytest

PLAN = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"


def fly(tmp_path: Path, seed: int, *faults: str, **vehicle_params: float) -> dict:
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from odin_fc.protocol.faults import Anchor, parse_fault

    options = MissionOptions(plan_path=PLAN, plan=load_plan(PLAN), out=tmp_path / "run", end_hold=2.0,
                             faults=[parse_fault(t, Anchor.TIME) for t in faults], seed=seed,
                             vehicle_params=dict(vehicle_params))
    return MissionRunner(options).run().summary


@pytest.fixture
def sitl_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    return tmp_path


@pytest.mark.slow
def test_a_re_isolated_phantom_has_its_dead_reckoning_redone(sitl_home):
    """5 delivers 0.92·command − 0.98 N from the dive on, latched on 3 (same yaw torque), moved to 5
    after 43 s; 2 goes silent meanwhile. The re-isolation redoes x, y with thruster 5's model, the
    replan starts from there and the mission reaches the target."""
    s = fly(sitl_home, 202606160, "2:silent@48", "5:phantom=0.92,-0.98@4.16")
    texts = [e["text"] for e in s["events"]]
    # Moved from 3, or kept ambiguous between the twins (PHAN_AMBIG) and resolved to 5.
    assert any("re-isolated from thruster 3" in t or "ambiguous between torque twins 1, 3, 5, 7" in t
               for t in texts), texts
    assert any("thruster 3: phantom identification withdrawn" in t for t in texts), texts
    redone = [t for t in texts if t.startswith("dead reckoning redone for the phantom model (thruster 5)")]
    assert redone, texts
    assert s["verdict"] == "reached" and s["final_position_error_m"] < 0.5, s["outcome"]


@pytest.mark.slow
def test_a_plan_ending_off_the_target_by_the_estimate_gets_a_closing_replan(sitl_home):
    """5 delivers 0.83·command − 0.18 N from t = 13 s: too little to be found before the plan end,
    which the estimate puts 0.65 m from the target. The ground station replans from there."""
    s = fly(sitl_home, 202606359, "5:phantom=0.83,-0.18@12.96")
    texts = [e["text"] for e in s["events"]]
    assert any(t.startswith("closing replan: the vehicle's estimate ended") for t in texts), texts
    assert any("PLAN_END_HOLD -> PLAYBACK" in t for t in texts), texts
    assert s["verdict"] == "reached" and s["final_position_error_m"] < 0.5, s["outcome"]
