"""One clock for the whole SITL loop (issue 9): the ground station in the lockstep.

- the clock gate and the anchored faults, as units;
- whole missions: bit-identical reruns (by hash), thread and separate-process flight controller,
  with one and two replans and a second failure during FAULT_HOLD; faults landing exactly on the
  vehicle clock relative to the mission events; telemetry paced by the vehicle clock.
"""

from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import pytest

from ground_station.cli import main
from odin_fc.protocol.modes import Mode
from sim_bridge.clock import ClockGate, ClockReport, ClockState, GateTimeoutError
from sim_bridge.faults import Anchor, FaultError, FaultInjector, parse_fault

PLANS = Path(__file__).resolve().parents[1] / "plans"
STPP_PLAN = PLANS / "stpp2-ct2.json"
PERIOD = 0.02


# --- units --------------------------------------------------------------------------------------


def test_fault_times_parse_relative_to_mission_events():
    assert parse_fault("6:dead@12", Anchor.PLAYBACK).anchor is Anchor.PLAYBACK
    assert parse_fault("6:dead@12").anchor is Anchor.TIME  # odin-sim: vehicle time
    e = parse_fault("7:dead@hold+5", Anchor.PLAYBACK)
    assert (e.thruster, e.time, e.anchor) == (7, 5.0, Anchor.HOLD)
    e = parse_fault("7:stuck=2.5@replan+0.5")
    assert (e.time, e.anchor, e.spec and e.spec.thrust) == (0.5, Anchor.REPLAN, 2.5)
    e = parse_fault("6:dead@t=40", Anchor.PLAYBACK)
    assert (e.time, e.anchor) == (40.0, Anchor.TIME)
    assert parse_fault("1:weak=0.5@resume+1").anchor is Anchor.REPLAN
    # describe() reads back to the same event, whatever the parser's default anchor
    for text in ("7:dead@hold+5", "3:stuck=2.5@play+8", "6:dead@40"):
        event = parse_fault(text)
        assert parse_fault(event.describe(), Anchor.TIME) == event
    with pytest.raises(FaultError, match="unknown event"):
        parse_fault("6:dead@later+1")
    with pytest.raises(FaultError, match=">= 0"):
        parse_fault("6:dead@hold+-1")


def test_anchored_faults_wait_for_their_mission_event():
    inj = FaultInjector()
    inj.add(parse_fault("6:dead@play+1.5"))
    inj.add(parse_fault("7:dead@hold+0.2"))
    inj.add(parse_fault("1:weak=0.5@replan+0"))
    inj.note_mode(0.5, Mode.ARMED)
    inj.note_mode(2.0, Mode.PLAYBACK)
    assert inj.anchors == {Anchor.PLAYBACK: 2.0}
    assert inj.update(3.48).dead[5] is False
    assert inj.update(3.5).dead[5] is True  # exactly play + 1.5
    inj.note_mode(4.0, Mode.FAULT_HOLD)
    assert inj.update(4.2).dead[6] is True
    inj.note_mode(7.0, Mode.PLAYBACK)  # FAULT_HOLD -> PLAYBACK: the replan starts; not a new "play"
    assert inj.anchors[Anchor.PLAYBACK] == 2.0 and inj.anchors[Anchor.REPLAN] == 7.0
    assert inj.update(7.0).gain[0] == 0.5
    assert [(e.time, e.thruster) for e in inj.history] == [(3.5, 6), (4.2, 7), (7.0, 1)]
    # an event added after its anchor happened is scheduled from it at once
    inj.add(parse_fault("2:dead@hold+10"))
    assert inj.update(13.98).dead[1] is False and inj.update(14.0).dead[1] is True
    assert inj.waiting == []


def _gate() -> tuple[ClockGate, list[ClockReport]]:
    reports: list[ClockReport] = []
    return ClockGate(reports.append, timeout=5.0), reports


