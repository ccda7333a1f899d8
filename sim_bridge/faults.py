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
from enum import StrEnum

import numpy as np

from odin_fc.model.params import N_THRUSTERS
from odin_fc.protocol.modes import Mode


class FaultKind(StrEnum):
    """Kinds of thruster fault."""

    DEAD = "dead"
    STUCK = "stuck"
    WEAK = "weak"
    PHANTOM = "phantom"
    SILENT = "silent"


#: Integer codes stored in the ground truth (0 = healthy).
FAULT_CODES = {None: 0, FaultKind.DEAD: 1, FaultKind.STUCK: 2, FaultKind.WEAK: 3,
               FaultKind.PHANTOM: 4, FaultKind.SILENT: 5}


class FaultError(ValueError):
    """A fault spec or schedule entry is invalid."""


@dataclass(frozen=True)
class FaultSpec:
    """One thruster fault. ``thrust`` is used by STUCK, ``gain`` by WEAK and PHANTOM, ``bias`` by PHANTOM."""

    kind: FaultKind
    thrust: float = 0.0
    gain: float = 1.0
    bias: float = 0.0

    def __post_init__(self) -> None:
        for name in ("thrust", "gain", "bias"):
            if not math.isfinite(getattr(self, name)):
                raise FaultError(f"fault {self.kind.value}: {name} must be finite")
        if self.kind is FaultKind.WEAK and not 0.0 <= self.gain < 1.0:
            raise FaultError(f"fault weak: gain must be in [0, 1), got {self.gain}")
        if self.kind is FaultKind.PHANTOM and self.gain < 0.0:
            raise FaultError(f"fault phantom: gain must be >= 0, got {self.gain}")

    @classmethod
    def dead(cls) -> FaultSpec:
        """No thrust and no current."""
        return cls(FaultKind.DEAD)

    @classmethod
    def stuck(cls, thrust: float) -> FaultSpec:
        """Delivers ``thrust`` newtons (clamped to the thruster's bounds) whatever the command."""
        return cls(FaultKind.STUCK, thrust=thrust)

    @classmethod
    def weak(cls, gain: float) -> FaultSpec:
        """Delivers ``gain`` times the thrust asked."""
        return cls(FaultKind.WEAK, gain=gain)

    @classmethod
    def phantom(cls, gain: float, bias: float = 0.0) -> FaultSpec:
        """Delivers ``gain`` × asked + ``bias`` N while energised, and reports what was asked."""
        return cls(FaultKind.PHANTOM, gain=gain, bias=bias)

    @classmethod
    def silent(cls) -> FaultSpec:
        """Works, but stops sending status frames."""
        return cls(FaultKind.SILENT)

    def describe(self) -> str:
        """Short text, the same syntax :func:`parse_fault` reads (without thruster and time)."""
        if self.kind is FaultKind.STUCK:
            return f"stuck={self.thrust:g}"
        if self.kind is FaultKind.WEAK:
            return f"weak={self.gain:g}"
        if self.kind is FaultKind.PHANTOM:
            return f"phantom={self.gain:g},{self.bias:g}"
        return self.kind.value


class Anchor(StrEnum):
    """What a fault's time counts from: vehicle time 0, or a mission event the simulator sees on CAN.

    The flight controller's ``FC_STATUS`` frame carries its mode; the simulator notes the vehicle
    time of the first switch of each kind, so a fault lands exactly (to one control tick) relative
    to it, whatever the ground station or the wall clock do.
    """

    TIME = "t"  # absolute vehicle time
    PLAYBACK = "play"  # the first switch into PLAYBACK (playback of the uploaded plan starts)
    HOLD = "hold"  # the first switch into FAULT_HOLD (a thruster failure was detected)
    REPLAN = "replan"  # the first switch FAULT_HOLD -> PLAYBACK (the replanned plan starts)


#: Other names accepted for anchors on the command line.
_ANCHOR_ALIASES = {"resume": Anchor.REPLAN, "playback": Anchor.PLAYBACK, "fault_hold": Anchor.HOLD}


@dataclass(frozen=True)
class FaultEvent:
    """A scheduled or applied change: thruster 1..8 gets ``spec`` (None = cleared) at ``time``.

    ``time`` counts from ``anchor`` (vehicle time 0 by default); applied events (the injector's
    history) always carry the absolute vehicle time.
    """

    time: float
    thruster: int
    spec: FaultSpec | None
    anchor: Anchor = Anchor.TIME

    def describe(self) -> str:
        """``N:kind[=args]@t`` or ``N:kind[=args]@anchor+t``, the syntax :func:`parse_fault` reads."""
        what = self.spec.describe() if self.spec else "clear"
        when = f"{self.time:g}" if self.anchor is Anchor.TIME else f"{self.anchor.value}+{self.time:g}"
        return f"{self.thruster}:{what}@{when}"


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


