"""The lockstep clock: one simulated time for simulator and flight controller, optionally paced.

Vehicle time is ``tick × period`` computed from integer microseconds (no float drift over long
runs), the same formula the flight controller applies to ``SITL_SYNC`` (Tick × PeriodUs × 1e-6).
The pacer decides only *when on the wall clock* a tick starts: as fast as possible (no pacing),
real time (speed-up 1), or any speed-up X. Pacing never changes what is computed, so a paced run
gives the same result as an unpaced one.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


class SimClock:
    """Tick ↔ vehicle time for a fixed control period."""

    def __init__(self, period: float) -> None:
        period_us = round(period * 1e6)
        if period_us <= 0 or abs(period_us - period * 1e6) > 1e-3:
            raise ValueError(f"control period must be a positive whole number of microseconds, got {period}")
        self.period_us = period_us
        self.period = period_us * 1e-6

    def time(self, tick: int) -> float:
        """Vehicle time in seconds of tick ``tick``."""
        return tick * self.period_us * 1e-6

    def ticks(self, duration: float) -> int:
        """Number of whole periods in ``duration`` seconds (rounded to the nearest)."""
        return round(duration / self.period)


class Pacer:
    """Starts tick k at wall time t0 + k·period/speedup; ``speedup=None`` does not wait at all.

    It records, per tick, how late the tick really started (for the jitter report). Sleeping
    ends 0.3 ms early and the rest is spun, so a tick starts within tens of microseconds of its
    time on an idle machine.
    """

    SPIN = 3e-4  # s of busy-wait at the end of each wait

    def __init__(self, period: float, speedup: float | None) -> None:
        if speedup is not None and not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(
                f"speed-up must be a positive number (or None for as fast as possible), got {speedup}"
            )
        self.period = period
        self.speedup = speedup
        self._t0: float | None = None
        self.starts: list[float] = []
        self.idle = 0.0  # wall s spent waiting for ticks to be due

    def wait_for_tick(self, tick: int) -> None:
        """Block until tick ``tick`` is due, then note its start time."""
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now - tick * self.period / (self.speedup or 1.0)
        if self.speedup is not None:
            due = self._t0 + tick * self.period / self.speedup
            remaining = due - now
            if remaining > self.SPIN:
                time.sleep(remaining - self.SPIN)
            while time.perf_counter() < due:
                pass
            after = time.perf_counter()
            self.idle += after - now
            now = after
        self.starts.append(now)

    def rebase(self, next_tick: int) -> None:
        """Make ``next_tick`` due now and forget earlier starts (after the FC joined at tick 0)."""
        self._t0 = time.perf_counter() - next_tick * self.period / (self.speedup or 1.0)
        self.starts = []
        self.idle = 0.0

    def stats(self) -> dict[str, float]:
        """Wall time, achieved speed-up, and the jitter of tick intervals (ms) when paced."""
        starts = np.asarray(self.starts)
        out: dict[str, float] = {"ticks": float(len(starts))}
        if len(starts) < 2:
            return out
        wall = float(starts[-1] - starts[0])
        out["wall_s"] = wall
        out["speedup"] = (len(starts) - 1) * self.period / wall if wall > 0 else math.inf
        if self.speedup is not None:
            intervals = np.diff(starts)
            nominal = self.period / self.speedup
            jitter = np.abs(intervals - nominal) * 1e3
            late = (starts - (starts[0] + nominal * np.arange(len(starts)))) * 1e3
            out.update(
                jitter_p50_ms=float(np.percentile(jitter, 50)),
                jitter_p99_ms=float(np.percentile(jitter, 99)),
                jitter_max_ms=float(jitter.max()),
                lateness_p99_ms=float(np.percentile(late, 99)),
                lateness_max_ms=float(late.max()),
            )
        return out


@dataclass(frozen=True)
class ClockReport:
    """Where a gated clock stopped (the content of MAVLink ODIN_SIM_CLOCK)."""

    seq: int  # the last grant served
    time_us: int  # vehicle time now: every tick before it has run
    tick: int  # the next tick to run
    state: int  # ClockState
    fc_mode: int  # the FC's mode in its last FC_STATUS frame, 255 if none seen


class ClockState:
    """ODIN_SIM_CLOCK_STATE values (the dialect's enum)."""

    FREE = 0
    PAUSED = 1
    PAUSED_ON_MODE_CHANGE = 2
    ENDED = 3


class GateTimeoutError(RuntimeError):
    """No grant came for too long: the ground station that drives the clock is gone."""


class ClockGate:
    """Lockstep with a ground station: vehicle time runs only as far as it grants.

    The ground station sends grants (``ODIN_SIM_STEP``: run until time T, optionally stop early at
    a mode change of the flight controller); the simulator calls :meth:`pass_tick` before each tick
    and blocks there while the tick is not granted. Each time it stops it reports where
    (``on_pause``), after every frame and MAVLink message of the ticks before has been sent, so the
    ground station reads all of them before it decides anything. Then everything the ground station
    does lands at a defined vehicle time, and a mission is reproducible whatever the machine's speed.
    The contract needs nothing simulated: a hardware-in-the-loop bench can serve the same grants.
    """

    def __init__(self, on_pause: Callable[[ClockReport], None], timeout: float = 600.0) -> None:
        self._on_pause = on_pause
        self._timeout = timeout  # wall s without any grant while paused -> GateTimeoutError
        self._cond = threading.Condition()
        self._seq = 0  # newest grant
        self._until_us = 0
        self._pause_on_mode = False
        self._last_report: ClockReport | None = None
        self._heard = time.perf_counter()  # the last grant, new or repeated (the ground station's keep-alive)
        self.idle = 0.0  # wall s spent paused

    def grant(self, seq: int, until_us: int, pause_on_mode_change: bool) -> None:
        """A grant from the ground station (any thread). A repeated ``seq`` re-sends the last report.

        Any grant, new or repeated, says the ground station is still there: a repeated one is its
        keep-alive while it solves a replan with the vehicle paused (no time passes).
        """
        with self._cond:
            self._heard = time.perf_counter()
            if seq <= self._seq:
                report = self._last_report
                if report is not None and report.seq == seq:
                    self._on_pause(report)  # the answer was lost: say it again
                return
            self._seq, self._until_us, self._pause_on_mode = seq, int(until_us), pause_on_mode_change
            self._cond.notify_all()

    def pass_tick(self, tick: int, time_us: int, mode_changed: bool, fc_mode: int | None,
                  stop: threading.Event | None) -> bool:
        """Block until tick ``tick`` (at ``time_us``) is granted; False if ``stop`` was set meanwhile.

        ``mode_changed``: the FC changed mode in the previous tick (stop there if the grant asks).
        """
        with self._cond:
            paused_since: float | None = None
            state = ClockState.PAUSED_ON_MODE_CHANGE if (mode_changed and self._pause_on_mode) else None
            served = -1
            while True:
                if state is None and time_us >= self._until_us:
                    state = ClockState.PAUSED
                if state is None:
                    break
                if served != self._seq:  # report once per grant we stop at
                    served = self._seq
                    report = ClockReport(self._seq, time_us, tick, state, 255 if fc_mode is None else fc_mode)
                    self._last_report = report
                    self._on_pause(report)
                    paused_since = paused_since or time.perf_counter()
                    self._heard = time.perf_counter()  # the wait for the next grant starts now
                if stop is not None and stop.is_set():
                    return False
                self._cond.wait(0.1)
                if self._seq != served:  # a new grant: run on unless it stops us right here
                    state = None
                elif time.perf_counter() - self._heard > self._timeout:
                    raise GateTimeoutError(
                        f"no ODIN_SIM_STEP grant (new or repeated) for {self._timeout:g} s at t = "
                        f"{time_us * 1e-6:.3f} s: the ground station driving the clock is gone")
            if paused_since is not None:
                self.idle += time.perf_counter() - paused_since
            return True

    def end(self, tick: int, time_us: int, fc_mode: int | None) -> None:
        """Say that the run is over (no more time will pass)."""
        with self._cond:
            mode = 255 if fc_mode is None else fc_mode
            report = ClockReport(self._seq, time_us, tick, ClockState.ENDED, mode)
            self._last_report = report
            self._on_pause(report)
