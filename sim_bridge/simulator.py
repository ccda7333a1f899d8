"""The SITL vehicle: physics + ESCs + sensors on a CAN bus, in lockstep with the flight controller.

Per control tick k (vehicle time t_k = k·period), see docs/sitl.md:

1. apply the faults due at t_k; wait for the wall clock if paced;
2. send the sensor frames sampled during the last period, the ESC status frames (when due) and
   ``SITL_SYNC(Tick=k)``;
3. read the bus until ``FC_SYNC(Tick=k)``, feeding every ``THRUSTER_CMD_i`` to its ESC;
4. integrate one period (RK4 substeps, thrust from the ESCs), sample the sensors, record the truth.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from odin_fc.model.params import N_STATES, N_THRUSTERS, VehicleParams, default_params
from odin_fc.protocol.can.codec import (
    FC_STATUS_ID,
    FC_SYNC_ID,
    SITL_SYNC_ID,
    THRUSTER_CMD_BASE_ID,
    decode,
    message_codec,
)
from odin_fc.protocol.can.logger import CandumpLogger
from sim_bridge.clock import ClockGate, GateTimeoutError, Pacer, SimClock
from sim_bridge.esc import EscBank, EscConfig
from sim_bridge.faults import FaultInjector
from sim_bridge.mismatch import ModelMismatch
from sim_bridge.physics import Physics
from sim_bridge.sensors import SensorConfig, SensorSuite
from sim_bridge.truth import TruthRecorder

# Frames the simulated bus loss (frame_drop) spares: the lockstep clock, and the FC's status, which
# the simulator reads to time faults from mission events (a lost one would shift a fault by up to
# the 1 s repeat period). All three are part of the test rig's bookkeeping, not of what is tested.
_CLOCK_IDS = frozenset({SITL_SYNC_ID, FC_SYNC_ID, FC_STATUS_ID})
_CMD_INDEX = {THRUSTER_CMD_BASE_ID + i: i - 1 for i in range(1, N_THRUSTERS + 1)}


class SimError(RuntimeError):
    """The run cannot go on (the flight controller stopped answering, bad configuration...)."""


class _StoppedError(Exception):
    """The stop event was set while waiting for the flight controller."""


@dataclass(frozen=True)
class SimConfig:
    """What to simulate and how fast."""

    duration: float | None = 60.0  # s of vehicle time; None: until stopped
    period: float = 0.02  # s, control tick (50 Hz)
    physics_dt: float = 0.005  # s, RK4 substep (200 Hz)
    seed: int = 0
    speedup: float | None = None  # None: as fast as possible; 1.0: real time; X: X times real time
    lockstep: bool = True  # wait for FC_SYNC each tick (False: free-running FC, commands taken as they come)
    sync_timeout: float = 10.0  # wall seconds to wait for FC_SYNC before giving up
    esc: EscConfig = field(default_factory=EscConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    initial_state: tuple[float, ...] = (0.0,) * N_STATES  # floating at the origin
    # Probability that a CAN frame is lost on the bus (each direction, each frame independently;
    # never the SITL_SYNC/FC_SYNC clock frames). Seeded from ``seed`` but on its own generator, so
    # turning it on does not change the sensor noise.
    frame_drop: float = 0.0
    # The simulated vehicle's drag and added mass scaled against the FC's model (default: none).
    model_mismatch: ModelMismatch = field(default_factory=ModelMismatch)

    def __post_init__(self) -> None:
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0 s (or None: until stopped), got {self.duration}")
        if len(self.initial_state) != N_STATES or not all(math.isfinite(v) for v in self.initial_state):
            raise ValueError(f"initial_state must be {N_STATES} finite numbers")
        if not (math.isfinite(self.sync_timeout) and self.sync_timeout > 0):
            raise ValueError(f"sync_timeout must be > 0 s, got {self.sync_timeout}")
        if not (math.isfinite(self.frame_drop) and 0.0 <= self.frame_drop < 1.0):
            raise ValueError(f"frame_drop must be a probability in [0, 1), got {self.frame_drop}")


@dataclass
class SimResult:
    """What a run produced: truth, counters and timing."""

    truth: TruthRecorder
    summary: dict[str, Any]


class Simulator:
    """One simulated ODIN on ``bus``; :meth:`run` drives the lockstep loop in the calling thread."""

    def __init__(
        self,
        config: SimConfig,
        bus: can.BusABC,
        *,
        params: VehicleParams | None = None,
        faults: FaultInjector | None = None,
        log: CandumpLogger | None = None,
        fc_alive: Callable[[], bool] | None = None,
        announce: bool = False,
        gate: ClockGate | None = None,
    ) -> None:
        self.config = config
        self.bus = bus
        # The simulated vehicle: the model's parameters, scaled by the configured mismatch (if any).
        self.params = config.model_mismatch.apply(params or default_params())
        self.faults = faults or FaultInjector()
        self.log = log
        self.fc_alive = fc_alive
        # A flight controller in another process may join the bus after tick 0 went out (frames sent
        # before a python-can-remote client connects are lost): repeat tick 0 until it answers.
        self.announce = announce
        # Lockstep with the ground station (None: vehicle time runs free, paced or not).
        self.gate = gate
        self.fc_mode: int | None = None  # the FC's mode in its last FC_STATUS frame
        self._mode_changed = False  # ... and it changed during the last tick
        self.clock = SimClock(config.period)
        self.physics = Physics(self.params, self.clock.period, config.physics_dt)
        self.substeps = self.physics.substeps
        self.esc = EscBank(self.params, config.esc, self.clock.period, self.substeps,
                           water_temperature=config.sensors.water_temperature)
        ratio = (1.0 / self.clock.period) / config.esc.status_rate
        self.status_every = round(ratio)
        if self.status_every < 1 or abs(ratio - self.status_every) > 1e-6:
            raise ValueError(
                f"ESC status_rate={config.esc.status_rate:g} Hz must divide the control rate "
                f"{1.0 / self.clock.period:g} Hz"
            )
        self.rng = np.random.default_rng(config.seed)
        self.sensors = SensorSuite(self.params, config.sensors, self.physics.h, self.rng)
        self.ticks = self.clock.ticks(config.duration) if config.duration is not None else None
        if self.ticks is not None and self.ticks < 1:
            raise ValueError(f"duration {config.duration} s is shorter than one control period")
        self.truth = TruthRecorder(self.ticks, self.clock.period)
        self.pacer = Pacer(self.clock.period, config.speedup)
        self.state = np.array(config.initial_state, dtype=float)
        self.truth.state[0] = self.state
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_dropped = 0
        self._drop_rng = np.random.default_rng([config.seed, 0x0D120])  # independent of sensor noise
        self._drop_on = config.frame_drop > 0.0  # checked per frame: a bool, not a call
        self.wait_time = 0.0  # wall s spent waiting for the FC
        self.fc_response: list[float] = []  # wall s from SITL_SYNC to FC_SYNC, per tick
        self._stop: threading.Event | None = None
        self.startup = 0.0  # wall s until the FC answered tick 0
        self._startup_cpu = 0.0
        self._cpu_at_start = 0.0

    # -- bus -----------------------------------------------------------------------------------
    def _send(self, frames: list[can.Message]) -> None:
        bus, log = self.bus, self.log
        drop = self._drop_on
        for msg in frames:
            if drop and self._dropped(msg):
                continue
            bus.send(msg)
            if log is not None:
                log.log(msg, msg.timestamp, received=False)
        self.frames_sent += len(frames)

    def _dropped(self, msg: can.Message) -> bool:
        """Bus loss (``frame_drop``): True when this frame is lost; the lockstep clock frames never are."""
        p = self.config.frame_drop
        if p <= 0.0 or msg.arbitration_id in _CLOCK_IDS:
            return False
        if self._drop_rng.random() < p:
            self.frames_dropped += 1
            return True
        return False

    def _handle(self, msg: can.Message, t: float) -> int | None:
        """Feed one received frame to the ESCs; returns the Tick of an FC_SYNC, else None."""
        self.frames_received += 1
        if self._drop_on and self._dropped(msg):
            return None
        if self.log is not None:
            self.log.log(msg, t, received=True)
        decoded = decode(msg)
        if decoded is None:
            return None
        sig = decoded[1]
        index = _CMD_INDEX.get(msg.arbitration_id)
        if index is not None:
            self.esc.command(index, sig["Setpoint"], sig["Arm"], sig["Counter"], t)
            return None
        if msg.arbitration_id == FC_SYNC_ID:
            return int(sig["Tick"])
        if msg.arbitration_id == FC_STATUS_ID:
            mode = int(sig["Mode"])
            if mode != self.fc_mode:
                self.fc_mode, self._mode_changed = mode, True
                self.faults.note_mode(t, mode)  # anchors faults timed from mission events
        return None

    def _await_fc(self, tick: int, t: float, resend: list[can.Message] | None = None) -> None:
        """Read the bus until FC_SYNC(tick) (lockstep) or until it is empty (free-running FC)."""
        bus = self.bus
        if not self.config.lockstep:
            while (msg := bus.recv(0.0)) is not None:
                self._handle(msg, t)
            return
        want = tick & 0xFFFFFFFF
        start = time.perf_counter()
        deadline = start + self.config.sync_timeout
        resent = start
        while True:
            msg = bus.recv(0.5)
            if msg is not None and self._handle(msg, t) == want:
                now = time.perf_counter()
                if tick == 0:
                    self.startup = now - start  # the FC joining, not a control-loop cost
                    self._startup_cpu = time.process_time() - self._cpu_at_start
                else:
                    self.fc_response.append(now - start)
                    self.wait_time += now - start
                return
            # Every 0.5 s of wall time, whatever else is on the bus (a late FC must not wait for a
            # silence that another node's traffic may never leave).
            if resend and time.perf_counter() - resent >= 0.5:
                self._send(resend)
                resent = time.perf_counter()
            if msg is not None and time.perf_counter() <= deadline:
                continue  # other traffic: keep reading (the deadline still applies)
            if self._stop is not None and self._stop.is_set():
                raise _StoppedError
            if self.fc_alive is not None and not self.fc_alive():
                raise SimError(f"the flight controller stopped before answering tick {tick} (t = {t:.3f} s)")
            if time.perf_counter() > deadline:
                raise SimError(
                    f"no FC_SYNC(Tick={tick}) within {self.config.sync_timeout:g} s: the flight controller "
                    f"is not answering SITL_SYNC (t = {t:.3f} s)"
                )

    # -- the loop ------------------------------------------------------------------------------
    def run(self, stop: threading.Event | None = None) -> SimResult:
        """Simulate ``config.duration`` s (or until ``stop`` is set); returns the truth and a summary."""
        self._stop = stop
        wall_start = time.perf_counter()
        cpu_start = self._cpu_at_start = time.process_time()
        h_sub = self.substeps
        x = self.state
        pending = self.sensors.sample(0, x, x)
        period_us = self.clock.period_us
        sync = message_codec("SITL_SYNC")
        if sync.signal_names != ("Tick", "PeriodUs"):  # positional below: the DBC is the authority
            raise SimError(f"SITL_SYNC signals in the DBC are {sync.signal_names}, expected Tick, PeriodUs")
        stopped_early = False
        for k in range(self.ticks) if self.ticks is not None else itertools.count():
            if stop is not None and stop.is_set():
                stopped_early = True
                break
            t = self.clock.time(k)
            if self.gate is not None:
                idle = self.gate.idle
                try:
                    granted = self.gate.pass_tick(k, k * period_us, self._mode_changed, self.fc_mode, stop)
                except GateTimeoutError as exc:
                    raise SimError(str(exc)) from exc
                if not granted:
                    stopped_early = True
                    break
                self._mode_changed = False
                if self.gate.idle != idle and k > 0:
                    self.pacer.rebase(k)  # after a pause, pace on from now (no catch-up burst)
            fa = self.faults.update(t)
            self.pacer.wait_for_tick(k)
            if k % self.status_every == 0:
                pending.extend(self.esc.status_frames(t, fa))
            pending.append(sync.encode(k, period_us, timestamp=t))
            self._send(pending)
            try:
                self._await_fc(k, t, resend=pending if (k == 0 and self.announce) else None)
            except _StoppedError:
                stopped_early = True
                break
            if k == 0:
                self.pacer.rebase(1)
            gammas = self.esc.advance(t, fa)
            states = self.physics.advance(x, gammas)
            pending = self.sensors.sample_period(k * h_sub + 1, states, x)
            x = states[-1]
            esc = self.esc
            self.truth.record(k + 1, self.clock.time(k + 1), x, esc.mean_true_thrust, esc.mean_current,
                              esc.target, esc.energized, fa.codes, esc.fault_flags())
        self.state = x
        if self.gate is not None:
            ran = self.truth.rows - 1
            self.gate.end(ran, ran * period_us, self.fc_mode)
        paused = self.gate.idle if self.gate is not None else 0.0
        wall = time.perf_counter() - wall_start - self.startup - paused
        cpu = time.process_time() - cpu_start - self._startup_cpu
        return SimResult(self.truth, self._summary(wall, cpu, stopped_early))

    def _summary(self, wall: float, cpu: float, stopped_early: bool) -> dict[str, Any]:
        truth = self.truth
        ticks_run = truth.rows - 1
        vehicle_time = ticks_run * self.clock.period
        pace = self.pacer.stats()
        response = np.asarray(self.fc_response) * 1e3
        sim_cost = max(0.0, wall - self.wait_time - self.pacer.idle)
        return {
            "vehicle_time_s": vehicle_time,
            "ticks": ticks_run,
            "stopped_early": stopped_early,
            "period_s": self.clock.period,
            "physics_dt_s": self.physics.h,
            "seed": self.config.seed,
            "speedup_requested": self.config.speedup,
            "wall_s": wall,  # from the FC's first answer to the end (startup_s excluded)
            "startup_s": self.startup,
            # CPU seconds of this whole process (simulator and an in-process FC): on a shared
            # machine, vehicle time / CPU time is the speed an unloaded core would give.
            "cpu_s": cpu,
            "realtime_multiple_cpu": vehicle_time / cpu if cpu > 0 else math.inf,
            "realtime_multiple": vehicle_time / wall if wall > 0 else math.inf,
            # Wall time of the simulator's own work: excludes pacing and the wait for FC_SYNC (during
            # which it also decodes the FC's frames), so it slightly underestimates.
            "sim_cost_per_tick_us": (sim_cost / ticks_run * 1e6) if ticks_run else 0.0,
            "fc_response_p50_ms": float(np.percentile(response, 50)) if len(response) else None,
            "fc_response_p99_ms": float(np.percentile(response, 99)) if len(response) else None,
            "pacing": pace,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "frames_dropped": self.frames_dropped,
            "commands_received": self.esc.commands_received,
            "stale_commands": self.esc.stale_commands,
            "final_state": [float(v) for v in truth.state[truth.rows - 1]],
            "max_depth_m": float(truth.state[: truth.rows, 2].max()),
            "consumption_As": truth.consumption(),
            "faults": [e.describe() for e in self.faults.history],
        }

