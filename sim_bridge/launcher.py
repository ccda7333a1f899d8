"""Start a SITL vehicle: the simulator plus the flight controller, on one CAN bus.

The simulator runs in the calling thread (or a background thread with :meth:`SitlVehicle.start`).
The flight controller runs

- ``fc="thread"``: in-process, in a thread, both on an in-process bus (``virtual:`` / ``local:``);
- ``fc="process"``: as a separate OS process, ``python -m odin_fc.cli run --can SPEC``. With an
  in-process bus spec a python-can-remote server is started on loopback and both sides use it;
  with ``socketcan:`` or ``remote:`` the given bus is used as it is;
- ``fc="none"``: not at all (an external flight controller joins the bus, e.g. on vcan0).

Every run writes into its output folder: ``can.log`` (candump -L: the simulator's view, T = sent
by the simulator, R = received; stamped run start + vehicle clock), ``truth.npz`` + ``truth.csv``
(ground truth), ``summary.json``; in process mode also ``fc.log`` (the flight controller's output),
``fc/can.log`` (the flight controller's own candump log, same time base, T = sent by the FC) and,
on an in-process bus, ``can_server.log``.
"""

from __future__ import annotations

import inspect
import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Protocol

import can

from odin_fc.protocol.can.bus import open_bus, parse_spec
from odin_fc.protocol.can.logger import CandumpLogger
from sim_bridge.can_server import RemoteCanServer
from sim_bridge.clock import ClockGate
from sim_bridge.fault_endpoint import FaultEndpoint
from sim_bridge.faults import FaultEvent, FaultInjector
from sim_bridge.simulator import SimConfig, SimError, SimResult, Simulator

FC_MODES = ("thread", "process", "none")
#: ``free``: vehicle time runs on its own; ``gated``: only as far as the ground station grants
#: (ODIN_SIM_STEP on the fault endpoint; sim_bridge.clock.ClockGate).
CLOCK_MODES = ("free", "gated")


class LockstepFC(Protocol):
    """What the launcher needs from an in-process flight controller (odin_fc.app.FlightController)."""

    def run_lockstep(self, stop: threading.Event) -> Any:
        """Serve SITL ticks until ``stop`` is set (a ``timeout_s`` keyword, if taken, gets inf)."""


FcFactory = Callable[[can.BusABC], LockstepFC]


@dataclass
class LaunchConfig:
    """One SITL run: simulator settings, bus, where the flight controller runs, output folder."""

    sim: SimConfig = field(default_factory=SimConfig)
    can: str = "virtual:odin"
    fc: str = "thread"
    out: Path | None = None
    faults: Sequence[FaultEvent] = ()
    mavlink: str | None = None  # the FC's ground link URL (passed to the FC), e.g. udpin:127.0.0.1:14550
    plan: Path | None = None  # a plan file the FC loads at start
    state_dir: Path | None = None  # the FC's plan store and tuned parameters (survive a restart)
    fault_endpoint: str | None = None  # HOST:PORT of the simulator's MAVLink fault-injection component
    fc_args: Sequence[str] = ()  # extra `odin-fc run` arguments (process mode)
    fc_start_timeout: float = 30.0  # wall s for a separate FC process to answer the first tick
    clock: str = "free"  # "gated": lockstep with the ground station over the fault endpoint
    gate_timeout: float = 600.0  # wall s without a grant before a gated run gives up
    # UNIX time of vehicle time 0 in the candump logs' stamps; None: the run's start (time.time()).
    # Give one to make two runs' logs byte-identical.
    log_epoch: float | None = None

    def __post_init__(self) -> None:
        if self.fc not in FC_MODES:
            raise ValueError(f"fc: must be one of {', '.join(FC_MODES)}, got {self.fc!r}")
        if self.clock not in CLOCK_MODES:
            raise ValueError(f"clock: must be one of {', '.join(CLOCK_MODES)}, got {self.clock!r}")
        if self.clock == "gated" and not self.fault_endpoint:
            raise ValueError("clock 'gated' needs the fault endpoint (the grants arrive there): "
                             "give fault_endpoint / --fault-endpoint HOST:PORT")
        parse_spec(self.can)  # fail early, with the reason, on a bad bus spec
        if self.out is not None and not isinstance(self.out, Path):
            self.out = Path(self.out)