def test_clock_gate_runs_only_as_far_as_granted():
    gate, reports = _gate()
    ran: list[int] = []
    stop = threading.Event()

    def sim() -> None:
        for k in range(1000):
            if not gate.pass_tick(k, k * 20_000, k == 7, Mode.PLAYBACK if k >= 7 else None, stop):
                return
            ran.append(k)

    thread = threading.Thread(target=sim)
    thread.start()
    try:
        _wait_for(lambda: len(reports) == 1)
        assert ran == [] and reports[0] == ClockReport(0, 0, 0, ClockState.PAUSED, 255)
        gate.grant(1, 100_000, pause_on_mode_change=False)  # until t = 0.1 s: ticks 0..4
        _wait_for(lambda: len(reports) == 2)
        assert ran == [0, 1, 2, 3, 4] and reports[1].time_us == 100_000 and reports[1].seq == 1
        gate.grant(1, 100_000, False)  # the same grant again: the answer is repeated, nothing runs
        _wait_for(lambda: len(reports) == 3)
        assert reports[2] == reports[1] and ran == [0, 1, 2, 3, 4]
        gate.grant(2, 1_000_000, pause_on_mode_change=True)  # stops early after the mode change at tick 6
        _wait_for(lambda: len(reports) == 4)
        assert reports[3].state == ClockState.PAUSED_ON_MODE_CHANGE and reports[3].tick == 7
        assert ran[-1] == 6 and reports[3].fc_mode == Mode.PLAYBACK
        gate.grant(3, 100_000, False)  # a grant in the past is a clock query: answered, nothing runs
        _wait_for(lambda: len(reports) == 5)
        assert reports[4].tick == 7 and reports[4].seq == 3 and ran[-1] == 6
    finally:
        stop.set()
        thread.join(5)
    assert not thread.is_alive()


def test_clock_gate_gives_up_when_the_ground_station_is_gone():
    reports: list[ClockReport] = []
    gate = ClockGate(reports.append, timeout=0.3)
    with pytest.raises(GateTimeoutError, match="no ODIN_SIM_STEP grant"):
        gate.pass_tick(0, 0, False, None, threading.Event())


def test_repeated_grants_keep_a_paused_gate_alive_without_running_a_tick():
    """The ground station's keep-alive while it solves a replan: the newest grant again."""
    import time

    reports: list[ClockReport] = []
    gate = ClockGate(reports.append, timeout=0.4)
    gate.grant(1, 40_000, False)  # ticks 0 and 1 (20 ms each)
    stop, ran, errors = threading.Event(), [], []

    def loop() -> None:
        try:
            for k in range(4):
                if not gate.pass_tick(k, k * 20_000, False, None, stop):
                    return
                ran.append(k)
        except GateTimeoutError as exc:
            errors.append(exc)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    _wait_for(lambda: len(reports) == 1)  # paused at tick 2
    for _ in range(8):  # 1.2 s of keep-alives: three times the gate's timeout
        time.sleep(0.15)
        gate.grant(1, 40_000, False)
    assert thread.is_alive() and not errors and ran == [0, 1]
    assert all(r == reports[0] for r in reports)  # only the same answer again: no time passed
    thread.join(1.0)  # no more keep-alives: the gate gives the run up
    assert errors and "new or repeated" in str(errors[0]) and ran == [0, 1]


