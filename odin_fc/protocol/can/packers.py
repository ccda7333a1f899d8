"""Per-message pack/unpack functions generated from the loaded DBC (the fast path of ``codec``).

cantools' ``Message.encode``/``decode`` are general (multiplexing, containers, big-endian, choices)
and cost 5-13 µs a frame; the SITL loop handles about twenty frames per 20 ms tick. For a message
whose signals are all little-endian integers with a bounded range, this module writes one small
Python function per direction from cantools' own ``Signal`` objects (start bit, length, signedness,
and the scale/offset of the signal's cantools conversion) and compiles it once, at import:

- ``pack(v0, v1, ...) -> bytes`` clamps each value to the signal's DBC range (NaN raises
  :class:`~odin_fc.protocol.can.codec.CodecError`), wraps rolling counters, converts to the raw
  integer with the very expression of cantools' conversion, and ORs ``raw & mask`` into place;
- ``unpack(data) -> dict`` extracts each raw field (two's complement for signed ones) and scales it
  with cantools' ``raw * scale + offset`` (the raw int itself for an identity conversion).

Nothing here is a second definition of a frame: positions, widths and scales all come from the
database cantools parsed, and ``tests/test_can_packers.py`` checks the output bit for bit against
cantools over random, edge and out-of-range values. Messages the generator cannot express return
None and are handled by cantools itself. The generated source is kept (``Packers.source``) for
anyone who wants to read what runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message as DbcMessage
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)


@dataclass(frozen=True)
class Packers:
    """The generated functions of one message."""

    pack: Callable[..., bytes]  # one positional value per signal, DBC order
    unpack: Callable[[bytes | bytearray], dict[str, Any]]  # exactly `length` bytes
    source: str


def _raw_range(sig: Any) -> tuple[int, int]:
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _literal(value: float) -> str:
    # repr() of an int or a finite float reads back as exactly the same number.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(value)
    return repr(value)


def _to_raw_lines(conv: Any, v: str, r: str, wrap: int) -> list[str] | None:
    """Lines setting ``r = conv.numeric_scaled_to_raw(v)``, with the same operations in the same order."""
    # Exact class checks: a subclass might convert differently.
    if type(conv) is IdentityConversion and not conv.is_float:
        return [f"    {r} = {v}"] if wrap else [f"    {r} = round({v})"]  # wrapped: already an int
    if type(conv) is LinearConversion and not conv.is_float:
        return [f"    {r} = round(({v} - {_literal(conv.offset)}) / {_literal(conv.scale)})"]
    if type(conv) is LinearIntegerConversion:
        # cantools divides exactly when it can: divmod first, true division otherwise.
        off, scale = _literal(conv.offset), _literal(conv.scale)
        return [f"    _q, _r = divmod({v} - {off}, {scale})",
                f"    {r} = round(_q if _r == 0 else ({v} - {off}) / {scale})"]
    return None


def build_packers(
    dbc: DbcMessage,
    fields: tuple[tuple[str, float, float, int], ...],
    error: type[Exception],
) -> Packers | None:
    """Generate the pack/unpack functions of ``dbc``, or None if its layout is not supported.

    ``fields`` are (name, min, max, wrap) per signal in DBC order: the clamping range, or the
    modulus of a rolling counter (wrap > 0). ``error`` is raised for a NaN value.
    """
    sigs = list(dbc.signals)
    if dbc.is_multiplexed() or dbc.is_container or not sigs or len(sigs) != len(fields):
        return None
    length = int(dbc.length)
    args = ", ".join(f"v{i}" for i in range(len(sigs)))
    pack_lines = [f"def pack({args}):"]
    parts: list[str] = []
    unpack_lines = ["def unpack(data):", "    x = int.from_bytes(data, 'little')"]
    keys: list[str] = []
    try:
        for i, (sig, (name, lo, hi, wrap)) in enumerate(zip(sigs, fields, strict=True)):
            if sig.name != name or sig.byte_order != "little_endian" or sig.is_float or sig.is_multiplexer:
                return None
            conv = sig.conversion
            if type(conv) is NamedSignalConversion:
                # A VAL_ table (names for values): the codec works with the numbers (cantools'
                # decode_choices=False), which this conversion delegates to its numeric one.
                conv = conv._conversion
            v = f"v{i}"
            to_raw = _to_raw_lines(conv, v, f"r{i}", wrap)
            if to_raw is None:
                return None
            # ``raw & mask`` equals what cantools packs only if every value the clamping lets through
            # has a raw value that fits the signal; the conversion is monotone, so the two ends of
            # the clamped range decide it.
            ends = (0, wrap - 1) if wrap else (lo, hi)
            rmin, rmax = _raw_range(sig)
            if not all(math.isfinite(e) and rmin <= conv.numeric_scaled_to_raw(e) <= rmax for e in ends):
                return None
            label = repr(f"{dbc.name}.{name}")
            if wrap:
                pack_lines.append(f"    {v} = int({v}) % {wrap}")
            else:
                pack_lines.append(f"    if not ({_literal(lo)} <= {v} <= {_literal(hi)}):")
                pack_lines.append(f"        {v} = _clamp({v}, {_literal(lo)}, {_literal(hi)}, {label})")
            pack_lines.extend(to_raw)
            mask = (1 << sig.length) - 1
            shift = int(sig.start)
            parts.append(f"((r{i} & {mask:#x}) << {shift})" if shift else f"(r{i} & {mask:#x})")
            raw = f"((x >> {shift}) & {mask:#x})" if shift else f"(x & {mask:#x})"
            if sig.is_signed:
                half = 1 << (sig.length - 1)
                raw = f"(({raw} ^ {half:#x}) - {half:#x})"  # two's complement sign extension
            if type(conv) is IdentityConversion:
                value = raw
            else:
                value = f"{raw} * {_literal(conv.scale)} + {_literal(conv.offset)}"
            keys.append(f"{name!r}: {value}")
    except ValueError:  # a non-finite or non-numeric scale/offset/limit
        return None
    pack_lines.append(f"    return ({' | '.join(parts)}).to_bytes({length}, 'little')")
    unpack_lines.append("    return {" + ", ".join(keys) + "}")
    source = "\n".join(pack_lines) + "\n\n\n" + "\n".join(unpack_lines) + "\n"

    def _clamp(value: Any, lo: float, hi: float, label: str) -> Any:
        if value != value:  # NaN
            raise error(f"{label}: value is NaN")
        return lo if value < lo else hi

    # Only what the generated code calls; the source is built above from the DBC's numbers alone.
    builtins = {"round": round, "int": int, "divmod": divmod}
    namespace: dict[str, Any] = {"_clamp": _clamp, "__builtins__": builtins}
    exec(compile(source, f"<odin.dbc {dbc.name}>", "exec"), namespace)
    return Packers(pack=namespace["pack"], unpack=namespace["unpack"], source=source)
