"""Start and stop a SITL vehicle (simulator + flight controller) as a separate OS process.

The ground station then reaches it only as it would reach a real vehicle: over MAVLink, on
loopback. The simulator's own MAVLink component (fault injection) gets a second port.
"""

from __future__ import annotations

import contextlib
import ctypes
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

LOOPBACK = "127.0.0.1"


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
    can: str = "virtual:odin"
    fc: str = "thread"  # "thread" (in the simulator's process) or "process" (its own OS process)
    mavlink_port: int = field(default_factory=free_udp_port)
    fault_port: int = field(default_factory=free_udp_port)
    gated: bool = True  # lockstep with the ground station (--clock gated); False: free-running
    faults: tuple[str, ...] = ()  # --fault specs the simulator schedules itself (vehicle clock)
    extra_args: tuple[str, ...] = ()

    @property
    def vehicle_url(self) -> str:
        """Where the ground station connects to the flight controller."""
        return f"udpout:{LOOPBACK}:{self.mavlink_port}"

    @property
    def fault_url(self) -> str:
        """Where the ground station reaches the simulator's fault-injection component."""
        return f"udpout:{LOOPBACK}:{self.fault_port}"


def _die_with_parent() -> None:
    """In the child: get SIGINT when the ground station dies (even by SIGKILL), so no SITL vehicle is
    left running, armed, with nobody watching (Linux prctl PR_SET_PDEATHSIG; elsewhere a no-op)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGINT)  # 1 = PR_SET_PDEATHSIG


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
        if cfg.speedup is not None:
            cmd += ["--speedup", repr(cfg.speedup)]
        if cfg.gated:
            cmd += ["--clock", "gated"]
        for fault in cfg.faults:
            cmd += ["--fault", fault]
        return cmd + list(cfg.extra_args)

    def start(self) -> VehicleProcess:
        """Start the process; its output goes to ``out/vehicle.log``."""
        self.config.out.mkdir(parents=True, exist_ok=True)
        self._log = open(self.config.out / "vehicle.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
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
