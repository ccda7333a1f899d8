"""Start a SITL vehicle: the simulator plus the flight controller, on one CAN bus.

The simulator runs in the calling thread (or a background thread with :meth:`SitlVehicle.start`).
The flight controller runs

- ``fc="inline"`` (default): in-process and in the simulator's thread, on an in-process bus: after
  each send the simulator lets the FC serve the frames waiting on its bus end
  (``FlightController.poll_lockstep``), so a tick costs no thread switches (two threads handing
  the GIL over several times a tick); the FC still sees only CAN frames. A flight controller
  without ``poll_lockstep`` (a test stub), or a bus that is not in-process (``socketcan:``,
  ``remote:``, whose frames arrive asynchronously), gets a thread instead;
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

import contextlib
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

FC_MODES = ("inline", "thread", "process", "none")
#: ``free``: vehicle time runs on its own; ``gated``: only as far as the ground station grants
#: (ODIN_SIM_STEP on the fault endpoint; sim_bridge.clock.ClockGate).
CLOCK_MODES = ("free", "gated")
#: What a run folder keeps (LaunchConfig.logs).
LOG_MODES = ("full", "lean")


class LockstepFC(Protocol):
    """What the launcher needs from an in-process flight controller (odin_fc.app.FlightController)."""

    def run_lockstep(self, stop: threading.Event, timeout_s: float = ...) -> Any:
        """Serve SITL ticks until ``stop`` is set or no tick arrives for ``timeout_s`` wall seconds."""

    def close(self) -> None:
        """Free the FC's link, log and bus (after :meth:`run_lockstep` returned)."""



FcFactory = Callable[[can.BusABC], LockstepFC]


@dataclass
class LaunchConfig:
    """One SITL run: simulator settings, bus, where the flight controller runs, output folder."""

    sim: SimConfig = field(default_factory=SimConfig)
    can: str = "local:odin"  # the zero-copy in-process bus (odin_fc.protocol.can.bus.LocalBus)
    fc: str = "inline"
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
    # "full": can.log, truth.npz and truth.csv; "lean": truth.npz only (campaigns of thousands of runs,
    # each of which its reproduce command flies again in full).
    logs: str = "full"

    def __post_init__(self) -> None:
        if self.fc not in FC_MODES:
            raise ValueError(f"fc: must be one of {', '.join(FC_MODES)}, got {self.fc!r}")
        if self.logs not in LOG_MODES:
            raise ValueError(f"logs: must be one of {', '.join(LOG_MODES)}, got {self.logs!r}")
        if self.clock not in CLOCK_MODES:
            raise ValueError(f"clock: must be one of {', '.join(CLOCK_MODES)}, got {self.clock!r}")
        if self.clock == "gated" and not self.fault_endpoint:
            raise ValueError("clock 'gated' needs the fault endpoint (the grants arrive there): "
                             "give fault_endpoint / --fault-endpoint HOST:PORT")
        kind, _ = parse_spec(self.can)  # fail early, with the reason, on a bad bus spec
        if self.fc == "inline" and kind not in ("virtual", "local"):
            # Sharing the thread needs a bus that delivers a frame within send(): an in-process one.
            self.fc = "thread"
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
        #: Called once everything is started (the FC's link open, in thread mode), just before the
        #: simulation runs: ``odin-sim vehicle`` prints its banner then.
        self.on_ready: Callable[[], None] | None = None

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
        # Everything started is stopped in reverse order, whatever happens (ExitStack).
        with contextlib.ExitStack() as stack:
            spec = cfg.can
            if cfg.fc == "process" and parse_spec(spec)[0] in ("virtual", "local"):
                # A separate process cannot join an in-process bus: host it on loopback for both sides.
                server = RemoteCanServer(log_path=(out / "can_server.log") if out else None).start()
                stack.callback(server.stop)
                spec = server.spec
            epoch = cfg.log_epoch if cfg.log_epoch is not None else time.time()
            self.log_epoch = epoch
            keep_can = out is not None and cfg.logs == "full"
            log = CandumpLogger(out / "can.log", epoch=epoch) if keep_can and out is not None else None
            if log is not None:
                stack.callback(log.close)
            bus = open_bus(spec)
            stack.callback(bus.shutdown)
            sim = self._simulator(bus, log, stack)  # before the FC starts: a bad config fails first
            runner = _fc_runner(self, sim)
            stack.callback(runner.stop)
            sim.fc_alive = runner.start(spec)
            if self.on_ready is not None:
                self.on_ready()
            self.result = sim.run(self.stop_event)
        if runner.errors:
            raise SimError(f"the flight controller failed: {runner.errors[0]!r}") from runner.errors[0]
        self.summary = self._write(self.result, spec)
        return self.summary

    def _simulator(self, bus: can.BusABC, log: CandumpLogger | None,
                   stack: contextlib.ExitStack) -> Simulator:
        """The simulator on ``bus``, with the fault endpoint (and its clock gate) started if asked for."""
        cfg = self.config
        gate: ClockGate | None = None
        if cfg.fault_endpoint:
            endpoint = FaultEndpoint(self.faults, cfg.fault_endpoint)
            if cfg.clock == "gated":
                gate = endpoint.gate = ClockGate(endpoint.send_clock, cfg.gate_timeout)
            endpoint.start()
            stack.callback(endpoint.stop)
        sim_cfg = cfg.sim
        if cfg.fc == "process":
            # A fresh process imports numpy/casadi first: allow for it (tick 0 waits for the FC).
            sim_cfg = replace(sim_cfg, sync_timeout=max(sim_cfg.sync_timeout, cfg.fc_start_timeout))
        in_process = cfg.fc in ("thread", "inline")
        return Simulator(sim_cfg, bus, faults=self.faults, log=log, announce=not in_process, gate=gate)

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
            full = cfg.logs == "full"
            result.truth.save(cfg.out, with_csv=full)
            summary["files"] = ({"can_log": "can.log", "truth": ["truth.npz", "truth.csv"]} if full
                                else {"truth": ["truth.npz"]})
            if (cfg.out / "fc" / "can.log").exists():
                summary["files"]["fc_can_log"] = "fc/can.log"
            (cfg.out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n",
                                                  encoding="utf-8")
        return summary


