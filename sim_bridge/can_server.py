"""Start and stop a python-can-remote server on loopback: a CAN bus shared by OS processes.

On a machine without SocketCAN the flight controller and the simulator can still run as two
processes: the server hosts a python-can ``virtual`` bus and each process connects to it as a
websocket client (bus spec ``remote:ws://127.0.0.1:PORT/``). Only 127.0.0.1 is used.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import IO

LOOPBACK = "127.0.0.1"


class CanServerError(RuntimeError):
    """The python-can-remote server did not start."""


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RemoteCanServer:
    """A ``python -m can_remote -i virtual`` subprocess listening on 127.0.0.1.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(self, port: int | None = None, log_path: str | Path | None = None) -> None:
        self.host = LOOPBACK
        self.port = port or free_port(self.host)
        self.log_path = Path(log_path) if log_path else None
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        """The websocket URL clients connect to."""
        return f"ws://{self.host}:{self.port}/"

    @property
    def spec(self) -> str:
        """The bus spec for :func:`odin_fc.protocol.can.open_bus` and ``--can``."""
        return f"remote:{self.url}"

    def start(self, timeout: float = 15.0) -> RemoteCanServer:
        """Launch the server and wait until it accepts connections."""
        if self._proc is not None:
            return self
        cmd = [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0",
               "-H", self.host, "-p", str(self.port)]
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "wb")  # noqa: SIM115 - lives as long as the server
        out = self._log if self._log is not None else subprocess.DEVNULL
        self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                code = self._proc.returncode
                self.stop()
                raise CanServerError(f"python-can-remote server exited with code {code} (port {self.port})")
            try:
                with socket.create_connection((self.host, self.port), timeout=0.2):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise CanServerError(
            f"python-can-remote server did not listen on {self.host}:{self.port} in {timeout} s"
        )

    def stop(self) -> None:
        """Terminate the server (and only it)."""
        proc, self._proc = self._proc, None
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> RemoteCanServer:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
