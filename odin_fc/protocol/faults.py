"""Thruster fault specs: what the ground station asks the simulator's fault endpoint to inject.

The text syntax ``N:KIND[=ARGS][@WHEN]`` (:func:`parse_fault`, :meth:`FaultEvent.describe`) is what
``odin-sim --fault``, ``odin-gs mission run --fault`` and the campaign files carry, and the integer
codes (:data:`FAULT_CODES`) are the ``fault`` column of a SITL run's ``truth.npz``. Both sides use
this one definition; the injection itself (what the water sees) lives in ``sim_bridge.faults``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from odin_fc.model.params import N_THRUSTERS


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


def check_thruster(thruster: int) -> int:
    """``thruster`` as an int 1..8, or :class:`FaultError`."""
    if isinstance(thruster, bool) or not isinstance(thruster, int | np.integer):
        raise FaultError(f"thruster must be an integer 1..{N_THRUSTERS}, got {thruster!r}")
    if not 1 <= int(thruster) <= N_THRUSTERS:
        raise FaultError(f"thruster must be 1..{N_THRUSTERS}, got {thruster}")
    return int(thruster)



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
    return FaultEvent(time, check_thruster(thruster), spec, anchor)
