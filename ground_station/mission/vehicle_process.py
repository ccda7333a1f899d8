"""Start and stop a SITL vehicle (simulator + flight controller) as a separate OS process.

The ground station then reaches it only as it would reach a real vehicle: over MAVLink, on
loopback. The simulator's own MAVLink component (fault injection) gets a second port.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO

LOOPBACK = "127.0.0.1"
PR_SET_PDEATHSIG = 1  # linux/prctl.h


#: The first line of ``odin-sim vehicle``'s banner, printed once its MAVLink and fault ports are bound.
READY_LINE = "ODIN SITL vehicle"


def _death_signal_setter() -> Callable[[], None] | None:
    """A preexec_fn making the child get SIGTERM when its parent dies (Linux), or None elsewhere.

    So a ``mission run`` killed with -9 does not leave its vehicle running (armed) for good. The
    libc function is looked up here, in the parent: the child only makes one system call.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def set_death_signal() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)

    return set_death_signal


def free_udp_port() -> int:
    """A UDP port on loopback that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, 0))
        return int(sock.getsockname()[1])


@dataclass
class VehicleProcessConfig:
    """What the SITL vehicle process is started with."""

    out: Path  # the vehicle's run folder (can.log, truth, summary, fc.log)
    speedup: float | None = None  # None: as fast as the CPU allows
    seed: int = 0
    can: str = "local:odin"
    fc: str = "inline"  # "inline"/"thread" (in the simulator's process) or "process" (its own OS process)
    mavlink_port: int = field(default_factory=free_udp_port)
    fault_port: int = field(default_factory=free_udp_port)
    gated: bool = False  # lockstep with the ground station (--clock gated; mission run sets it)
    faults: tuple[str, ...] = ()  # --fault specs the simulator schedules itself (vehicle clock)
    extra_args: tuple[str, ...] = ()
    signing_key: bytes | None = None  # MAVLink 2 signing key of the vehicle (None: unsigned)

    @property
    def vehicle_url(self) -> str:
        """Where the ground station connects to the flight controller."""
        return f"udpout:{LOOPBACK}:{self.mavlink_port}"

    @property
    def fault_url(self) -> str:
        """Where the ground station reaches the simulator's fault-injection component."""
        return f"udpout:{LOOPBACK}:{self.fault_port}"


class VehicleProcess:
    """``odin-sim vehicle --forever ...`` in a child process; a context manager that always stops it."""

    def __init__(self, config: VehicleProcessConfig) -> None:
        self.config = config
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def command(self) -> list[str]:
        """The command line of the vehicle process."""
        cfg = self.config
        cmd = [
            sys.executable, "-m", "sim_bridge.cli", "vehicle", "--forever",
            "--can", cfg.can, "--fc", cfg.fc, "--seed", str(cfg.seed), "--out", str(cfg.out),
            "--mavlink", f"udpin:{LOOPBACK}:{cfg.mavlink_port}",
            "--fault-endpoint", f"{LOOPBACK}:{cfg.fault_port}",
            "--state-dir", str(cfg.out / "fc_state"),
        ]
        # The vehicle's own defaults are ArduSub-style (real time, fixed ports): ask for ours.
        cmd += ["--speedup", repr(cfg.speedup)] if cfg.speedup is not None else ["--fast"]
        if cfg.gated:
            cmd += ["--clock", "gated"]
        for fault in cfg.faults:
            cmd += ["--fault", fault]
        if cfg.signing_key is not None:
            # A file, not the command line: other users can read a process's arguments.
            cmd += ["--signing-key-file", str(self.key_file)]
        return cmd + list(cfg.extra_args)

    @property
    def key_file(self) -> Path:
        """Where :meth:`start` writes the signing key for the vehicle (owner-only)."""
        return self.config.out / "signing.key"

    def start(self) -> VehicleProcess:
        """Start the process; its output goes to ``out/vehicle.log``."""
        self.config.out.mkdir(parents=True, exist_ok=True)
        if self.config.signing_key is not None:
            fd = os.open(self.key_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(self.config.signing_key.hex() + "\n")
        self._log = open(self.config.out / "vehicle.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, preexec_fn=_death_signal_setter())
        return self

    def start_ready(self, timeout: float = 60.0, attempts: int = 3) -> VehicleProcess:
        """Start, and wait (wall clock, at most ``timeout`` s an attempt) for the vehicle's banner:
        printed once its ports are bound. A port another program took between
        :func:`free_udp_port` and the vehicle's bind is no mission failure: new ports, and again
        (seen in a 1 000-mission campaign next to a test run). Any other early exit, or a vehicle
        still starting at the deadline, is left to the caller's handshake to report, with the log."""
        for attempt in range(attempts):
            self.start()
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline and self.alive():
                if READY_LINE in self.log_tail(40):
                    return self
                time.sleep(0.02)
            if self.alive() or "Address already in use" not in self.log_tail() or attempt == attempts - 1:
                return self
            self.stop()
            self.config = replace(self.config, mavlink_port=free_udp_port(), fault_port=free_udp_port())
        return self

    def alive(self) -> bool:
        """True while the vehicle process runs."""
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 60.0) -> int | None:
        """Ask the vehicle to end its run (SIGINT: it writes its folder), kill it if it hangs."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if self._log is not None:
            self._log.close()
            self._log = None
        return None if proc is None else proc.returncode

    def log_tail(self, lines: int = 20) -> str:
        """The last lines the vehicle printed (for error messages)."""
        path = self.config.out / "vehicle.log"
        with contextlib.suppress(OSError):
            return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
        return ""

    def __enter__(self) -> VehicleProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