def _wait_for(condition, timeout: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


# --- missions -----------------------------------------------------------------------------------


def _mission(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, *args: str,
             plan: Path = STPP_PLAN) -> tuple[Path, dict]:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = tmp_path / name
    code = main(["mission", "run", str(plan), "--out", str(out), "--end-hold", "1", *args])
    doc = json.loads((out / "mission.json").read_text())
    assert code in (0, 4), doc["outcome"]
    return out, doc


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _event_time(doc: dict, text: str, after: float = -1.0) -> float:
    return next(e["time"] for e in doc["events"] if text in e["text"] and e["time"] > after)


def _onset(doc: dict, thruster: int) -> float:
    return next(t for t, i, _kind in doc["fault_onsets"] if i == thruster)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_second_failure_during_fault_hold_reruns_bit_for_bit(tmp_path, monkeypatch):
    """Same plan, faults, seed: identical truth and mission.json, FC in a thread or its own process."""
    faults = ("--fault", "6:dead@12", "--fault", "7:dead@hold+5", "--seed", "3")
    first, doc = _mission(tmp_path, monkeypatch, "a", *faults)
    second, _ = _mission(tmp_path, monkeypatch, "b", *faults)
    process, _ = _mission(tmp_path, monkeypatch, "p", *faults, "--fc", "process")
    for name in ("vehicle/truth.npz", "mission.json"):
        assert _digest(first / name) == _digest(second / name), name
    # A separate FC process also writes its own candump log (vehicle/fc/can.log): the one
    # difference allowed, in the file list; everything else of mission.json is the same, and so is
    # the truth.
    assert _digest(first / "vehicle/truth.npz") == _digest(process / "vehicle/truth.npz")
    thread_doc, process_doc = (json.loads((run / "mission.json").read_text()) for run in (first, process))
    assert set(process_doc.pop("files")) - set(thread_doc.pop("files")) == {"vehicle/fc/can.log"}
    assert thread_doc == process_doc
    # The second failure landed in the hold, and the one replan left both thrusters out.
    hold = _event_time(doc, "PLAYBACK -> FAULT_HOLD")
    assert hold < _onset(doc, 7) < _event_time(doc, "FAULT_HOLD -> PLAYBACK")
    assert [r["failed"] for r in doc["recoveries"]] == [[6, 7]]
    # The vehicle saw a replan of the modelled length (3 s default), not the solver's wall time.
    assert doc["recoveries"][0]["replan_s"] == pytest.approx(3.0, abs=PERIOD)
    assert doc["verdict"] == "reached"
    assert json.loads((first / "timing.json").read_text())["replan_solve_wall_s"][0] > 0


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_faults_land_exactly_on_the_vehicle_clock(tmp_path, monkeypatch):
    """Onsets in the truth, against the vehicle's own event times: within one control period."""
    _, early = _mission(tmp_path, monkeypatch, "early", "--fault", "6:dead@1", "--fault", "7:dead@replan+0.5")
    play = _event_time(early, "SETTLE -> PLAYBACK")
    assert _onset(early, 6) == pytest.approx(play + 1.0, abs=PERIOD)
    resume = _event_time(early, "FAULT_HOLD -> PLAYBACK")
    assert _onset(early, 7) == pytest.approx(resume + 0.5, abs=PERIOD)
    assert len(early["recoveries"]) == 2  # two replans: without 6, then without 6 and 7
    assert [r["failed"] for r in early["recoveries"]] == [[6], [6, 7]]

    out, mid = _mission(tmp_path, monkeypatch, "mid", "--fault", "6:dead@12", "--fault", "7:dead@hold+5")
    assert _onset(mid, 6) == pytest.approx(_event_time(mid, "SETTLE -> PLAYBACK") + 12.0, abs=PERIOD)
    assert _onset(mid, 7) == pytest.approx(_event_time(mid, "PLAYBACK -> FAULT_HOLD") + 5.0, abs=PERIOD)

    _, late = _mission(tmp_path, monkeypatch, "late", "--fault", "6:dead@30", "--fault", "2:dead@t=40")
    assert _onset(late, 6) == pytest.approx(_event_time(late, "SETTLE -> PLAYBACK") + 30.0, abs=PERIOD)
    assert _onset(late, 2) == pytest.approx(40.0, abs=PERIOD)

    _assert_telemetry_on_vehicle_time(out, mid)


def _assert_telemetry_on_vehicle_time(out: Path, doc: dict) -> None:
    """~10 ATTITUDE per vehicle second in the tlog; phases stamped with the vehicle's own times."""
    from odin_fc.protocol.mavlink import mavlink_connection

    log = mavlink_connection(str(out / "telemetry.tlog"))
    stamps = []
    while (msg := log.recv_match(type="ATTITUDE")) is not None:
        stamps.append(msg.time_boot_ms / 1000.0)
    span = stamps[-1] - stamps[0]
    assert span > 30
    assert len(stamps) / span == pytest.approx(10.0, rel=0.02)
    report = json.loads((out / "report" / "report.json").read_text())
    phases = {p["mode"]: p["time"] for p in reversed(report["phases"])}  # the first switch into each
    assert phases["ARMED"] == pytest.approx(_event_time(doc, "DISARMED -> ARMED"), abs=1e-6)
    assert phases["FAULT_HOLD"] == pytest.approx(_event_time(doc, "PLAYBACK -> FAULT_HOLD"), abs=1e-6)