def _default_fc_factory(spec: str, mavlink: str | None, plan: Path | None,
                        state_dir: Path | None = None) -> FcFactory:
    def make(bus: can.BusABC) -> LockstepFC:
        from odin_fc.app import FcConfig, FlightController  # sim_bridge may import odin_fc

        config = FcConfig(can=spec, mavlink=mavlink, plan_file=plan, state_dir=state_dir)
        return FlightController(config, bus)

    return make


class SitlVehicle:
    """A simulated ODIN with its flight controller; use :meth:`run` or :meth:`start` / :meth:`wait`."""

    def __init__(self, config: LaunchConfig, *, fc_factory: FcFactory | None = None,
                 faults: FaultInjector | None = None) -> None:
        self.config = config
        self.fc_factory = fc_factory
        self.faults = faults or FaultInjector()
        for event in config.faults:
            self.faults.add(event)
        self.stop_event = threading.Event()
        self.result: SimResult | None = None
        self.summary: dict[str, Any] | None = None
        self.error: BaseException | None = None
        self.fc: LockstepFC | None = None
        self.log_epoch = 0.0  # set by run(): UNIX time of vehicle time 0 in the candump logs
        self._thread: threading.Thread | None = None

    # -- background use ------------------------------------------------------------------------
    def start(self) -> SitlVehicle:
        """Run in a background thread (for callers that talk to the FC meanwhile, e.g. over MAVLink)."""
        self._thread = threading.Thread(target=self._run_catching, name="odin-sitl", daemon=True)
        self._thread.start()
        return self

    def _run_catching(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # kept for wait()
            self.error = exc

    def stop(self) -> None:
        """Ask the run to end at the next tick."""
        self.stop_event.set()

    def wait(self, timeout: float | None = None) -> dict[str, Any]:
        """Wait for a :meth:`start`-ed run; returns its summary (re-raises its error)."""
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise TimeoutError("SITL run still going")
        if self.error is not None:
            raise self.error
        assert self.summary is not None
        return self.summary

    # -- the run -------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Run to the end (duration or stop); write the output folder; return the summary."""
        cfg = self.config
        out = cfg.out
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
        spec = cfg.can
        server: RemoteCanServer | None = None
        kind, _ = parse_spec(spec)
        if cfg.fc == "process" and kind in ("virtual", "local"):
            server = RemoteCanServer(log_path=(out / "can_server.log") if out else None).start()
            spec = server.spec
        epoch = cfg.log_epoch if cfg.log_epoch is not None else time.time()
        self.log_epoch = epoch
        log = CandumpLogger(out / "can.log", epoch=epoch) if out is not None else None
        bus = open_bus(spec)
        fc_stop = threading.Event()
        fc_thread: threading.Thread | None = None
        fc_proc: subprocess.Popen[bytes] | None = None
        fc_log: IO[bytes] | None = None
        fc_alive: Callable[[], bool] | None = None
        fc_bus: can.BusABC | None = None
        fc_error: list[BaseException] = []
        endpoint: FaultEndpoint | None = None
        try:
            gate: ClockGate | None = None
            if cfg.fault_endpoint:
                endpoint = FaultEndpoint(self.faults, cfg.fault_endpoint)
                if cfg.clock == "gated":
                    gate = endpoint.gate = ClockGate(endpoint.send_clock, cfg.gate_timeout)
                endpoint.start()
            sim_cfg = cfg.sim
            if cfg.fc == "process":
                # A fresh process imports numpy/casadi first: allow for it (tick 0 waits for the FC).
                sim_cfg = replace(sim_cfg, sync_timeout=max(sim_cfg.sync_timeout, cfg.fc_start_timeout))
            # Built before the FC starts, so a bad configuration fails before anything runs.
            sim = Simulator(sim_cfg, bus, faults=self.faults, log=log, announce=cfg.fc != "thread", gate=gate)
            if cfg.fc == "thread":
                fc_bus = open_bus(spec)
                factory = self.fc_factory or _default_fc_factory(spec, cfg.mavlink, cfg.plan, cfg.state_dir)
                self.fc = factory(fc_bus)
                fc = self.fc

                # No wall-clock give-up of its own: this launcher stops it (a gated clock may stand
                # still for as long as the ground station solves a replan). Simple stubs take no timeout.
                takes_timeout = "timeout_s" in inspect.signature(fc.run_lockstep).parameters
                no_timeout = {"timeout_s": math.inf} if takes_timeout else {}

                def serve() -> None:
                    try:
                        fc.run_lockstep(fc_stop, **no_timeout)
                    except BaseException as exc:
                        fc_error.append(exc)

                fc_thread = threading.Thread(target=serve, name="odin-fc", daemon=True)
                fc_thread.start()
                fc_alive = fc_thread.is_alive
            elif cfg.fc == "process":
                cmd = [sys.executable, "-m", "odin_fc.cli", "run", "--can", spec]
                if cfg.mavlink:
                    cmd += ["--mavlink", cfg.mavlink]
                if cfg.plan:
                    cmd += ["--plan", str(cfg.plan)]
                if cfg.state_dir:
                    cmd += ["--state-dir", str(cfg.state_dir)]
                if out is not None:  # the FC's own candump log, on the simulator's time base
                    cmd += ["--log-dir", str(out / "fc"), "--log-epoch", repr(epoch)]
                cmd += list(cfg.fc_args)
                fc_log = open(out / "fc.log", "wb") if out else None  # noqa: SIM115 - closed below
                sink = fc_log if fc_log is not None else subprocess.DEVNULL
                fc_proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=sink, stderr=sink)
                proc = fc_proc
                fc_alive = lambda: proc.poll() is None  # noqa: E731
            sim.fc_alive = fc_alive
            self.result = sim.run(self.stop_event)
        finally:
            if endpoint is not None:
                endpoint.stop()
            fc_stop.set()
            if fc_thread is not None:
                fc_thread.join(10)
            if fc_proc is not None:
                _end_process(fc_proc)
            if fc_log is not None:
                fc_log.close()
            close = getattr(self.fc, "close", None)
            if callable(close):
                try:
                    close()
                except Exception as exc:  # a failing FC shutdown must not hide the run's result
                    fc_error.append(exc)
            if fc_bus is not None:
                fc_bus.shutdown()  # idempotent if the FC closed it already
            bus.shutdown()
            if log is not None:
                log.close()
            if server is not None:
                server.stop()
        if fc_error:
            raise SimError(f"the flight controller failed: {fc_error[0]!r}") from fc_error[0]
        self.summary = self._write(self.result, spec)
        return self.summary

    def _write(self, result: SimResult, spec: str) -> dict[str, Any]:
        cfg = self.config
        summary: dict[str, Any] = {
            "format": "odin-sitl-summary",
            "version": 1,
            "created_unix": time.time(),
            "can": spec,
            "fc_mode": cfg.fc,
            "sim_config": _jsonable(asdict(cfg.sim)),
            "scheduled_faults": [e.describe() for e in cfg.faults],
            "clock": cfg.clock,
            "can_log_epoch": self.log_epoch,  # UNIX time of vehicle time 0 in the candump logs
            **result.summary,
        }
        cost = getattr(getattr(self.fc, "cost", None), "summary", None)
        if callable(cost):
            summary["fc_cost_per_tick"] = cost()
        summary = _jsonable(summary)
        if cfg.out is not None:
            result.truth.save(cfg.out)
            summary["files"] = {"can_log": "can.log", "truth": ["truth.npz", "truth.csv"]}
            if (cfg.out / "fc" / "can.log").exists():
                summary["files"]["fc_can_log"] = "fc/can.log"
            (cfg.out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n",
                                                  encoding="utf-8")
        return summary


def _end_process(proc: subprocess.Popen[bytes]) -> None:
    """Ask the FC process to stop (SIGTERM), then kill it if it does not."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def run_sitl(config: LaunchConfig, *, fc_factory: FcFactory | None = None,
             faults: FaultInjector | None = None) -> dict[str, Any]:
    """Run one SITL vehicle to the end in this thread; returns the summary (also in out/summary.json)."""
    return SitlVehicle(config, fc_factory=fc_factory, faults=faults).run()
