"""Crash-safe JSON-lines journals (campaigns, sweeps): append one record a line, read back what is sound.

Appending fsyncs each line, and first ends a line that a killed run left cut short (otherwise the
next record would be glued to it and lost with it). Reading takes every line on its own: a line that
is not UTF-8, not JSON, or not a record ``parse`` accepts is skipped and reported with its number,
and every other line is kept. A journal is a file users copy, edit and truncate, so nothing in it
is trusted.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class SkippedLine:
    """A journal line that was not used, and why."""

    number: int  # 1-based line number
    reason: str

    def __str__(self) -> str:
        return f"line {self.number}: {self.reason}"


def parse_line(raw: bytes) -> Any:
    """One line's JSON document; ValueError (naming the problem) if it is not UTF-8 JSON."""
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"not UTF-8 text (byte {exc.start})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON ({exc.msg} at column {exc.colno})") from exc


def read_records(path: Path, parse: Callable[[Any], T], first: int = 1
                 ) -> tuple[list[tuple[int, T]], list[SkippedLine]]:
    """(line number, record) for every sound line from line ``first`` on, and the lines skipped.

    ``parse`` turns a JSON document into a record; any ValueError, KeyError, TypeError or
    AttributeError it raises (a field missing, of the wrong type, or the document not an object)
    skips the line. Blank lines are ignored.
    """
    records: list[tuple[int, T]] = []
    skipped: list[SkippedLine] = []
    for number, raw in enumerate(path.read_bytes().split(b"\n"), start=1):
        if number < first or not raw.strip():
            continue
        try:
            records.append((number, parse(parse_line(raw))))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            kind = type(exc).__name__
            reason = str(exc) if isinstance(exc, ValueError) else f"not a record ({kind}: {exc})"
            skipped.append(SkippedLine(number, reason[:120]))
    return records, skipped


def append_record(path: Path, doc: Any, **dumps: Any) -> None:
    """Append ``doc`` as one line and fsync it: after this returns, a crash cannot lose it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    line = json.dumps(doc, **dumps) + "\n"
    with path.open("ab") as fh:
        if fh.tell() > 0 and not _ends_with_newline(path):
            fh.write(b"\n")  # the previous run died mid-line: start a fresh one
        fh.write(line.encode("utf-8"))
        fh.flush()
        os.fsync(fh.fileno())


def describe_skipped(skipped: list[SkippedLine], what: str, limit: int = 3) -> str:
    """One sentence for the user: how many lines were skipped, the first few, and the consequence."""
    shown = "; ".join(str(s) for s in skipped[:limit]) + ("; ..." if len(skipped) > limit else "")
    return f"{len(skipped)} unreadable journal line(s) skipped ({shown}); {what}"


def _ends_with_newline(path: Path) -> bool:
    with path.open("rb") as fh:
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) == b"\n"
