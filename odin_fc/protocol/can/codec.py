"""Encode and decode ODIN CAN frames, from the one database ``odin.dbc`` (loaded with cantools).

The DBC, parsed by cantools, is the only definition of the frames. The SITL loop encodes and
decodes about twenty frames per 20 ms tick, and cantools' general-purpose ``Message.encode`` /
``decode`` cost 5-13 µs a frame, so when the database is loaded :mod:`.packers` generates one pack
and one unpack function per message from cantools' own ``Signal`` objects (bit position, width,
signedness, and the scale and offset of the signal's cantools conversion, applied with cantools'
own arithmetic). ``tests/test_can_packers.py`` checks them bit for bit against cantools'
``encode``/``decode`` over many random and edge values. A message whose layout the generator
cannot express (big-endian, float or multiplexed signals, unbounded ranges) is encoded and decoded
by cantools itself.

What this module adds to cantools:

- values are clamped to the signal's DBC range before encoding (cantools raises ``EncodeError``
  for out-of-range values; with ``strict=False`` it would silently wrap bits instead), and
  rolling counters (``Counter``, ``Tick``) wrap modulo their width;
- every :class:`can.Message` is built with ``is_extended_id=False`` (python-can defaults to
  extended ids, ODIN uses standard 11-bit ids);
- frames are a :class:`can.Message` subclass with a cheap ``deepcopy`` (python-can's ``virtual``
  bus deep-copies every frame for every receiver; the generic copy of the data bytearray was most
  of its per-frame cost);
- look-ups by name and id are cached dicts, and :func:`message_codec` gives a per-message object
  whose :meth:`MessageCodec.encode` takes the values positionally (no keyword dict per frame).

Thrusters are numbered 1..8 here, as on the wire (``THRUSTER_CMD_1`` is thruster 1).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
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
from odin_fc.protocol.can.packers import build_packers

#: The CAN database file, inside the installed package.
DBC_PATH = Path(str(resources.files("odin_fc.protocol.can").joinpath("odin.dbc")))

THRUSTER_CMD_BASE_ID = 0x100  # THRUSTER_CMD_i has id 0x100 + i
SITL_SYNC_ID = 0x7F0
FC_SYNC_ID = 0x7F1
FC_STATUS_ID = 0x500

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


class _Frame(can.Message):
    """A :class:`can.Message` whose deep copy costs ~3 µs instead of ~14 µs.

    python-can's ``Message.__deepcopy__`` deep-copies the data ``bytearray`` through the generic
    ``copy`` machinery; the ``virtual`` bus deep-copies every frame for every receiver. The copy
    here is the same (a new frame with every attribute and its own copy of the data).
    """

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> _Frame:
        new = _Frame.__new__(_Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        channel = self.channel
        immutable = channel is None or isinstance(channel, (str, int))
        new.channel = channel if immutable else _deepcopy(channel, memo)
        new.dlc = self.dlc
        new.data = bytearray(self.data)
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new


def _deepcopy(value: Any, memo: dict[int, Any] | None) -> Any:
    from copy import deepcopy

    return deepcopy(value, memo)


def _new_frame(arbitration_id: int, data: bytes, timestamp: float) -> _Frame:
    """``can.Message(arbitration_id=..., data=data, is_extended_id=False, timestamp=...)``, without
    the keyword-argument constructor (half its cost); every attribute gets python-can's default."""
    msg = _Frame.__new__(_Frame)
    msg.timestamp = timestamp
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = False
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = None
    msg.dlc = len(data)
    msg.data = bytearray(data)
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    return msg


