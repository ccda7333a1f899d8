"""MAVProxy, the stock ground station, against the vehicle link (headless, loopback, temporary HOME).

MAVProxy runs with our dialect (``--dialect odin`` with odin_fc/protocol/mavlink/site on
PYTHONPATH). ``--cmd`` runs before the first heartbeat, so it addresses system 0 / component 0:
the vehicle must accept broadcast. Further commands go through stdin (kept open: EOF quits).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from test_mavlink_fixtures import running_vehicle

from odin_fc.messages import CommandKind, Mode
from odin_fc.parameters import Parameters
from odin_fc.protocol.mavlink import SITE_DIR, dialect
from odin_fc.protocol.mavlink.signing import key_from_passphrase

pytestmark = pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed")


class MavProxy:
    """mavproxy.py as a child process with its stdout collected and stdin kept open."""

    def __init__(self, port: int, workdir: Path, cmd: str) -> None:
        env = dict(os.environ, HOME=str(workdir), PYTHONUNBUFFERED="1", MPLBACKEND="Agg",
                   PYTHONPATH=os.pathsep.join([str(SITE_DIR), os.environ.get("PYTHONPATH", "")]))
        env.pop("DISPLAY", None)
        self.tlog = workdir / "mavproxy.tlog"
        self.proc = subprocess.Popen(
            ["mavproxy.py", f"--master=udpout:127.0.0.1:{port}", "--dialect", "odin",
             "--logfile", str(self.tlog), f"--cmd={cmd}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=workdir,
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    @property
    def output(self) -> str:
        return "".join(self.lines)

    def expect(self, pattern: str, timeout: float = 15.0) -> re.Match[str]:
        """Wait until the output matches ``pattern``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.output)
            if m:
                return m
            time.sleep(0.1)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; output:\n{self.output[-3000:]}")

    def query(self, line: str, pattern: str, timeout: float = 15.0) -> re.Match[str]:
        """Send ``line`` (again every 2 s: MAVProxy's line reader sometimes drops piped input) until
        the output after the first send matches ``pattern``."""
        start = len(self.output)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(line)
            resend = time.monotonic() + 2.0
            while time.monotonic() < min(resend, deadline):
                m = re.search(pattern, self.output[start:])
                if m:
                    return m
                time.sleep(0.1)
        raise AssertionError(
            f"MAVProxy never printed {pattern!r} for {line!r}; output:\n{self.output[-3000:]}"
        )

    def until(self, line: str, done: Callable[[], bool], timeout: float = 15.0) -> bool:
        """Send ``line`` (again every 2 s) until ``done()``; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.send(line)
            if _wait(done, min(2.0, deadline - time.monotonic())):
                return True
        return False

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        """EOF on stdin makes MAVProxy quit; kill it (by our own handle) if it does not."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _wait(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def _run_session(tmp_path: Path, key: bytes | None, cmd: str) -> None:
    params = Parameters()
    kwargs = {"signing_key": key} if key is not None else {}
    home = tmp_path / "home"
    home.mkdir()
    with running_vehicle(tmp_path, parameters=params, **kwargs) as vehicle:
        mp = MavProxy(vehicle.link.address[1], home, cmd)
        try:
            mp.expect(r"Detected vehicle 1:1")
            # --cmd's arm went out to 0/0 before the heartbeat: accepted as broadcast.
            assert _wait(lambda: vehicle.executor.mode == Mode.ARMED), mp.output
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
            m = mp.query("status ATTITUDE", r"ATTITUDE \{.*roll : ([-0-9.e]+), pitch : ([-0-9.e]+)")
            assert float(m.group(1)) == pytest.approx(0.01, abs=1e-6)
            m = mp.query("status VFR_HUD", r"VFR_HUD \{.*alt : ([-0-9.e]+)")
            assert float(m.group(1)) == pytest.approx(-1.5)  # depth 1.5 m, as ArduSub shows it
            assert mp.until("disarm", lambda: vehicle.executor.mode == Mode.DISARMED), mp.output
            n = len(params.names())
            mp.expect(rf"Received {n} parameters", timeout=40)
            default = params.get("DIVE_DEPTH")
            assert default != 2.5
            m = mp.query("param show DIVE_DEPTH", r"DIVE_DEPTH\s+([-0-9.e]+)")
            assert float(m.group(1)) == pytest.approx(default)
            assert mp.until("param set DIVE_DEPTH 2.5", lambda: params.get("DIVE_DEPTH") == 2.5), mp.output
            mp.query("param show DIVE_DEPTH", r"DIVE_DEPTH\s+2\.5")
            assert "fence breach" not in mp.output
        finally:
            mp.close()
        assert vehicle.executor.handled[:2] == [CommandKind.ARM, CommandKind.DISARM]
        if key is not None:
            assert vehicle.link.counters.rejected_bad_signature == 0
    # MAVProxy's own log shows it saw a submarine (read back with our dialect).
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(mp.tlog), dialect="odin")
    dialect()
    hb = log.recv_match(type="HEARTBEAT", condition="HEARTBEAT.type==12")
    assert hb is not None and hb.get_srcSystem() == 1


def test_mavproxy_connects_reads_arms_and_sets_parameters(tmp_path):
    _run_session(tmp_path, None, "set flushlogs True; arm throttle")


def test_mavproxy_with_the_same_signing_key(tmp_path):
    passphrase = "odin-lab-key"  # MAVProxy takes the first word only
    _run_session(tmp_path, key_from_passphrase(passphrase),
                 f"set flushlogs True; signing key {passphrase}; arm throttle")


def test_mavproxy_without_the_key_cannot_arm_a_signed_vehicle(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    key = key_from_passphrase("odin-lab-key")
    with running_vehicle(tmp_path, signing_key=key) as vehicle:
        mp = MavProxy(vehicle.link.address[1], home, "set flushlogs True; arm throttle")
        try:
            mp.expect(r"Detected vehicle 1:1")  # telemetry is readable, commands are not accepted
            assert not mp.until("arm throttle", lambda: vehicle.executor.mode == Mode.ARMED, timeout=6.0)
            assert vehicle.executor.handled == []
            assert vehicle.link.counters.rejected_unsigned > 0
        finally:
            mp.close()
    # And with a wrong key: rejected as badly signed.
    with running_vehicle(tmp_path, signing_key=key) as vehicle:
        cmd = "set flushlogs True; signing key wrong-key; arm throttle"
        mp = MavProxy(vehicle.link.address[1], home, cmd)
        try:
            assert not _wait(lambda: vehicle.executor.mode == Mode.ARMED, 6.0)
            assert vehicle.executor.handled == []
            assert vehicle.link.counters.rejected_bad_signature > 0
        finally:
            mp.close()
