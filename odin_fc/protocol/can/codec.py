"""Encode and decode ODIN CAN frames with cantools, from the one database ``odin.dbc``.

No frame is packed by hand: every byte goes through cantools. This module adds what cantools
does not do for us:

- values are clamped to the signal's DBC range before encoding (cantools raises ``EncodeError``
  for out-of-range values; with ``strict=False`` it would silently wrap bits instead), and
  rolling counters (``Counter``, ``Tick``) wrap modulo their width;
- every :class:`can.Message` is built with ``is_extended_id=False`` (python-can defaults to
  extended ids, ODIN uses standard 11-bit ids);
- look-ups by name and id are cached dicts, because the lockstep loop encodes and decodes
  a few dozen frames per 20 ms tick.

Thrusters are numbered 1..8 here, as on the wire (``THRUSTER_CMD_1`` is thruster 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from odin_fc.model.params import N_THRUSTERS

#: The CAN database file, inside the installed package.
DBC_PATH = Path(str(resources.files("odin_fc.protocol.can").joinpath("odin.dbc")))

THRUSTER_CMD_BASE_ID = 0x100  # THRUSTER_CMD_i has id 0x100 + i
THRUSTER_STATUS_BASE_ID = 0x180  # THRUSTER_STATUS_i has id 0x180 + i
SENSOR_DEPTH_ID = 0x301
SENSOR_GYRO_ID = 0x311
SENSOR_ACCEL_ID = 0x312
SENSOR_ATTITUDE_ID = 0x321
SITL_SYNC_ID = 0x7F0
FC_SYNC_ID = 0x7F1

#: Signals that are rolling counters: they wrap modulo 2**bits instead of being clamped.
_WRAPPING_SIGNALS = frozenset({"Counter", "Tick"})


class CodecError(ValueError):
    """A frame cannot be encoded (unknown message or signal, missing or non-numeric value)
    or a known frame cannot be decoded (wrong length)."""


class EscFault(IntFlag):
    """Bits of ``THRUSTER_STATUS_i.FaultFlags`` (docs/can-protocol.md)."""

    OVERCURRENT = 1 << 0
    OVERTEMP = 1 << 1
    CMD_TIMEOUT = 1 << 2  # no command frame for longer than the ESC timeout: output forced to 0
    DISARMED = 1 << 3  # the last command had Arm = 0: output forced to 0
    MISMATCH = 1 << 4  # measured thrust far from the lagged setpoint (stall, stuck, fouled)
    STALE_COUNTER = 1 << 5  # a command frame repeated the previous counter value and was ignored
    CLAMPED = 1 << 6  # the setpoint was outside the thruster's bounds and was clamped
    INTERNAL = 1 << 7  # any other ESC fault (driver, sensor)


@dataclass(frozen=True)
class _SignalSpec:
    name: str
    minimum: float
    maximum: float
    wrap: int  # modulus for rolling counters, 0 for clamped signals


@dataclass(frozen=True)
class _MessageSpec:
    dbc: DbcMessage
    signals: tuple[_SignalSpec, ...]
    names: frozenset[str]
    fields: tuple[tuple[str, float, float, int], ...]  # (name, min, max, wrap) for the hot loop


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The ODIN CAN database (parsed once, cached)."""
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    if not isinstance(db, Database):  # pragma: no cover - the file is a DBC, not a DID/KCD
        raise CodecError(f"{DBC_PATH} is not a CAN database")
    return db


def _signal_spec(sig: Any) -> _SignalSpec:
    if sig.name in _WRAPPING_SIGNALS:
        return _SignalSpec(sig.name, 0.0, float(2**sig.length - 1), 2**sig.length)
    lo = float(sig.minimum) if sig.minimum is not None else -math.inf
    hi = float(sig.maximum) if sig.maximum is not None else math.inf
    return _SignalSpec(sig.name, lo, hi, 0)


@lru_cache(maxsize=1)
def _specs() -> tuple[dict[str, _MessageSpec], dict[int, _MessageSpec]]:
    by_name: dict[str, _MessageSpec] = {}
    by_id: dict[int, _MessageSpec] = {}
    for msg in load_database().messages:
        spec = _MessageSpec(
            dbc=msg,
            signals=tuple(_signal_spec(s) for s in msg.signals),
            names=frozenset(s.name for s in msg.signals),
            fields=tuple((s.name, s.minimum, s.maximum, s.wrap) for s in map(_signal_spec, msg.signals)),
        )
        by_name[msg.name] = spec
        by_id[msg.frame_id] = spec
    return by_name, by_id


def message_names() -> tuple[str, ...]:
    """Names of every message in the database."""
    return tuple(_specs()[0])


def signal_names(name: str) -> tuple[str, ...]:
    """Signal names of message ``name``, in DBC order."""
    return tuple(s.name for s in _spec(name).signals)


def frame_id(name: str) -> int:
    """The 11-bit CAN id of message ``name``."""
    return int(_spec(name).dbc.frame_id)