class MessageCodec:
    """Encoder and decoder of one DBC message (get it with :func:`message_codec`).

    ``encode`` takes the signal values positionally, in DBC order (:attr:`signal_names`), clamps
    and wraps them like :func:`encode` and returns the frame; ``unpack`` turns data bytes of the
    right length into the signal dict :func:`decode` returns.
    """

    def __init__(self, dbc: DbcMessage) -> None:
        self.dbc = dbc
        self.name: str = dbc.name
        self.frame_id: int = int(dbc.frame_id)
        self.length: int = int(dbc.length)
        self.signal_names: tuple[str, ...] = tuple(s.name for s in dbc.signals)
        self.names = frozenset(self.signal_names)
        self.fields: tuple[tuple[str, float, float, int], ...] = tuple(_limits(s) for s in dbc.signals)
        packers = build_packers(dbc, self.fields, CodecError)
        #: True when frames are packed by functions generated from the DBC, False when by cantools.
        self.fast = packers is not None
        self._pack: Callable[..., bytes] = packers.pack if packers else self._pack_cantools
        self._unpack: Callable[[bytes | bytearray], dict[str, Any]] = (
            packers.unpack if packers else self._unpack_cantools)
        self.source = packers.source if packers else ""

    # -- encode --------------------------------------------------------------------------------
    def encode(self, *values: Any, timestamp: float = 0.0) -> can.Message:
        """The frame for ``values`` (one per signal, in :attr:`signal_names` order), clamped and
        with counters wrapped like :func:`encode`; raises :class:`CodecError` naming the signal."""
        try:
            data = self._pack(*values)
        except CodecError:
            raise
        except (TypeError, ValueError):
            self._raise_bad_values(values)
        return _new_frame(self.frame_id, data, timestamp)

    def pack(self, values: Sequence[Any]) -> bytes:
        """Data bytes for ``values`` (one per signal, DBC order): clamped, counters wrapped."""
        try:
            return self._pack(*values)
        except CodecError:
            raise
        except (TypeError, ValueError):
            self._raise_bad_values(values)

    def _raise_bad_values(self, values: Sequence[Any]) -> NoReturn:
        # A wrong count is a TypeError of the generated function: say which one it is.
        if len(values) != len(self.fields):
            raise CodecError(
                f"{self.name}: {len(values)} value(s) given, expected {len(self.fields)} "
                f"(signals are {list(self.signal_names)})"
            ) from None
        bad = {k: v for k, v in zip(self.signal_names, values, strict=True) if not _is_number(v)}
        raise CodecError(f"{self.name}: signal value(s) not numbers: {bad}") from None

    def _pack_cantools(self, *values: Any) -> bytes:
        if len(values) != len(self.fields):
            raise TypeError("wrong number of values")
        clamped: dict[str, Any] = {}
        for (key, lo, hi, wrap), value in zip(self.fields, values, strict=True):
            if wrap:
                clamped[key] = int(value) % wrap
            elif lo <= value <= hi:
                clamped[key] = value
            elif value != value:  # NaN
                raise CodecError(f"{self.name}.{key}: value is NaN")
            else:
                clamped[key] = lo if value < lo else hi
        # strict=False: the range check is done by the clamping, and it is 3x faster.
        return bytes(self.dbc.encode(clamped, scaling=True, padding=False, strict=False))

    # -- decode --------------------------------------------------------------------------------
    def unpack(self, data: bytes | bytearray) -> dict[str, Any]:
        """Physical signal values of ``data`` (exactly :attr:`length` bytes, not checked here)."""
        return self._unpack(data)

    def _unpack_cantools(self, data: bytes | bytearray) -> dict[str, Any]:
        values = self.dbc.decode(bytes(data), decode_choices=False, scaling=True)
        return dict(values)  # type: ignore[arg-type]  # a single frame decodes to a mapping


