"""Telemetry logs (.tlog) in the usual forms: messages as text or JSON, fields plotted against time.

Read with pymavlink's own log reader (``mavutil``) and our dialect, so what ``mavlogdump.py
--dialect odin`` shows is what this shows; it needs no PYTHONPATH set up. The plot replaces
``mavgraph.py``, which pymavlink 2.4.50 breaks on matplotlib >= 3.9 (it calls ``plot_date``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from odin_fc.protocol.mavlink import mavlink_connection

#: ``TYPE.field`` or ``TYPE.field[i]`` (an element of an array field, e.g. ESC_INFO.temperature[2]).
_FIELD = re.compile(r"^(?P<type>[A-Z0-9_]+)\.(?P<field>[a-z0-9_]+)(?:\[(?P<index>\d+)\])?$")


class LogError(ValueError):
    """The log or the field asked for does not exist; the message says which."""


def tlog_path(run: str | Path) -> Path:
    """The .tlog of ``run``: a run folder (its telemetry.tlog, or its only .tlog) or a .tlog file."""
    path = Path(run)
    if path.is_dir():
        if (path / "telemetry.tlog").is_file():
            return path / "telemetry.tlog"
        found = sorted(path.glob("*.tlog"))
        if len(found) == 1:
            return found[0]
        raise LogError(f"{path}: no telemetry.tlog" + (f" (several .tlog: {', '.join(f.name for f in found)})"
                                                       if found else ""))
    if not path.is_file():
        raise LogError(f"{path}: no such run folder or .tlog file")
    return path


def _open_log(path: Path) -> Any:
    """pymavlink's reader of ``path``: its indexed (mmap) reader as mavlogdump uses it, or, when that
    one fails on a corrupt or truncated log (it raises from its index), the sequential reader with
    robust parsing, which skips what does not parse and keeps the rest."""
    try:
        return mavlink_connection(str(path))
    except Exception:
        from pymavlink import mavutil  # the dialect is registered by mavlink_connection above

        return mavutil.mavlogfile(str(path), robust_parsing=True)


def messages(run: str | Path, types: Sequence[str] = ()) -> Iterator[Any]:
    """Every valid message of the log (only ``types``, if given), each with its ``_timestamp``.

    A corrupt or truncated log gives the messages that still parse (pymavlink skips the rest as
    BAD_DATA); :class:`LogError` if its reader fails all the same."""
    path = tlog_path(run)
    conn = _open_log(path)
    wanted = {t.upper() for t in types}
    count = 0
    try:
        while True:
            try:
                msg = conn.recv_match(type=sorted(wanted) if wanted else None, blocking=False)
            except Exception as exc:
                raise LogError(f"{path}: unreadable after {count} messages ({exc!r})") from exc
            if msg is None:
                return
            if msg.get_type() != "BAD_DATA":
                count += 1
                yield msg
    finally:
        conn.close()


def _plain(value: Any) -> Any:
    if isinstance(value, bytearray):  # a uint8_t[] field: its numbers
        return list(value)
    if isinstance(value, bytes):
        return value.decode("ascii", errors="replace").rstrip("\x00")
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def describe(msg: Any, form: str = "text") -> str:
    """One message as a line: ``text`` as mavlogdump prints it, or ``json`` (one object)."""
    stamp = float(getattr(msg, "_timestamp", 0.0))
    if form == "json":
        fields = {name: _plain(getattr(msg, name)) for name in msg.get_fieldnames()}
        return json.dumps({"meta": {"type": msg.get_type(), "timestamp": stamp,
                                    "srcSystem": msg.get_srcSystem(), "srcComponent": msg.get_srcComponent()},
                           "data": fields})
    return f"{_when(stamp)}: {msg}"


def _when(stamp: float) -> str:
    """The UTC date of a log stamp; the bare number when no date has it (a corrupt stamp)."""
    try:
        return datetime.fromtimestamp(stamp, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
    except (ValueError, OverflowError, OSError):
        return f"{stamp:.3f}"


@dataclass(frozen=True)
class Series:
    """One field over time."""

    name: str
    time: list[float]  # s since the log's first message
    value: list[float]


def series(run: str | Path, fields: Sequence[str]) -> list[Series]:
    """The values of each ``TYPE.field[i]`` against time (s since the first message of the log)."""
    specs = []
    for text in fields:
        match = _FIELD.match(text.strip())
        if match is None:
            raise LogError(f"field {text!r}: expected TYPE.field or TYPE.field[i], e.g. ATTITUDE.roll")
        index = match.group("index")
        specs.append((text.strip(), match.group("type"), match.group("field"),
                      None if index is None else int(index)))
    out = {name: Series(name, [], []) for name, *_ in specs}
    first: float | None = None
    known: set[str] = set()
    for msg in messages(run):
        stamp = float(msg._timestamp)
        first = stamp if first is None else first
        kind = msg.get_type()
        for name, want, field, index in specs:
            if kind != want:
                continue
            known.add(name)
            if field not in msg.get_fieldnames():
                raise LogError(f"{want} has no field {field!r} (fields: {', '.join(msg.get_fieldnames())})")
            value = _number(name, getattr(msg, field), index)
            out[name].time.append(stamp - first)
            out[name].value.append(value)
    missing = [name for name, *_ in specs if name not in known]
    if missing:
        raise LogError(f"no {', '.join(missing)} in {tlog_path(run)}")
    return list(out.values())


def _number(name: str, value: Any, index: int | None) -> float:
    """The plotted number of one field value; LogError when it is text, or not the array asked for."""
    if index is not None:
        if isinstance(value, str | bytes) or not hasattr(value, "__getitem__"):
            raise LogError(f"{name}: the field is not an array (drop the [{index}])")
        if not 0 <= index < len(value):
            raise LogError(f"{name}: index {index} outside the field's {len(value)} elements")
        value = value[index]
    if isinstance(value, str | bytes):
        raise LogError(f"{name}: not a number (a text field cannot be plotted)")
    if hasattr(value, "__len__"):
        raise LogError(f"{name}: not a number (an array field: pick an element, e.g. {name}[0])")
    return float(value)


def plot(run: str | Path, fields: Sequence[str], out: Path, title: str | None = None) -> Path:
    """A PNG of ``fields`` against time (one axis, shared), written to ``out``."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    data = series(run, fields)
    fig = Figure(figsize=(9, 4.5), layout="constrained")
    ax = fig.add_subplot()
    for s in data:
        ax.plot(s.time, s.value, label=s.name, linewidth=1.0)
    ax.set_xlabel("time since the log's first message [s]")
    ax.set_title(title or str(tlog_path(run)))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
