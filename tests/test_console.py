"""Issue 16 / issue 12 item 8: the operator console (``odin-gs console``) and ``odin-gs replan``.

- units: the console's commands on a vehicle link with a fake executor, driven through a pipe-like
  stream; every STATUSTEXT printed once (``monitor`` and ``console``), however it is chunked;
- end to end (slow): a real ``odin-sim vehicle`` process on loopback and ``odin-gs console`` driven
  through a pipe: upload, arm, start, inject a fault, replan, resume, to the plan's end, with a short
  FS_LINK_S so a console that stopped heartbeating (e.g. during the solve) would be surfaced.
"""

from __future__ import annotations

import io
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_process import ROOT, free_port, sitl_vehicle
from test_mavlink_fixtures import make_plan, running_vehicle, vehicle_url

from ground_station.cli import main
from ground_station.console.loop import run
from ground_station.console.session import ConsoleSession
from ground_station.link import GroundConnection
from odin_fc.parameters import Parameters
from odin_fc.plan import load_plan, save_plan
from odin_fc.protocol.mavlink import dialect

PLANS = ROOT / "plans"


def _console(tmp_path: Path, url: str, script: str, **kw) -> tuple[int, str]:
    out = io.StringIO()
    with GroundConnection(url) as gc:
        gc.wait_heartbeat(5)
        session = ConsoleSession(gc, out=out, status_period=0, run_dir=tmp_path / "console", **kw)
        code = run(session, io.StringIO(script))
    return code, out.getvalue()


def test_console_runs_the_step_commands_on_one_connection(tmp_path):
    plan = save_plan(make_plan(50), tmp_path / "plan.json")
    with running_vehicle(tmp_path / "v", parameters=Parameters()) as vehicle:
        script = (f"upload {plan}\nparam set DIVE_DEPTH 2\nparam get DIVE_DEPTH\narm\nmode\n"
                  "wait 1.5\nstatus\ndisarm\nmode ARMED\nmode DISARMED\ndownload\nquit\nnot reached\n")
        code, text = _console(tmp_path, vehicle_url(vehicle), script)
        assert code == 0, text
        assert "stored on the vehicle: 50 knots" in text
        assert "DIVE_DEPTH = 2" in text and "DIVE_DEPTH 2" in text
        lines = text.splitlines()
        assert lines.count("arm: accepted") == 2 and lines.count("disarm: accepted") == 2
        assert "mode ARMED" in text and "plan 0" in text and "50 knots, 30.00 s" in text
        assert "> not reached" not in text  # quit ends the session


def test_console_reports_errors_and_carries_on(tmp_path):
    with running_vehicle(tmp_path / "v", parameters=Parameters()) as vehicle:
        script = ("bogus\nupload /nonexistent.json\nparam set DIVE_DEPTH 1e6\nfault 9 dead\nfault 2 melted\n"
                  "replan\nmode SURFACE\nwait-for PLAYBACK 0.2\nparam get DIVE_DEPTH\n")
        code, text = _console(tmp_path, vehicle_url(vehicle), script)
    assert code == 1  # some commands failed
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 8, text
    assert "unknown command 'bogus'" in text and "DIVE_DEPTH stays 1.5" in text
    assert "no target" in text and "no command leads to SURFACE" in text
    assert "DIVE_DEPTH 1.5" in text  # still connected after all that


def test_console_says_when_the_vehicle_falls_silent(tmp_path):
    out = io.StringIO()
    with running_vehicle(tmp_path / "v", parameters=Parameters()) as vehicle, \
            GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        session = ConsoleSession(gc, out=out, status_period=0, run_dir=tmp_path / "c")
        session.pump(1.5)
        assert "no heartbeat" not in out.getvalue()
        vehicle.stop()
        session.pump(4.0)
        session.close()
    assert out.getvalue().count("no heartbeat from the vehicle for 3 s") == 1, out.getvalue()


