"""A real ``odin-sim vehicle`` process on free loopback ports, for the start-up and console tests."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A free loopback port (UDP by default, TCP with ``socket.SOCK_STREAM``)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class SitlProcess:
    """The process, its ports and what it printed so far."""

    proc: subprocess.Popen[str]
    udp_out: int  # the vehicle sends here (a ground station listens: udpin)
    tcp: int  # the vehicle's TCP server
    fault: int  # the simulator's fault endpoint (UDP)
    lines: list[str] = field(default_factory=list)

    @property
    def tcp_url(self) -> str:
        return f"tcp:127.0.0.1:{self.tcp}"

    @property
    def fault_url(self) -> str:
        return f"udpout:127.0.0.1:{self.fault}"

    def wait_for_line(self, text: str, timeout: float = 60.0) -> str:
        """The first printed line containing ``text`` (AssertionError after ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if text in line:
                    return line
            if self.proc.poll() is not None and not any(text in x for x in self.lines):
                raise AssertionError(f"vehicle exited {self.proc.returncode}:\n" + "\n".join(self.lines))
            time.sleep(0.05)
        raise AssertionError(f"no line with {text!r} within {timeout} s:\n" + "\n".join(self.lines))


@contextmanager
def sitl_vehicle(tmp_path: Path, *extra: str) -> Iterator[SitlProcess]:
    """``odin-sim vehicle`` (its defaults: real time, until stopped) with free ports; SIGTERM at the end."""
    udp_out, tcp, fault = free_port(), free_port(socket.SOCK_STREAM), free_port()
    cmd = [sys.executable, "-m", "sim_bridge.cli", "vehicle",
           "--mavlink", f"udpout:127.0.0.1:{udp_out},tcpin:127.0.0.1:{tcp}",
           "--fault-endpoint", f"127.0.0.1:{fault}", "--state-dir", str(tmp_path / "state"),
           "--out", str(tmp_path / "run"), *extra]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                            cwd=tmp_path)
    sitl = SitlProcess(proc, udp_out, tcp, fault)

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            sitl.lines.append(line.rstrip("\n"))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        yield sitl
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        reader.join(5)