def _limits(sig: Any) -> tuple[str, float, float, int]:
    """(name, min, max, wrap): the clamping range, or the modulus of a rolling counter (wrap > 0)."""
    if sig.name in _WRAPPING_SIGNALS:
        return sig.name, 0.0, float(2**sig.length - 1), 2**sig.length
    lo = float(sig.minimum) if sig.minimum is not None else -math.inf
    hi = float(sig.maximum) if sig.maximum is not None else math.inf
    return sig.name, lo, hi, 0


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The ODIN CAN database (parsed once, cached)."""
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    if not isinstance(db, Database):  # pragma: no cover - the file is a DBC, not a DID/KCD
        raise CodecError(f"{DBC_PATH} is not a CAN database")
    return db


@lru_cache(maxsize=1)
def _specs() -> tuple[dict[str, MessageCodec], dict[int, MessageCodec]]:
    by_name: dict[str, MessageCodec] = {}
    by_id: dict[int, MessageCodec] = {}
    for msg in load_database().messages:
        spec = MessageCodec(msg)
        by_name[msg.name] = spec
        by_id[msg.frame_id] = spec
    return by_name, by_id


def message_names() -> tuple[str, ...]:
    """Names of every message in the database."""
    return tuple(_specs()[0])


def signal_names(name: str) -> tuple[str, ...]:
    """Signal names of message ``name``, in DBC order."""
    return _spec(name).signal_names


def frame_id(name: str) -> int:
    """The 11-bit CAN id of message ``name``."""
    return _spec(name).frame_id


def message_codec(name: str) -> MessageCodec:
    """The codec of message ``name`` (cached): for loops that send the same frame many times."""
    return _spec(name)


def _spec(name: str) -> MessageCodec:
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
    if len(signals) != len(spec.fields):
        _raise_signal_mismatch(name, spec, signals)
    try:
        values = [signals[key] for key in spec.signal_names]
    except KeyError:
        _raise_signal_mismatch(name, spec, signals)
    return spec.encode(*values, timestamp=timestamp)


def _is_number(value: Any) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def _raise_signal_mismatch(name: str, spec: MessageCodec, signals: Mapping[str, Any]) -> NoReturn:
    missing = sorted(spec.names - signals.keys())
    extra = sorted(signals.keys() - spec.names)
    parts = []
    if missing:
        parts.append(f"missing signal(s) {missing}")
    if extra:
        parts.append(f"unknown signal(s) {extra}")
    raise CodecError(f"{name}: {'; '.join(parts)} (signals are {list(spec.signal_names)})")


def is_known_id(arbitration_id: int) -> bool:
    """True when ``arbitration_id`` is the id of a message in the database."""
    return arbitration_id in _specs()[1]


def decode_strict(msg: can.Message) -> tuple[str, dict[str, Any]] | None:
    """Decode a frame into (message name, physical signal values); None for ids not in the database.

    Raises :class:`CodecError` for a known id with the wrong length, an extended id or a remote frame.
    """
    spec = _specs()[1].get(msg.arbitration_id)
    if spec is None:
        return None
    if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        raise CodecError(
            f"frame 0x{msg.arbitration_id:X} ({spec.name}): expected a standard-id data frame"
        )
    data = msg.data
    if len(data) != spec.length:
        raise CodecError(
            f"frame 0x{msg.arbitration_id:X} ({spec.name}): {len(data)} data bytes, expected {spec.length}"
        )
    return spec.name, spec.unpack(data)


def decode(msg: can.Message) -> tuple[str, dict[str, Any]] | None:
    """Like :func:`decode_strict` but returns None for malformed frames too (a receiver never crashes
    on a bad frame; count them with :func:`decode_strict` if needed)."""
    # decode_strict's checks without its exceptions: this runs for every received frame.
    spec = _specs()[1].get(msg.arbitration_id)
    if spec is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
        return None
    data = msg.data
    if len(data) != spec.length:
        return None
    return spec.name, spec._unpack(data)  # (not the unpack method: one call less per frame)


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
    spec = _spec(thruster_command_name(i))
    arm_value = 1 if arm else 0
    if spec.signal_names == _CMD_SIGNALS:  # positional: no keyword dict per frame
        return spec.encode(setpoint, arm_value, counter, timestamp=timestamp)
    return encode(spec.name, timestamp=timestamp, Setpoint=setpoint, Arm=arm_value, Counter=counter)


_CMD_SIGNALS = ("Setpoint", "Arm", "Counter")
