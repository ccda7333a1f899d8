"""`odin-gs mission run` end to end on a committed plan: thread and separate-process vehicles agree."""

from __future__ import annotations

from pathlib import Path

import pytest

from ground_station.cli import main

POOL_PLAN = Path(__file__).resolve().parents[1] / "plans" / "pool-stpp2-failed23-ct1.75.json"


def _fly(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fc: str) -> dict:
    import json

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = tmp_path / fc
    code = main(["mission", "run", str(POOL_PLAN), "--out", str(out), "--fc", fc, "--end-hold", "1"])
    assert code == 0, (out / "mission.json").read_text() if (out / "mission.json").exists() else code
    for name in ("telemetry.tlog", "vehicle/can.log", "vehicle/truth.npz", "report/report.html",
                 "report/pose.png", "report/thrusts.png", "report/consumption.png"):
        assert (out / name).stat().st_size > 0, name
    # no fault, and the vehicle's clock waits for the ground station: no replanner was started
    # (one starts on the first recovery; runner.py), and so it wrote no log
    assert not (out / "replanner.log").exists()
    return json.loads((out / "report" / "report.json").read_text())


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_pool_plan_flies_alike_with_the_fc_in_a_thread_or_its_own_process(tmp_path, monkeypatch):
    thread = _fly(tmp_path, monkeypatch, "thread")
    process = _fly(tmp_path, monkeypatch, "process")
    for report in (thread, process):
        # Open-loop playback of the paper's pool plan ends near the plan's prediction.
        assert report["position_error_m"] < 0.10
        assert report["attitude_error_deg"] < 2.0
        assert report["consumption_actual_As"] == pytest.approx(report["consumption_planned_As"], rel=0.02)
    # Same physics, same flight controller: the two transports give the same result (start timing
    # differs by a tick or two: commands arrive over MAVLink at wall-clock moments).
    assert abs(thread["position_error_m"] - process["position_error_m"]) < 0.02
    assert thread["consumption_actual_As"] == pytest.approx(process["consumption_actual_As"], rel=0.005)