class _FcRunner:
    """Where the flight controller runs (``LaunchConfig.fc``): :meth:`start` it, :meth:`stop` it.

    ``none``: not at all (an external flight controller joins the bus); this base class is that case.
    """

    def __init__(self) -> None:
        self.errors: list[BaseException] = []  # raised by the launcher once everything is stopped

    def start(self, spec: str) -> Callable[[], bool] | None:
        """Start it on bus ``spec``; returns its liveness check for the simulator (None: none to check)."""
        return None

    def stop(self) -> None:
        """End it and free what it holds (safe after a failed or partial :meth:`start`)."""


class _ThreadFc(_FcRunner):
    """In-process, in a thread, on its own handle of the (in-process) bus."""

    def __init__(self, vehicle: SitlVehicle) -> None:
        super().__init__()
        self.vehicle = vehicle
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: can.BusABC | None = None

    def start(self, spec: str) -> Callable[[], bool] | None:
        return self._serve_in_thread(self._make_fc(spec))

    def _make_fc(self, spec: str) -> LockstepFC:
        """The flight controller on its own handle of bus ``spec``."""
        cfg = self.vehicle.config
        self._bus = open_bus(spec)
        factory = self.vehicle.fc_factory or _default_fc_factory(spec, cfg.mavlink, cfg.plan, cfg.state_dir)
        fc = self.vehicle.fc = factory(self._bus)
        return fc

    def _serve_in_thread(self, fc: LockstepFC) -> Callable[[], bool]:
        def serve() -> None:
            try:
                # No wall-clock give-up of its own: the launcher stops it (a gated clock may stand
                # still for as long as the ground station solves a replan).
                fc.run_lockstep(self._stop, timeout_s=math.inf)
            except BaseException as exc:
                self.errors.append(exc)

        self._thread = threading.Thread(target=serve, name="odin-fc", daemon=True)
        self._thread.start()
        return self._thread.is_alive

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10)
        if self.vehicle.fc is not None:
            try:
                self.vehicle.fc.close()
            except Exception as exc:  # a failing FC shutdown must not hide the run's result
                self.errors.append(exc)
        if self._bus is not None:
            self._bus.shutdown()  # idempotent if the FC closed it already


class _InlineFc(_ThreadFc):
    """In-process and in the simulator's thread: after each send the simulator calls the FC's
    ``poll_lockstep`` (no thread switches a tick). An FC without it (a test stub) gets a thread."""

    def __init__(self, vehicle: SitlVehicle, sim: Simulator) -> None:
        super().__init__(vehicle)
        self.sim = sim

    def start(self, spec: str) -> Callable[[], bool] | None:
        fc = self._make_fc(spec)
        poll = getattr(fc, "poll_lockstep", None)
        if not callable(poll):
            return self._serve_in_thread(fc)

        def serve_inline() -> None:
            try:
                poll()
            except Exception as exc:
                self.errors.append(exc)
                raise SimError(f"the flight controller failed: {exc!r}") from exc

        self.sim.fc_poll = serve_inline
        return None


class _ProcessFc(_FcRunner):
    """A separate OS process, ``python -m odin_fc.cli run --can SPEC``; its output goes to ``fc.log``."""

    def __init__(self, vehicle: SitlVehicle) -> None:
        super().__init__()
        self.vehicle = vehicle
        self.config = vehicle.config
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def start(self, spec: str) -> Callable[[], bool]:
        cfg = self.config
        cmd = [sys.executable, "-m", "odin_fc.cli", "run", "--can", spec]
        if cfg.mavlink:
            cmd += ["--mavlink", cfg.mavlink]
        if cfg.plan:
            cmd += ["--plan", str(cfg.plan)]
        if cfg.state_dir:
            cmd += ["--state-dir", str(cfg.state_dir)]
        if cfg.out is not None:  # the FC's own candump log, on the simulator's time base
            cmd += ["--log-dir", str(cfg.out / "fc"), "--log-epoch", repr(self.vehicle.log_epoch)]
        cmd += list(cfg.fc_args)
        self._log = open(cfg.out / "fc.log", "wb") if cfg.out else None  # noqa: SIM115 - closed in stop()
        sink = self._log if self._log is not None else subprocess.DEVNULL
        proc = self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=sink, stderr=sink)
        return lambda: proc.poll() is None

    def stop(self) -> None:
        if self._proc is not None:
            _end_process(self._proc)
        if self._log is not None:
            self._log.close()


def _fc_runner(vehicle: SitlVehicle, sim: Simulator) -> _FcRunner:
    """The runner strategy for ``vehicle.config.fc`` (one of :data:`FC_MODES`)."""
    if vehicle.config.fc == "inline":
        return _InlineFc(vehicle, sim)
    if vehicle.config.fc == "thread":
        return _ThreadFc(vehicle)
    if vehicle.config.fc == "process":
        return _ProcessFc(vehicle)
    return _FcRunner()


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
