"""The flight controller application: wires the five stages and runs one control step per tick.

::

    CAN frames ─► sensors ─► estimator ─► executor ─► allocator ─► driver ─► CAN frames
                                  ▲            ▲  │                    │
                                  └ thrust ────┼──┴── ESC status ◄─────┘ (charge, faults)
                        ground link (MAVLink): commands in, telemetry out

Two ways to be clocked:

- **lockstep** (SITL): the simulator sends its sensor and ESC frames of tick k, then
  ``SITL_SYNC(k)``; on it the FC runs one step at vehicle time k·PeriodUs·1e-6, sends the eight
  ``THRUSTER_CMD`` frames and then ``FC_SYNC(k)``. Nothing depends on the wall clock, so a run is
  reproducible and as fast as the two programs allow.
- **free-running** (hardware): a fixed-rate timer at ``rate_hz``; vehicle time is monotonic seconds.

No frame can stop the loop: unknown ids and malformed frames (wrong DLC, extended or remote) are
counted; sensor and ESC readings are checked by their stages; a frame on one of the FC's own ids
(``THRUSTER_CMD_i``, ``FC_SYNC``) from another node is counted as foreign; ``SITL_SYNC`` is accepted
only as tick 0 first, then the next tick (or a repeat of the last one, answered again without a
second step) with the period of tick 0: a random Tick or PeriodUs is refused and counted. Each kind
of refusal is an event at its 1st, 10th, 100th... occurrence (``frame_errors`` has the counts).

The per-tick cost is measured (``FlightController.cost``: CPU time of the FC thread for decoding
the tick's frames and running the pipeline; ``stage_cost()`` splits it by stage) and logged at exit.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from odin_fc.allocator import Allocator
from odin_fc.driver import ThrusterDriver
from odin_fc.driver.node_status import NodeStatusPublisher
from odin_fc.estimator import StateEstimator
from odin_fc.executor import Executor, ExecutorOutput
from odin_fc.ground_link import GroundLink, PlanSource, VehicleTelemetry
from odin_fc.health import HealthMonitor
from odin_fc.health.lag import ThrustLag
from odin_fc.health.phantom import PhantomDetector
from odin_fc.health.reports import FaultReporter
from odin_fc.messages import (
    SENSOR_NAMES,
    CommandResult,
    ExecutorStatus,
    Mode,
    OperatorCommand,
    SensorStatus,
    StateEstimate,
    ThrustCommand,
    ThrusterFault,
    ThrusterFaultKind,
    VehicleEvent,
)
from odin_fc.model import VehicleModel, VehicleParams, default_params
from odin_fc.model.params import N_THRUSTERS
from odin_fc.parameters import Parameters
from odin_fc.plan import load_plan
from odin_fc.protocol.can.bus import open_bus
from odin_fc.protocol.can.codec import decode, is_known_id, message_codec, thruster_of
from odin_fc.protocol.can.logger import CandumpLogger
from odin_fc.sensors import SENSOR_FRAMES, SensorInput

log = logging.getLogger(__name__)

#: SITL_SYNC periods the FC accepts (µs): the 1..1000 Hz of ``FcConfig.rate_hz``.
SYNC_PERIOD_US = (1_000, 1_000_000)
#: Frames on the FC's own ids: another node sending them is a conflict worth reporting.
_STATUS_THRUSTER = {f"THRUSTER_STATUS_{i}": i for i in range(1, N_THRUSTERS + 1)}
_SENSOR_FRAMES = frozenset(SENSOR_FRAMES)
_OWN_FRAMES = frozenset({f"THRUSTER_CMD_{i}" for i in range(1, N_THRUSTERS + 1)} | {"FC_SYNC", "FC_STATUS"})
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6
#: A re-done dead reckoning moving x, y by at least this (m) is told to the operator (INFO).
RECKON_EVENT_M = 0.05
#: Modes in which the phantom detector watches: thrust of its own plan or hold, under water (the dive
#: is mostly near the surface, whose floor the model does not have).
_PHANTOM_MODES = frozenset({Mode.SETTLE, Mode.PLAYBACK, Mode.FAULT_HOLD, Mode.PLAN_END_HOLD, Mode.LINK_HOLD})


@dataclass
class FcConfig:
    """How to run the flight controller (the ``odin-fc run`` options)."""

    can: str = "virtual:odin"  # bus spec, see odin_fc.protocol.can.bus
    mavlink: str | None = None  # ground link URL (e.g. udpin:127.0.0.1:14550); None: no link
    rate_hz: float = 50.0  # control rate in free-running mode
    lockstep: bool = True  # clocked by SITL_SYNC (simulator) instead of a timer
    state_dir: Path | None = None  # plan store (plan.json) and tuned parameters (params.json)
    log_dir: Path | None = None  # candump log of every frame (can.log)
    # UNIX time of the log's clock zero: lockstep stamps are log_epoch + vehicle time (a simulator
    # passes its run's start, so both logs agree); None: the FC's start (lockstep) or the wall clock
    # (free-running, whose clock is time.monotonic()).
    log_epoch: float | None = None
    params_file: Path | None = None  # overrides state_dir/params.json
    plan_file: Path | None = None  # a plan to load into the store at start (instead of an upload)
    # MAVLink 2 signing key (32 bytes); None: the key stored in state_dir (signing.key), if any.
    signing_key: bytes | None = None

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key: expected 32 bytes, got {len(self.signing_key)}")
        if not (np.isfinite(self.rate_hz) and 1.0 <= self.rate_hz <= 1000.0):
            raise ValueError(f"rate_hz: must be between 1 and 1000 Hz, got {self.rate_hz}")
        for name in ("state_dir", "log_dir", "params_file", "plan_file"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                setattr(self, name, Path(value))


class TickCost:
    """Running statistics of a per-tick time (µs)."""

    def __init__(self, window: int = 5000) -> None:
        self._samples = np.zeros(window)
        self._n = 0
        self.total = 0.0

    def add(self, seconds: float) -> None:
        """Record one tick."""
        self._samples[self._n % self._samples.size] = seconds * 1e6
        self._n += 1
        self.total += seconds

    @property
    def ticks(self) -> int:
        """Ticks measured."""
        return self._n

    def summary(self) -> dict[str, float]:
        """mean, p50, p99 and max (µs) over the last window of ticks, plus the tick count."""
        s = self._samples[: min(self._n, self._samples.size)]
        if s.size == 0:
            return {"ticks": 0.0}
        return {
            "ticks": float(self._n),
            "mean_us": float(s.mean()),
            "p50_us": float(np.percentile(s, 50)),
            "p99_us": float(np.percentile(s, 99)),
            "max_us": float(s.max()),
        }


class FlightController:
    """The onboard program: one object per vehicle; :meth:`step` is one control tick."""

    def __init__(
        self,
        config: FcConfig | None = None,
        bus: can.BusABC | None = None,
        link: GroundLink | None = None,
        plans: PlanSource | None = None,
        vehicle: VehicleParams | None = None,
    ) -> None:
        self.config = config or FcConfig()
        cfg = self.config
        self.vehicle = vehicle or default_params()
        params_path = cfg.params_file or (cfg.state_dir / "params.json" if cfg.state_dir else None)
        self.params = Parameters(params_path)
        self.plans = plans if plans is not None else self._plan_store()
        self._own_bus = bus is None
        self.bus = bus if bus is not None else open_bus(cfg.can)
        try:
            self.link = link if link is not None else self._open_link()
        except BaseException:
            if self._own_bus:
                self.bus.shutdown()
            raise
        model = VehicleModel(self.vehicle)
        self.sensors = SensorInput(self.vehicle, self.params)
        self.estimator = StateEstimator(self.params, model)
        self.executor = Executor(self.params, self.plans, self.vehicle)
        self.allocator = Allocator(self.vehicle)
        self.driver = ThrusterDriver(self.params, self.vehicle)
        self.node_status = NodeStatusPublisher()
        self._fc_sync = message_codec("FC_SYNC")  # encoded every tick: positional, looked up once
        if self._fc_sync.signal_names != ("Tick",):
            raise RuntimeError(f"FC_SYNC signals in the DBC are {self._fc_sync.signal_names}")
        self.health = HealthMonitor(self.params, self.vehicle)
        self.phantom = PhantomDetector(self.params, self.vehicle)
        self.thrust_lag = ThrustLag()
        self._est_thrust = np.zeros(N_THRUSTERS)  # what the estimator's last prediction was driven by
        self._fault_key: tuple[tuple[int, int], ...] = ()
        self._current_faults: tuple[ThrusterFault, ...] = ()  # this tick's identifications
        self.reporter = FaultReporter()
        self._fault_reports: list[ThrusterFault] = []
        self.can_log = (CandumpLogger(cfg.log_dir / "can.log", epoch=self._log_epoch())
                        if cfg.log_dir else None)
        self.cost = TickCost()  # CPU µs per tick (frames decoded + pipeline)
        self.latency = TickCost()  # wall µs per tick of the pipeline (SITL_SYNC to commands sent)
        self.now = 0.0
        self.tick = -1  # last SITL tick served (lockstep)
        self.estimate: StateEstimate | None = None
        self.command: ThrustCommand | None = None
        self.output: ExecutorOutput | None = None
        self.unknown_frames = 0  # ids not in odin.dbc
        #: Refused or odd frames by kind: malformed, foreign, sync (refused SITL_SYNC), status-stale,
        #: status-implausible, error (a frame that raised while being handled).
        self.frame_errors: dict[str, int] = {}
        self.sync_repeats = 0
        self.link_errors = 0
        self.water_temperature: float | None = None
        self._lock = threading.RLock()
        self._pending_sync: tuple[int, int, bool] | None = None  # (tick, period µs, repeat)
        self._period_us: int | None = None  # PeriodUs of tick 0: every later SITL_SYNC must match
        self._events: list[VehicleEvent] = []
        self._health_src: tuple[object, object] | None = None
        self._sensor_health: tuple[SensorStatus, ...] = ()
        self._rx_time = 0.0  # s spent decoding frames since the last tick (part of the tick's cost)
        self._rx_start = 0.0  # thread time when frame reception for the next tick began
        # The clock of ``cost``: this thread's CPU time; perf_counter when polled inline (poll_lockstep).
        self._cost_clock = time.thread_time
        self.stage_time = dict.fromkeys(("rx", "estimator", "executor", "allocator", "driver", "link"), 0.0)

    def _log_epoch(self) -> float:
        """UNIX time that the log's stamps count from (FcConfig.log_epoch)."""
        if self.config.log_epoch is not None:
            return self.config.log_epoch
        if self.config.lockstep:
            return time.time()  # vehicle time 0 is (about) now
        return time.time() - time.monotonic()  # free-running: self.now is time.monotonic()

    def _open_link(self) -> GroundLink | None:
        if not self.config.mavlink:
            return None
        from odin_fc.link import LinkConfig, MavlinkLink, PlanStore
        from odin_fc.link.signing import STATE_FILE, stored_key

        if not isinstance(self.plans, PlanStore):
            raise ValueError("mavlink: the MAVLink link needs the plan store (pass plans=None)")
        cfg = self.config
        assert cfg.mavlink is not None
        key = cfg.signing_key if cfg.signing_key is not None else stored_key(cfg.state_dir)
        state = cfg.state_dir / STATE_FILE if cfg.state_dir is not None and key is not None else None
        log.info("ground link %s: MAVLink 2 signing %s", cfg.mavlink, "on" if key is not None else "off")
        return MavlinkLink(self.plans, self.params,
                           LinkConfig(endpoint=cfg.mavlink, signing_key=key, signing_state=state,
                                      blocking_saves=cfg.lockstep))

    def _plan_store(self) -> PlanSource:
        # The link's plan store keeps the one validated plan (atomically, across restarts).
        from odin_fc.link.plan_store import PlanStore

        cfg = self.config
        store = PlanStore(cfg.state_dir / "plan.json" if cfg.state_dir else None, self.vehicle)
        if cfg.plan_file is not None:
            plan = load_plan(cfg.plan_file, self.vehicle)
            store.replace(plan)
            log.info("plan %#010x loaded from %s", plan.plan_id, cfg.plan_file)
        return store

    # --- frames -------------------------------------------------------------------------------

    def handle_frame(self, msg: can.Message) -> None:
        """Route one received frame to its stage (sensor, ESC status) or note a SITL_SYNC.

        Never raises: whatever a frame holds, it is used, refused and counted, or ignored.
        """
        try:
            if self.can_log is not None:
                self.can_log.log(msg, self.now, received=True)
            self._route(msg)
        except Exception as exc:  # a frame must never stop the flight controller
            self._frame_error("error", f"frame {msg!r} raised {exc!r}")

    def _route(self, msg: can.Message) -> None:
        decoded = decode(msg)
        if decoded is None:
            if is_known_id(msg.arbitration_id):
                self._frame_error("malformed", f"id 0x{msg.arbitration_id:X} with {len(msg.data)} data "
                                  f"bytes{' (extended id)' if msg.is_extended_id else ''}"
                                  f"{' (remote frame)' if msg.is_remote_frame else ''}")
            else:
                self.unknown_frames += 1  # not in odin.dbc: counted (and reported), never fatal
                self._frame_error("unknown", f"id 0x{msg.arbitration_id:X} is not in odin.dbc")
            return
        name, signals = decoded
        # Most frames are ESC statuses and sensor readings: one look-up sends them to their stage
        # (instead of offering every frame to the sensor stage, then the driver, then the rest).
        i = _STATUS_THRUSTER.get(name)
        if i is None:
            if name in _SENSOR_FRAMES:
                if name == "SENSOR_DEPTH" and "Temperature" in signals:
                    self.water_temperature = float(signals["Temperature"])  # telemetry (SCALED_PRESSURE)
                self.sensors.handle(name, signals, self.now)  # a duplicate is counted there, not here
            else:
                self._route_other(name, signals)
            return
        verdict = self.driver.handle_status(i, signals, self.now)
        status = self.driver.status[i - 1]
        if verdict == "fresh" and status is not None:
            self.health.observe_status(status)
        elif verdict == "stale":
            # The simulator repeats tick 0's frames until a late-joining FC answers: repeats
            # between tick 0 and tick 1 are that start-up, not a frozen ESC, and are not counted
            # (how many arrive depends on how long the FC took to start, which must not show in a
            # reproducible run).
            if self.tick != 0:
                self.health.observe_stale(i)
                self._frame_error("status-stale", f"{name} repeated counter {int(signals['Counter'])}")
        else:
            self._frame_error("status-implausible", f"{name}: thrust {signals['Thrust']:.3f} N, "
                              f"current {signals['Current']:.3f} A")

    def _route_other(self, name: str, signals: dict[str, Any]) -> None:
        """A known frame that is neither an ESC status nor a sensor reading."""
        if name == "SITL_SYNC":
            self._note_sync(int(signals["Tick"]), int(signals["PeriodUs"]))
        elif name in _OWN_FRAMES:
            self._frame_error("foreign", f"{name} from another node (the FC sends this id)")
            target = thruster_of(name)
            if target is not None:  # the ESC obeys it too: the health monitor must know
                self.health.observe_foreign(target, float(signals["Setpoint"]), bool(signals["Arm"]),
                                            self.now)

    def _note_sync(self, tick: int, period_us: int) -> None:
        """Accept SITL_SYNC only as the lockstep protocol allows (docs/sitl.md)."""
        lo, hi = SYNC_PERIOD_US
        reason = None
        repeat = False
        if not lo <= period_us <= hi:
            reason = f"period {period_us} us outside [{lo}, {hi}] us"
        elif self._period_us is None:
            if tick != 0:
                reason = f"tick {tick} before tick 0"
        elif period_us != self._period_us:
            reason = f"period {period_us} us, the run's is {self._period_us} us"
        elif tick == self.tick:
            repeat = True  # the simulator repeats tick 0 until it hears FC_SYNC(0)
        elif tick != (self.tick + 1) & 0xFFFFFFFF:
            reason = f"tick {tick} is not the next tick {self.tick + 1}"
        if reason is not None:
            self._frame_error("sync", f"SITL_SYNC refused: {reason}")
            return
        self._pending_sync = (tick, period_us, repeat)

    def _frame_error(self, kind: str, detail: str) -> None:
        n = self.frame_errors.get(kind, 0) + 1
        self.frame_errors[kind] = n
        if n in (1, 10, 100, 1000, 10_000, 100_000) or n % 1_000_000 == 0:
            text = f"CAN: {n} frame(s) refused as {kind} (latest: {detail})"
            log.warning("%s", text)
            self._events.append(VehicleEvent(self.now, MAV_SEVERITY_WARNING, text))

    def _drain(self) -> None:
        t0 = time.thread_time()
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            self.handle_frame(msg)
        self._rx_time += time.thread_time() - t0

    def _send(self, msg: can.Message) -> None:
        self.bus.send(msg)
        if self.can_log is not None:
            self.can_log.log(msg, self.now, received=False)

    # --- the tick -----------------------------------------------------------------------------

    def step(self, now: float) -> None:
        """One control tick at vehicle time ``now``: drain CAN, run the five stages, talk to the link."""
        with self._lock:
            self._drain()
            self._run(now)

    def _run(self, now: float, cpu0: float | None = None) -> None:
        # The cost is CPU time of this thread: what the FC itself uses, not the GIL waits when the
        # simulator shares the process (in-process SITL). Stage splits use the cheaper wall clock
        # (thread_time is a system call, ~3 µs here); the wall time per tick is kept (self.latency).
        if cpu0 is None:  # (the lockstep path passes the thread time it read already)
            cpu0 = self._cost_clock()
        clock = time.perf_counter
        t0 = clock()
        dt = now - self.now if now > self.now else 0.0  # this tick's period: the next one's too
        self.now = now
        sample = self.sensors.sample(now)
        est = self.estimator.step(sample)
        if est is not None:
            self.estimate = est
        self._watch_phantom(est)
        t1 = clock()
        if self.link is not None:
            self._poll_link(now)
        t2 = clock()
        # Health: what the ESCs were told last tick decides whether the checks run; in ABORT too
        # (thrusters off in the water: one that pushes anyway is a fault the failsafe must know).
        self.health.check(now, self.command is not None and (self.command.armed
                                                             or self.executor.mode == Mode.ABORT))
        faults = self.health.identified()
        found = {f.thruster for f in faults}
        key = tuple(sorted((f.thruster, int(f.kind)) for f in faults))
        if key != self._fault_key:  # a new ESC-side fault: the phantom window saw it unexplained
            self._fault_key = key
            self.phantom.restart(now)
        faults = (*faults, *(f for f in self.phantom.faults if f.thruster not in found))
        self._current_faults = faults
        self._fault_reports, fault_events = self.reporter.update(now, faults)
        self._events.extend(fault_events)
        self.executor.report_identified(faults, now)
        self.executor.note_link(self._link_silence(), now)
        out = self.executor.step(now, est)
        t3 = clock()
        cmd = self.allocator.allocate(out.request, now, out.armed, out.unusable, out.faults)
        # The model is driven by what the thrusters are expected to deliver (identified faults),
        # through the ESC lag over the next period (the same period as this one, in lockstep).
        target = cmd.thrust if cmd.delivered is None else cmd.delivered
        for f in out.faults:  # a stuck thruster's thrust does not follow the ESC lag
            if f.kind == ThrusterFaultKind.STUCK:
                self.thrust_lag.output[f.thruster - 1] = f.disturbance
        self._est_thrust = self.thrust_lag.step(target, dt, self.params.get("HLTH_TAU"))
        self.estimator.set_thrust(self._est_thrust)
        self.health.observe_command(cmd)
        t4 = clock()
        for frame in self.driver.frames(cmd):
            self._send(frame)
        for frame in self.node_status.frames(now, out.status.mode, out.armed, out.unusable):
            self._send(frame)
        self.driver.update(now, out.armed)
        self.output, self.command = out, cmd
        t5 = clock()
        if self.link is not None:
            try:
                self.link.publish(self.telemetry())
            except Exception as exc:
                self._link_failed("publish", exc)
        t6 = clock()
        st = self.stage_time
        st["rx"] += self._rx_time
        st["estimator"] += t1 - t0
        st["link"] += (t2 - t1) + (t6 - t5)
        st["executor"] += t3 - t2
        st["allocator"] += t4 - t3
        st["driver"] += t5 - t4
        self.cost.add(self._cost_clock() - cpu0 + self._rx_time)
        self.latency.add(t6 - t0)
        self._rx_time = 0.0

    def _watch_phantom(self, est: StateEstimate | None) -> None:
        """Model-based detection (odin_fc.health.phantom) while armed, deep enough, not at the surface."""
        ex = self.executor
        g = self.params.get
        if not ex.armed:
            # ABORT keeps what was found (the failsafe's decisions use it); disarmed forgets it.
            if ex.mode != Mode.ABORT and (self.phantom.faults or self.phantom.statistic):
                self.phantom.reset()
            return
        active = (g("PHAN_DETECT") >= 0.5 and g("FAULT_DETECT") >= 0.5 and est is not None
                  and float(est.state[2]) > g("PHAN_MIN_DEPTH") and ex.mode in _PHANTOM_MODES)
        self.phantom.update(est, self._est_thrust, active, frozenset(ex.faulted))
        dx = self.phantom.take_correction()
        if dx is not None:
            # The phantom's model changed: x, y (and u, v) as the new model would have reckoned them.
            self.estimator.shift(dx)
            moved = math.hypot(float(dx[0]), float(dx[1]))
            if moved >= RECKON_EVENT_M:
                latched = ", ".join(str(f.thruster) for f in self.phantom.faults)
                text = (f"dead reckoning redone for the phantom model (thruster {latched}"
                        if latched else "dead reckoning redone (phantom withdrawn")
                self._events.append(VehicleEvent(self.now, MAV_SEVERITY_INFO,
                                                 f"{text}): x {dx[0]:+.2f} m, y {dx[1]:+.2f} m"))

    def _poll_link(self, now: float) -> None:
        assert self.link is not None
        try:
            commands = self.link.poll(now)
        except Exception as exc:
            self._link_failed("poll", exc)
            return
        for op in commands:
            result = self.executor.command(op, now)
            try:
                self.link.reply(op, result)
            except Exception as exc:
                self._link_failed("reply", exc)

    def _link_silence(self) -> float | None:
        """Seconds since a ground station was heard, when the link can tell (None: unknown)."""
        if self.link is None:
            return None
        try:
            silence = self.link.ground_silence()
            return None if silence is None else float(silence)
        except Exception as exc:
            self._link_failed("ground_silence", exc)
            return None

    def _link_failed(self, what: str, exc: Exception) -> None:
        # The ground link must never stop the control loop: log (the first few, then every 100th).
        self.link_errors += 1
        if self.link_errors <= 5 or self.link_errors % 100 == 0:
            log.error("ground link %s failed (%d so far): %r", what, self.link_errors, exc)

    def stage_cost(self) -> dict[str, float]:
        """Mean wall time per tick (µs) of each stage since start: rx = decoding and routing frames."""
        n = max(1, self.cost.ticks)
        return {k: v / n * 1e6 for k, v in self.stage_time.items()}

    def telemetry(self) -> VehicleTelemetry:
        """Everything the ground link may report, as of the last tick (drains the executor's events)."""
        out = self.output
        ex = self.executor
        status = out.status if out is not None else ExecutorStatus(self.now, ex.mode, None, 0.0, ex.reason)
        return VehicleTelemetry(
            time=self.now,
            status=status,
            estimate=self.estimate,
            sensors=self.sensors.last_known,
            command=self.command,
            thrusters=tuple(self.driver.status),
            consumed_charge=self.driver.consumed_charge,
            current=self.driver.total_current(),
            unusable_thrusters=tuple(sorted(out.unusable)) if out is not None else (),
            events=(*self._drain_events(), *self.sensors.drain_events(), *self.estimator.drain_events(),
                    *self.executor.drain_events()),
            plan_origin=ex.plan_origin(),
            sensor_health=self._merged_sensor_health(),
            water_temperature=self.water_temperature,
            thruster_faults=self._current_faults,
            fault_reports=tuple(self._take_fault_reports()),
            can_errors=sum(self.frame_errors.values()),
        )

    def _take_fault_reports(self) -> list[ThrusterFault]:
        out, self._fault_reports = self._fault_reports, []
        return out

    def _drain_events(self) -> list[VehicleEvent]:
        out, self._events = self._events, []
        return out

    def _merged_sensor_health(self) -> tuple[SensorStatus, ...]:
        """Per channel: the sensor checks' status, else the innovation gate's (rebuilt on change)."""
        known = self.sensors.last_known  # its health is the latest sample's
        checks = known.health if known is not None else ()
        gated = self.estimator.gated_status(self.now)
        src = self._health_src
        if src is None or src[0] is not checks or src[1] is not gated:
            self._health_src = (checks, gated)
            by_name = {h.sensor: h for h in gated}
            by_name.update({h.sensor: h for h in checks if not h.healthy})
            self._sensor_health = tuple(by_name.get(n) or next(
                (h for h in checks if h.sensor == n), SensorStatus(n)) for n in SENSOR_NAMES)
        return self._sensor_health

    def submit(self, cmd: OperatorCommand) -> CommandResult:
        """Hand one operator command to the executor (in-process use, tests); returns its answer."""
        with self._lock:
            return self.executor.command(cmd, self.now)

    # --- clocks -------------------------------------------------------------------------------

    def run_lockstep(self, stop: threading.Event, timeout_s: float = 10.0) -> int:
        """Serve SITL ticks until ``stop`` is set or no SITL_SYNC arrives for ``timeout_s``.

        Returns the number of ticks served.
        """
        served = 0
        last = time.monotonic()
        # CPU time between two ticks is all frame reception (a blocked recv uses none): the rx cost.
        self._rx_start = time.thread_time()
        while not stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                if time.monotonic() - last > timeout_s:
                    log.warning("lockstep: no SITL_SYNC for %.1f s, stopping", timeout_s)
                    break
                continue
            outcome = self._serve_frame(msg)
            if outcome is not None:
                last = time.monotonic()
                served += outcome
                self._rx_start = time.thread_time()
        return served

    def poll_lockstep(self) -> int:
        """Serve every frame waiting on the bus without blocking; returns the ticks stepped (0 or 1).

        The cooperative twin of :meth:`run_lockstep` for a flight controller that shares a thread
        with the simulator (``odin-sim vehicle --fc inline``): the same frames, the same protocol and
        the same steps, only scheduled by the caller instead of a blocking ``recv``.
        """
        msg = self.bus.recv(timeout=0.0)
        if msg is None:
            return 0
        served = 0
        # One thread with the simulator: the FC's time inside its own calls is its CPU time, and
        # perf_counter costs 0.05 µs where thread_time is a system call (~1 µs, much more on a
        # loaded VM, three times a tick).
        self._cost_clock = time.perf_counter
        self._rx_start = time.perf_counter()
        while msg is not None:
            served += self._serve_frame(msg) or 0
            msg = self.bus.recv(timeout=0.0)
        return served

    def _serve_frame(self, msg: can.Message) -> int | None:
        """Handle one lockstep frame: None (not a sync), 0 (a repeated sync answered), 1 (a tick run)."""
        with self._lock:
            self.handle_frame(msg)
            if self._pending_sync is None:
                return None
            tick, period_us, repeat = self._pending_sync
            self._pending_sync = None
            if repeat:  # this tick's commands are on the bus already: answer again, no second step
                self.sync_repeats += 1
                self._send(self._fc_sync.encode(tick, timestamp=self.now))
                return 0
            self.tick = tick
            self._period_us = period_us
            cpu0 = self._cost_clock()
            self._rx_time = cpu0 - self._rx_start
            self._run(tick * period_us * 1e-6, cpu0)
            self._send(self._fc_sync.encode(tick, timestamp=self.now))
            return 1

    def run_free(self, stop: threading.Event) -> int:
        """Run at ``rate_hz`` on the monotonic clock until ``stop`` is set; returns ticks run."""
        period = 1.0 / self.config.rate_hz
        next_t = time.monotonic()
        ticks = 0
        while not stop.is_set():
            now = time.monotonic()
            if now < next_t:
                stop.wait(next_t - now)
                continue
            self.step(now)
            ticks += 1
            next_t += period
            if time.monotonic() - next_t > 10 * period:  # far behind (suspended?): do not burst
                log.warning("free-running loop late by %.3f s, skipping ticks", time.monotonic() - next_t)
                next_t = time.monotonic()
        return ticks

    def frame_report(self) -> str:
        """One line: frames refused or not understood, by kind (what SYS_STATUS errors_comm sums)."""
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.frame_errors.items())) or "none"
        return (f"CAN frames refused: {sum(self.frame_errors.values())} ({kinds}); "
                f"unknown ids {self.unknown_frames}; sync repeats {self.sync_repeats}")

    def close(self) -> None:
        """Zero the thrusters, release the bus, the link and the log."""
        with self._lock:
            s = self.cost.summary()
            if s.get("ticks"):
                log.info("FC cost per tick over %d ticks: mean %.0f µs, p50 %.0f, p99 %.0f, max %.0f",
                         s["ticks"], s["mean_us"], s["p50_us"], s["p99_us"], s["max_us"])
                log.info("FC cost per stage (mean µs/tick): %s",
                         ", ".join(f"{k} {v:.0f}" for k, v in self.stage_cost().items()))
            log.info("%s", self.frame_report())
            try:
                for frame in self.driver.frames(ThrustCommand(self.now, np.zeros(N_THRUSTERS), False)):
                    self._send(frame)
            except can.CanError as exc:  # the bus may already be gone at shutdown
                log.warning("could not send the final zero-thrust frames: %s", exc)
            if self.link is not None:
                self.link.close()
            if self.can_log is not None:
                self.can_log.close()
            if self._own_bus:
                self.bus.shutdown()