def _check_thruster(thruster: int) -> int:
    if isinstance(thruster, bool) or not isinstance(thruster, int | np.integer):
        raise FaultError(f"thruster must be an integer 1..{N_THRUSTERS}, got {thruster!r}")
    if not 1 <= int(thruster) <= N_THRUSTERS:
        raise FaultError(f"thruster must be 1..{N_THRUSTERS}, got {thruster}")
    return int(thruster)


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
        i = _check_thruster(thruster)
        with self._lock:
            self._pending.append((i, spec))

    def clear(self, thruster: int) -> None:
        """Heal thruster ``thruster`` (1..8) at the next tick boundary."""
        i = _check_thruster(thruster)
        with self._lock:
            self._pending.append((i, None))

    def schedule(self, time: float, thruster: int, spec: FaultSpec | None) -> None:
        """At vehicle time ``time`` s, give ``thruster`` fault ``spec`` (None clears it)."""
        if not math.isfinite(time) or time < 0:
            raise FaultError(f"fault time must be a finite number of seconds >= 0, got {time}")
        if spec is not None and not isinstance(spec, FaultSpec):
            raise FaultError(f"expected a FaultSpec or None, got {spec!r}")
        event = FaultEvent(float(time), _check_thruster(thruster), spec)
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
        return self._active[_check_thruster(thruster) - 1]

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


def _parse_when(text: str, when: str, default_anchor: Anchor) -> tuple[float, Anchor]:
    """``12`` (seconds from the default anchor), ``t=40``, ``play+12``, ``hold+5``, ``replan+0.5``."""
    when = when.strip().lower()
    anchor = default_anchor
    if when.startswith("t="):
        anchor, when = Anchor.TIME, when[2:]
    elif when and not (when[0].isdigit() or when[0] in ".+-"):
        name, plus, offset = when.partition("+")
        name = name.strip()
        try:
            anchor = _ANCHOR_ALIASES.get(name) or Anchor(name)
        except ValueError:
            names = ", ".join(a.value for a in Anchor if a is not Anchor.TIME)
            raise FaultError(f"fault {text!r}: after '@' give seconds, t=SECONDS or EVENT+SECONDS; unknown "
                             f"event {name!r} (events: {names}; e.g. 12, t=40, hold+5)") from None
        when = offset if plus else "0"
    try:
        time = float(when)
    except ValueError:
        raise FaultError(f"fault {text!r}: time after '@' must be seconds, got {when!r}") from None
    return time, anchor


def parse_fault(text: str, default_anchor: Anchor = Anchor.TIME) -> FaultEvent:
    """Parse ``N:KIND[=ARGS][@WHEN]``, e.g. ``6:dead@12``, ``3:stuck=2.5@10``, ``2:weak=0.5``,
    ``4:phantom=0.8,0.3@0`` (gain, bias N), ``5:silent@20``, ``6:clear@30``. No ``@WHEN`` means 0.

    WHEN is seconds from ``default_anchor`` (``odin-sim``: vehicle time; ``odin-gs mission run``:
    playback start), or explicit: ``t=40`` (vehicle time), ``play+12``, ``hold+5`` (first
    FAULT_HOLD), ``replan+0.5`` (the replanned playback's start; also ``resume``)."""
    raw = text.strip()
    head, at, when = raw.partition("@")
    time, anchor = _parse_when(text, when, default_anchor) if at else (0.0, default_anchor)
    num, colon, rest = head.partition(":")
    if not colon:
        raise FaultError(f"fault {text!r}: expected THRUSTER:KIND[=ARGS][@SECONDS], e.g. 6:dead@12")
    try:
        thruster = int(num)
    except ValueError:
        raise FaultError(f"fault {text!r}: thruster must be 1..{N_THRUSTERS}, got {num!r}") from None
    kind_text, eq, args_text = rest.partition("=")
    kind_text = kind_text.strip().lower()
    try:
        args = [float(a) for a in args_text.split(",")] if eq else []
    except ValueError:
        raise FaultError(f"fault {text!r}: arguments must be numbers, got {args_text!r}") from None
    expected = {"dead": 0, "silent": 0, "clear": 0, "stuck": 1, "weak": 1, "phantom": (1, 2)}
    if kind_text not in expected:
        raise FaultError(f"fault {text!r}: unknown kind {kind_text!r} (use {', '.join(expected)})")
    n_ok = expected[kind_text]
    if (len(args) not in n_ok) if isinstance(n_ok, tuple) else len(args) != n_ok:
        raise FaultError(f"fault {text!r}: {kind_text} takes {n_ok} argument(s), got {len(args)}")
    spec: FaultSpec | None
    if kind_text == "clear":
        spec = None
    elif kind_text == "stuck":
        spec = FaultSpec.stuck(args[0])
    elif kind_text == "weak":
        spec = FaultSpec.weak(args[0])
    elif kind_text == "phantom":
        spec = FaultSpec.phantom(args[0], args[1] if len(args) > 1 else 0.0)
    else:
        spec = FaultSpec(FaultKind(kind_text))
    if not math.isfinite(time) or time < 0:
        raise FaultError(f"fault {text!r}: time must be >= 0 s")
    return FaultEvent(time, _check_thruster(thruster), spec, anchor)
