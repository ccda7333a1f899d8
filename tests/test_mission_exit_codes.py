"""`odin-gs mission run` exit codes follow the verdict: a plan played to the end that missed the
target is exit 5 with an outcome that says "missed", never "completed" and 0."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ground_station.mission import runner as runner_mod
from ground_station.mission.runner import (
    EXIT_CODES_HELP,
    EXIT_COMPLETED,
    EXIT_MISSED,
    EXIT_SURFACED,
    AscentWatch,
    MissionOptions,
    MissionRunner,
)
from odin_fc.plan import load_plan

PLAN = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"


class _Nothing:
    """Stands in for the vehicle process, the replanner process and the connections."""

    clock = None
    fault_url = vehicle_url = "udpin:127.0.0.1:0"

    def __init__(self, *args, **kwargs) -> None:
        pass

    @property
    def config(self) -> _Nothing:
        return self

    def start(self, *args, **kwargs):
        return self

    def start_ready(self, *args, **kwargs):
        return self

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


@pytest.mark.parametrize(("flown", "verdict", "code"), [
    (("completed: plan played to the end", EXIT_COMPLETED), "reached", EXIT_COMPLETED),
    (("completed: recovered from the thruster failure, new plan played to the end", EXIT_COMPLETED),
     "missed", EXIT_MISSED),
    (("surfaced (failsafe): cannot hold", EXIT_SURFACED), "surfaced", EXIT_SURFACED),
])
def test_the_exit_code_follows_the_verdict(tmp_path, monkeypatch, flown, verdict, code):
    for name in ("ReplanService", "VehicleProcess", "GroundConnection", "LockstepClock"):
        monkeypatch.setattr(runner_mod, name, _Nothing)
    monkeypatch.setattr(MissionRunner, "_fly", lambda self, gc, fault_gc, vehicle: flown)
    honest = f"missed: {flown[0]}" if verdict == "missed" else flown[0]
    written = {"verdict": verdict, "outcome": honest}
    monkeypatch.setattr(MissionRunner, "_write", lambda self, outcome: written)
    options = MissionOptions(plan_path=PLAN, plan=load_plan(PLAN), out=tmp_path / "run", lockstep=False)
    outcome = MissionRunner(options).run()
    assert outcome.exit_code == code and outcome.outcome == honest


def test_the_help_documents_every_exit_code(capsys):
    from ground_station.cli import main

    with pytest.raises(SystemExit):
        main(["mission", "run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for code in range(6):
        assert f"{code} " in text.split("exit codes:", 1)[1]
    assert "5 missed" in text and "4 surfaced" in text and "0 reached" in text
    assert "exit codes:" in EXIT_CODES_HELP


@pytest.mark.slow
def test_a_mission_outside_its_tolerance_exits_5_and_says_missed(tmp_path, monkeypatch):
    from ground_station.cli import main

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = tmp_path / "run"
    # Fault-free, the plan ends a few cm from the target: 1 mm of tolerance makes it a miss.
    code = main(["mission", "run", str(PLAN), "--tolerance", "0.001", "--end-hold", "1", "--out", str(out)])
    doc = json.loads((out / "mission.json").read_text())
    assert code == EXIT_MISSED
    assert doc["verdict"] == "missed" and doc["outcome"].startswith("missed:")
    assert doc["final_position_error_m"] > 0.001
    report = json.loads((out / "report" / "report.json").read_text())
    assert report["verdict"] == "missed" and "MISSED" in (out / "report" / "report.html").read_text()


def _ascent(rate: float, seconds: float, start_depth: float = 2.5, step: float = 0.5) -> tuple[str, str]:
    watch = AscentWatch(0.0, start_depth)
    t = 0.0
    while t < seconds:
        t += step
        verdict = watch.observe(t, max(start_depth - rate * t, 0.0))
        if verdict != "rising":
            return verdict, watch.why
    return "rising", watch.why


def test_a_slow_steady_failsafe_ascent_is_followed_to_the_surface():
    """A crippled vehicle climbing 1 cm/s (R00014 of the seed-808 campaign: 0.25 N spare thrust)
    needs ~4 min from 2.5 m: the old fixed 120 s wait called it failed while it was rising."""
    verdict, why = _ascent(0.0094, 600.0)
    assert verdict == "surfaced" and why.startswith("at the surface after 2"), why


def test_an_ascent_that_stops_or_never_starts_is_a_failure():
    assert _ascent(0.0005, 600.0) == ("stalled", "stopped rising at 2.47 m: +0.03 m in the last 60 s")
    assert _ascent(0.0, 600.0)[0] == "stalled"
    watch = AscentWatch(0.0, float("nan"))  # no depth telemetry at all: no progress either
    assert [watch.observe(t, float("nan")) for t in (30.0, 61.0)] == ["rising", "stalled"]


def test_a_steady_ascent_is_still_bounded_in_time():
    watch = AscentWatch(0.0, 500.0, limit=1800.0)
    verdicts = [watch.observe(t, 500.0 - 0.1 * t) for t in range(1, 1801)]
    assert verdicts[-1] == "stalled" and set(verdicts[:-1]) == {"rising"}
    assert watch.why == "still at 320.00 m after 1800 s"