def _chunked_texts_sender(port: int, texts: list[tuple[int, str]], stop: threading.Event) -> None:
    """A fake vehicle on udp ``port`` (we send to a udpin ground station): heartbeats and chunked texts."""
    d = dialect()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    class _File:
        def write(self, buf: bytes) -> None:
            sock.sendto(buf, ("127.0.0.1", port))

    mav = d.MAVLink(_File(), 1, 1)
    lead = time.monotonic() + LEAD_S  # heartbeats only, until the ground station surely listens
    while time.monotonic() < lead:
        mav.heartbeat_send(d.MAV_TYPE_SUBMARINE, d.MAV_AUTOPILOT_GENERIC, 0, 19, d.MAV_STATE_STANDBY)
        time.sleep(0.2)
    for ident, text in texts:
        chunks = [text[i:i + 50] for i in range(0, len(text), 50)]
        if len(chunks[-1]) == 50:
            chunks.append("")
        for chunk in chunks:
            mav.statustext_send(d.MAV_SEVERITY_NOTICE, chunk.encode(), ident, 0)
            time.sleep(0.05)
    while not stop.is_set():
        mav.heartbeat_send(d.MAV_TYPE_SUBMARINE, d.MAV_AUTOPILOT_GENERIC, 0, 19, d.MAV_STATE_STANDBY)
        stop.wait(0.2)
    sock.close()


LEAD_S = 3.0
TEXTS = [(7, "A" * 49 + "-first text in three chunks-" + "B" * 60),
         (8, "second, exactly fifty chars: " + "C" * 21),
         (0, "third, unchunked")]


def test_monitor_and_console_print_each_statustext_once(tmp_path, capsys):
    for runner in ("monitor", "console"):
        port = free_port()
        stop = threading.Event()
        sender = threading.Thread(target=_chunked_texts_sender, args=(port, TEXTS, stop), daemon=True)
        if runner == "monitor":
            sender.start()
            assert main(["monitor", "--url", f"udpin:127.0.0.1:{port}", "--duration", str(LEAD_S + 2.5),
                         "--period", "10"]) == 0
            text = capsys.readouterr().out
        else:
            out = io.StringIO()
            with GroundConnection(f"udpin:127.0.0.1:{port}") as gc:
                sender.start()
                gc.wait_heartbeat(5)
                session = ConsoleSession(gc, out=out, status_period=0, run_dir=tmp_path / "c")
                session.pump(LEAD_S + 2.0)
                session.close()
            text = out.getvalue()
        stop.set()
        sender.join(5)
        for _ident, body in TEXTS:
            assert text.count(body) == 1, (runner, body, text)
        # and nothing else of theirs: no repeats of a previous text for a new text's chunks
        assert sum(1 for line in text.splitlines() if "first text" in line or "second" in line
                   or "third" in line) == 3, (runner, text)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_vehicle_started_separately_flown_from_a_piped_console(tmp_path):
    """The README's flow: odin-sim vehicle, then the console: upload, arm, start, fault, replan, resume.

    Real time, as the README runs it. FS_LINK_S is 2 s: the first STPP replan (compiling included)
    takes seconds (a minute on a loaded machine), so a console whose heartbeat stopped during the
    solve (or between commands) would see the vehicle surface. FS_REPLAN_S is raised so a slow solve
    on a loaded machine does not end the hold first (a different failsafe, not the console's).
    """
    plan = PLANS / "min-time.json"
    with sitl_vehicle(tmp_path) as v:
        v.wait_for_line("Next, in another terminal")
        script = "\n".join([
            "param set FS_LINK_S 2", "param set FS_REPLAN_S 900", f"upload {plan}", "arm", "start",
            "wait-for PLAYBACK 120", "wait 1",
            "fault 6 dead", "wait-for FAULT_HOLD 30", "replan", "resume", "wait-for PLAN_END_HOLD 120",
            "status", "quit"]) + "\n"
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        proc = subprocess.run(
            [sys.executable, "-m", "ground_station.cli", "console", "--url", v.tcp_url, "--fault-url",
             v.fault_url, "--out", str(tmp_path / "console"), "--status-period", "5"],
            input=script, capture_output=True, text=True, timeout=540, env=env, cwd=tmp_path)
    text = proc.stdout
    assert proc.returncode == 0, text + proc.stderr
    for words in ("FS_LINK_S = 2", "FS_REPLAN_S = 900", "stored on the vehicle", "arm: accepted",
                  "start: accepted",
                  "fault dead on thruster 6: accepted", "thrusters unusable (reported by the vehicle): [6]",
                  "mode FAULT_HOLD", "resume: accepted", "mode PLAN_END_HOLD"):
        assert words in text, (words, text)
    assert "FAILSAFE" not in text and "mode SURFACE" not in text and "mode LINK_HOLD" not in text, text
    assert text.count("mode FAULT_HOLD") == 1 and "error:" not in text, text
    # each vehicle text once (none reprinted)
    texts = [line for line in text.splitlines() if line.startswith("[")]
    assert len(texts) == len(set(texts)), text
    replanned = load_plan(tmp_path / "console" / "replan-1.json")
    assert 6 in replanned.failed and "replan (stpp)" in replanned.note
    # posed in the frame of the vehicle's pose when it replanned: x0 at the origin, the target ahead
    assert replanned.x0[:3].tolist() == [0.0, 0.0, 0.0] and replanned.x0[5] == 0.0
    assert 1.0 < float(np.linalg.norm(replanned.xT[:3])) < float(np.linalg.norm(load_plan(plan).xT[:3]))