def _spec(name: str) -> _MessageSpec:
    try:
        return _specs()[0][name]
    except KeyError:
        raise CodecError(f"unknown CAN message '{name}' (not in {DBC_PATH.name})") from None


def encode(name: str, *, timestamp: float = 0.0, **signals: float) -> can.Message:
    """Build the frame ``name`` from physical signal values (every signal must be given).

    Values outside the DBC range are clamped to it; ``Counter``/``Tick`` wrap modulo their width.
    ``timestamp`` (seconds) is stored on the message, for logs (in SITL: the vehicle clock).
    """
    spec = _spec(name)
    if len(signals) != len(spec.signals):
        _raise_signal_mismatch(name, spec, signals)
    values: dict[str, float] = {}
    try:
        for key, lo, hi, wrap in spec.fields:
            value = signals[key]
            if wrap:
                values[key] = int(value) % wrap
            elif lo <= value <= hi:
                values[key] = value
            elif value != value:  # NaN
                raise CodecError(f"{name}.{key}: value is NaN")
            else:
                values[key] = lo if value < lo else hi
    except KeyError:
        _raise_signal_mismatch(name, spec, signals)
    except CodecError:
        raise
    except (TypeError, ValueError):
        bad = {k: v for k, v in signals.items() if not _is_number(v)}
        raise CodecError(f"{name}: signal value(s) not numbers: {bad}") from None
    # strict=False: the range check is done above (clamping), and it is 3x faster.
    data = spec.dbc.encode(values, scaling=True, padding=False, strict=False)
    return can.Message(
        arbitration_id=spec.dbc.frame_id,
        data=data,
        is_extended_id=False,
        timestamp=timestamp,
    )


def _is_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def _raise_signal_mismatch(name: str, spec: _MessageSpec, signals: dict[str, Any]) -> NoReturn:
    missing = sorted(spec.names - signals.keys())
    extra = sorted(signals.keys() - spec.names)
    parts = []
    if missing:
        parts.append(f"missing signal(s) {missing}")
    if extra:
        parts.append(f"unknown signal(s) {extra}")
    raise CodecError(f"{name}: {'; '.join(parts)} (signals are {list(signal_names(name))})")


def decode_strict(msg: can.Message) -> tuple[str, dict[str, Any]] | None:
    """Decode a frame into (message name, physical signal values); None for ids not in the database.

    Raises :class:`CodecError` for a known id with the wrong length, an extended id or a remote frame.
    """
    spec = _specs()[1].get(msg.arbitration_id)
    if spec is None:
        return None
    dbc = spec.dbc
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        raise CodecError(
            f"frame 0x{msg.arbitration_id:X} ({dbc.name}): expected a standard-id data frame"
        )
    if len(msg.data) != dbc.length:
        raise CodecError(
            f"frame 0x{msg.arbitration_id:X} ({dbc.name}): {len(msg.data)} data bytes, expected {dbc.length}"
        )
    values = dbc.decode(bytes(msg.data), decode_choices=False, scaling=True)
    return dbc.name, dict(values)  # type: ignore[arg-type]  # a single frame decodes to a mapping


def decode(msg: can.Message) -> tuple[str, dict[str, Any]] | None:
    """Like :func:`decode_strict` but returns None for malformed frames too (a receiver never crashes
    on a bad frame; count them with :func:`decode_strict` if needed)."""
    try:
        return decode_strict(msg)
    except CodecError:
        return None


def _check_thruster(i: int) -> int:
    if not isinstance(i, int) or isinstance(i, bool) or not 1 <= i <= N_THRUSTERS:
        raise CodecError(f"thruster number must be 1..{N_THRUSTERS}, got {i!r}")
    return i


def thruster_command_name(i: int) -> str:
    """Name of the command frame of thruster ``i`` (1..8): ``THRUSTER_CMD_i``."""
    return f"THRUSTER_CMD_{_check_thruster(i)}"


def thruster_status_name(i: int) -> str:
    """Name of the status frame of thruster ``i`` (1..8): ``THRUSTER_STATUS_i``."""
    return f"THRUSTER_STATUS_{_check_thruster(i)}"


_THRUSTER_OF = {f"THRUSTER_CMD_{i}": i for i in range(1, N_THRUSTERS + 1)} | {
    f"THRUSTER_STATUS_{i}": i for i in range(1, N_THRUSTERS + 1)
}


def thruster_of(name: str) -> int | None:
    """Thruster number (1..8) of a ``THRUSTER_CMD_i`` or ``THRUSTER_STATUS_i`` name, else None."""
    return _THRUSTER_OF.get(name)


def encode_thruster_command(
    i: int, setpoint: float, arm: bool, counter: int, *, timestamp: float = 0.0
) -> can.Message:
    """The command frame for thruster ``i`` (1..8): setpoint in N, arm flag, rolling counter."""
    return encode(
        thruster_command_name(i),
        timestamp=timestamp,
        Setpoint=setpoint,
        Arm=1 if arm else 0,
        Counter=counter,
    )
