"""A whole SITL mission with a phantom on a thruster whose torque twins the detector cannot tell it
from (odin_fc.health.phantom, PHAN_AMBIG).

The session 8 Monte Carlo's R00086 (seed 80802510): 5 delivers 0.85·command − 0.99 N from t = 2.44 s
(the dive). On main (e93b548) the latch blamed 1 (same yaw torque, opposite force), the fault was
never re-isolated, the compensation on 1 and the dead reckoning both carried twice the phantom's
force, and the mission ended 1.00 m from its target (tolerance 0.5 m). Here the twins stay candidates
until one wins by PHAN_GLR, and the mission ends within tolerance.
"""

from __future__ import annotations

from pathlib import Path


def test_a_phantom_blamed_on_its_twin_before_now_ends_within_tolerance(tmp_path, monkeypatch):
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from odin_fc.protocol.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan_path = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"
    options = MissionOptions(plan_path=plan_path, plan=load_plan(plan_path), out=tmp_path / "run",
                             faults=[parse_fault("5:phantom=0.85,-0.99@2.44", Anchor.TIME)],
                             end_hold=2.0, seed=80802510, replanner="stpp", target_tolerance=0.5,
                             artifacts="lean")
    s = MissionRunner(options).run().summary
    texts = [e["text"] for e in s["events"]]
    assert any("ambiguous between torque twins 1, 3, 5, 7" in t for t in texts), texts
    assert s["verdict"] == "reached", s["outcome"]
    assert s["final_position_error_m"] <= 0.5, s["outcome"]
    # Whatever is still modelled at the end, the true thruster is among it.
    assert any(f["thruster"] == 5 and f["kind"] == "phantom" for f in s["identifications"])
