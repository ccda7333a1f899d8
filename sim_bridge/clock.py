"""The lockstep clock: one simulated time for simulator and flight controller, optionally paced.

Vehicle time is ``tick × period`` computed from integer microseconds (no float drift over long
runs), the same formula the flight controller applies to ``SITL_SYNC`` (Tick × PeriodUs × 1e-6).
The pacer decides only *when on the wall clock* a tick starts: as fast as possible (no pacing),
real time (speed-up 1), or any speed-up X. Pacing never changes what is computed, so a paced run
gives the same result as an unpaced one.
"""

from __future__ import annotations

import math
import time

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