def test_one_shot_replan_plans_from_the_vehicle_state_and_uploads(tmp_path, capsys, monkeypatch):
    import dataclasses

    import test_mavlink_fixtures as fx

    # the fake vehicle has played back from the origin: it sends ODOMETRY (its state, yaw 0.3 rad)
    telemetry = fx.FakeExecutor.telemetry
    monkeypatch.setattr(fx.FakeExecutor, "telemetry",
                        lambda self, now: dataclasses.replace(telemetry(self, now), plan_origin=np.zeros(12)))
    out = tmp_path / "replan.json"
    with running_vehicle(tmp_path / "v", parameters=Parameters()) as vehicle:
        code = main(["replan", str(PLANS / "min-time.json"), "--url", vehicle_url(vehicle), "--failed", "6",
                     "--replanner", "rollout", "--listen", "1", "--out", str(out)])
        text = capsys.readouterr()
        assert code == 0, text.out + text.err
        stored = vehicle.link.plans.current()
    new = load_plan(out)
    assert new.failed == (6,) and "rollout" in new.note
    assert f"plan {new.plan_id:08x} stored on the vehicle" in text.out
    assert stored is not None and stored.plan_id == new.plan_id
    # posed from the vehicle's state: yaw 0.3 rad, so the target (5, 4) is turned by -0.3 rad
    target = load_plan(PLANS / "min-time.json").xT
    assert float(np.linalg.norm(new.xT[:2])) == pytest.approx(float(np.linalg.norm(target[:2])), abs=1e-6)
    assert new.xT[5] == pytest.approx(target[5] - 0.3, abs=1e-3)
    assert main(["replan", str(tmp_path / "missing.json")]) == 2


def test_a_wait_for_nan_seconds_is_refused_not_endless(tmp_path):
    """Found fuzzing the console's inputs: ``wait-for PLAYBACK nan`` never ended (its deadline
    compared False for ever); every wait takes a finite duration >= 0 now."""
    import time

    from hostile_vehicle import Behaviour, HostileVehicle

    with HostileVehicle(Behaviour()) as vehicle:
        t0 = time.monotonic()
        script = ("wait-for PLAYBACK nan\nwait-for PLAYBACK -1\nwait-for PLAYBACK inf\nwait nan\n"
                  "wait-for ARMED 0.1\n")
        code, text = _console(tmp_path, vehicle.url, script)
        assert code == 1
        assert time.monotonic() - t0 < 20
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert len(errors) == 5, text
    assert sum("finite number >= 0" in e for e in errors) == 4 and "not in ARMED after 0.1 s" in errors[-1]
