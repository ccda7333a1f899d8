"""Thruster fault injection for the simulated ESCs.

One fault at a time per thruster (a new one replaces the old); :meth:`FaultInjector.clear` heals it.

=========  =====================================================  ==========================================
kind       what the water sees (ground truth)                     what the ESC status frame says
=========  =====================================================  ==========================================
dead       no thrust, no current                                  Thrust 0, Rpm 0, Current 0, MISMATCH when
                                                                  the setpoint is not ~0
stuck      the given thrust, whatever the command or arming       that thrust and its current, MISMATCH
weak       gain × the thrust asked (gain in [0, 1))               the reduced thrust and its current, MISMATCH
phantom    gain × thrust asked + bias (calibration error)         what was asked, as if healthy: invisible
silent     thrust as asked (the ESC works)                        nothing: the ESC stops sending status
=========  =====================================================  ==========================================

Faults take effect at the first control-tick boundary at or after their time (tick resolution,
20 ms by default), so scheduled faults keep a run deterministic. :meth:`FaultInjector.inject`
and :meth:`FaultInjector.clear` may also be called from another thread during a run (e.g. a
MAVLink ``MAV_CMD_INJECT_FAILURE`` handler); they apply at the next tick boundary.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

from odin_fc.model.params import N_THRUSTERS
from odin_fc.protocol.faults import (
    FAULT_CODES,
    Anchor,
    FaultError,
    FaultEvent,
    FaultKind,
    FaultSpec,
    check_thruster,
    parse_fault,
)
from odin_fc.protocol.modes import Mode

__all__ = ["FAULT_CODES", "Anchor", "FaultArrays", "FaultError", "FaultEvent", "FaultInjector", "FaultKind",
           "FaultSpec", "parse_fault"]


@dataclass(frozen=True)
class FaultArrays:
    """Per-thruster values (index 0..7) the ESC bank applies; rebuilt only when faults change.

    Plain tuples, not numpy: the ESC loop runs per thruster in Python, where numpy's per-call cost
    on 8-element arrays is larger than the work.
    """

    dead: tuple[bool, ...]
    stuck: tuple[bool, ...]
    stuck_thrust: tuple[float, ...]
    gain: tuple[float, ...]
    bias: tuple[float, ...]
    phantom: tuple[bool, ...]
    silent: tuple[bool, ...]
    codes: tuple[int, ...]


class FaultInjector:
    """Holds the active fault of each thruster and a schedule of future changes."""

    def __init__(self) -> None:
        self._active: list[FaultSpec | None] = [None] * N_THRUSTERS
        self._schedule: list[FaultEvent] = []
        self._pending: list[tuple[int, FaultSpec | None]] = []  # from inject/clear, applied at next tick
        self._waiting: list[FaultEvent] = []  # anchored on a mission event not seen yet
        self.anchors: dict[Anchor, float] = {}  # vehicle time of each mission event seen
        self._mode: int | None = None
        self._lock = threading.Lock()
        self.history: list[FaultEvent] = []  # what was applied, with the vehicle time
        self.version = 0  # bumps on every applied change
        self._arrays = self._build()

    def inject(self, thruster: int, spec: FaultSpec) -> None:
        """Give thruster ``thruster`` (1..8) fault ``spec`` at the next tick boundary."""
        if not isinstance(spec, FaultSpec):
            raise FaultError(f"expected a FaultSpec, got {spec!r}")
        i = check_thruster(thruster)
        with self._lock:
            self._pending.append((i, spec))

    def clear(self, thruster: int) -> None:
        """Heal thruster ``thruster`` (1..8) at the next tick boundary."""
        i = check_thruster(thruster)
        with self._lock:
            self._pending.append((i, None))

    def schedule(self, time: float, thruster: int, spec: FaultSpec | None) -> None:
        """At vehicle time ``time`` s, give ``thruster`` fault ``spec`` (None clears it)."""
        if not math.isfinite(time) or time < 0:
            raise FaultError(f"fault time must be a finite number of seconds >= 0, got {time}")
        if spec is not None and not isinstance(spec, FaultSpec):
            raise FaultError(f"expected a FaultSpec or None, got {spec!r}")
        event = FaultEvent(float(time), check_thruster(thruster), spec)
        with self._lock:
            self._schedule.append(event)
            self._schedule.sort(key=lambda e: e.time)  # stable: same-time events keep their order

    def add(self, event: FaultEvent) -> None:
        """Schedule a parsed :class:`FaultEvent` (anchored ones once their mission event is seen)."""
        if event.anchor is Anchor.TIME:
            self.schedule(event.time, event.thruster, event.spec)
            return
        with self._lock:
            seen = self.anchors.get(event.anchor)
            if seen is None:
                self._waiting.append(event)
                return
        self.schedule(seen + event.time, event.thruster, event.spec)

    def note_mode(self, time: float, mode: int) -> None:
        """The flight controller is in ``mode`` (a HEARTBEAT custom_mode number) at vehicle time ``time``.

        Called by the simulator for every ``FC_STATUS`` frame; the first switch of each kind fixes
        its anchor, and the faults waiting for it are scheduled from there.
        """
        with self._lock:
            before, self._mode = self._mode, mode
            if before == mode:
                return
            fired = []
            if mode == Mode.PLAYBACK:
                fired.append(Anchor.PLAYBACK)
                if before == Mode.FAULT_HOLD:
                    fired.append(Anchor.REPLAN)
            elif mode == Mode.FAULT_HOLD:
                fired.append(Anchor.HOLD)
            due = []
            for anchor in fired:
                if anchor in self.anchors:
                    continue
                self.anchors[anchor] = time
                due += [e for e in self._waiting if e.anchor is anchor]
            self._waiting = [e for e in self._waiting if e not in due]
        for event in due:
            self.schedule(time + event.time, event.thruster, event.spec)

    @property
    def waiting(self) -> list[FaultEvent]:
        """Anchored faults whose mission event has not happened (yet)."""
        with self._lock:
            return list(self._waiting)

    def active(self, thruster: int) -> FaultSpec | None:
        """The fault thruster ``thruster`` (1..8) has now (None when healthy)."""
        return self._active[check_thruster(thruster) - 1]

    def update(self, time: float) -> FaultArrays:
        """Apply everything due at vehicle time ``time`` (called by the simulator at each tick)."""
        with self._lock:
            if not self._pending and not (self._schedule and self._schedule[0].time <= time + 1e-9):
                return self._arrays
            changes = [FaultEvent(time, i, s) for i, s in self._pending]
            self._pending.clear()
            while self._schedule and self._schedule[0].time <= time + 1e-9:
                due = self._schedule.pop(0)
                changes.append(FaultEvent(time, due.thruster, due.spec))
            for event in changes:
                self._active[event.thruster - 1] = event.spec
                self.history.append(event)
            self.version += 1
            self._arrays = self._build()
            return self._arrays

    def _build(self) -> FaultArrays:
        kinds = [s.kind if s else None for s in self._active]
        return FaultArrays(
            dead=tuple(k is FaultKind.DEAD for k in kinds),
            stuck=tuple(k is FaultKind.STUCK for k in kinds),
            stuck_thrust=tuple(s.thrust if s and s.kind is FaultKind.STUCK else 0.0 for s in self._active),
            gain=tuple(s.gain if s and s.kind in (FaultKind.WEAK, FaultKind.PHANTOM) else 1.0
                       for s in self._active),
            bias=tuple(s.bias if s and s.kind is FaultKind.PHANTOM else 0.0 for s in self._active),
            phantom=tuple(k is FaultKind.PHANTOM for k in kinds),
            silent=tuple(k is FaultKind.SILENT for k in kinds),
            codes=tuple(FAULT_CODES[k] for k in kinds),
        )
