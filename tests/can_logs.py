"""Helpers for tests that compare candump logs: read them, decode them with ``python -m cantools
decode``, and match two nodes' views of one bus frame for frame.

Two logs of one bus never agree on the global order: a node logs what it receives when it reads
it, and what it sends when it sends it, while another node is already sending its next frame. Each
id has one sender, though, so each id's sequence of frames is the same in every view; a node that
joined late (or left early) sees a contiguous part of it. :func:`match_per_id` checks exactly that.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from odin_fc.protocol.can import DBC_PATH


@dataclass(frozen=True)
class LogFrame:
    """One line of a candump ``-L`` log."""

    time: float
    ident: int
    data: str  # hex, upper case ("R" for a remote frame)
    direction: str  # "T", "R" or "" (candump itself writes none)
    decoded: str = ""  # cantools' text, when decoded


def read_log(path: Path, *, skip_ids: Iterable[int] = ()) -> list[LogFrame]:
    """The frames of a candump ``-L`` log (ours or candump's), ``skip_ids`` left out."""
    skip = set(skip_ids)
    frames = []
    for line in path.read_text(encoding="ascii", errors="replace").splitlines():
        parts = line.split()
        if len(parts) < 3 or "#" not in parts[2]:
            continue
        ident, _, data = parts[2].partition("#")
        if int(ident, 16) in skip:
            continue
        frames.append(LogFrame(float(parts[0].strip("()")), int(ident, 16), data.upper(),
                               parts[3] if len(parts) > 3 else ""))
    return frames


def cantools_decode(path: Path, home: Path, *, skip_ids: Iterable[int] = ()) -> list[LogFrame]:
    """``python -m cantools decode --single-line odin.dbc < path``: every frame with its decoded text.

    ``home`` is a temporary HOME (the cantools CLI imports matplotlib, which writes there)."""
    env = dict(os.environ, HOME=str(home), MPLBACKEND="Agg")
    with open(path, "rb") as stdin:
        out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                             stdin=stdin, capture_output=True, text=True, env=env, check=True,
                             timeout=1800).stdout
    skip = set(skip_ids)
    frames = []
    for line in out.splitlines():
        raw, sep, text = line.partition(" :: ")
        parts = raw.split()
        if not sep or len(parts) < 3:
            continue
        ident, _, data = parts[2].partition("#")
        if int(ident, 16) in skip:
            continue
        frames.append(LogFrame(float(parts[0].strip("()")), int(ident, 16), data.upper(),
                               parts[3] if len(parts) > 3 else "", text.strip()))
    return frames


@dataclass
class Match:
    """How one node's log lines up with the whole bus's, id by id."""

    matched: int = 0  # frames of the node's log found, in order, in the bus log
    missing: dict[int, int] = field(default_factory=dict)  # id -> bus frames the node did not log
    extra: dict[int, int] = field(default_factory=dict)  # id -> node frames the bus log lacks
    problems: list[str] = field(default_factory=list)  # what does not line up (empty: all good)


def match_per_id(bus: Sequence[LogFrame], node: Sequence[LogFrame], *, key: str = "data",
                 max_missing: int = 0, max_extra: int = 0) -> Match:
    """Compare ``node``'s log with ``bus`` (candump's, or another node's), per id.

    Every id's frames must line up as one contiguous overlap, equal frame by frame in ``key``
    ("data", or "decoded" to compare cantools' text); outside it only the ends may differ: at most
    ``max_missing`` bus frames the node did not log (before it joined, after it left) and at most
    ``max_extra`` node frames the bus log lacks (another node's log ends before this node's last
    frames; candump's, taken throughout, lacks none).
    """
    by_id_bus: dict[int, list[LogFrame]] = defaultdict(list)
    by_id_node: dict[int, list[LogFrame]] = defaultdict(list)
    for f in bus:
        by_id_bus[f.ident].append(f)
    for f in node:
        by_id_node[f.ident].append(f)
    result = Match()
    for ident in sorted(set(by_id_bus) | set(by_id_node)):
        theirs = [getattr(f, key) for f in by_id_bus.get(ident, [])]
        ours = [getattr(f, key) for f in by_id_node.get(ident, [])]
        sent = [getattr(f, key) for f in by_id_node.get(ident, []) if f.direction == "T"]
        if sent and len(sent) < len(ours):
            # Two senders on one id (the node and another, e.g. a flood): the node logs its own
            # frames when it sends them and the other's when it reads them, so the two interleave
            # differently. Its own must appear on the bus in order; the rest of the bus's frames
            # of that id are what it received, in bus order.
            theirs, unsent = _without_subsequence(theirs, sent)
            ours = [getattr(f, key) for f in by_id_node[ident] if f.direction != "T"]
            if unsent:
                result.extra[ident] = unsent
                if unsent > max_extra:
                    result.problems.append(f"0x{ident:X}: {unsent} of the node's own frames not on the bus")
            result.matched += len(sent) - unsent
        if not ours or not theirs:
            result.problems.append(f"0x{ident:X}: {len(theirs)} frames in the bus log, {len(ours)} in "
                                   "the node's")
            continue
        overlap = _overlap(theirs, ours)
        if overlap is None:
            first = next((k for k, (a, b) in enumerate(zip(theirs, ours, strict=False)) if a != b), 0)
            result.problems.append(f"0x{ident:X}: the node's {len(ours)} frames and the bus's "
                                   f"{len(theirs)} do not line up (first difference at #{first}: "
                                   f"{theirs[first]!r} vs {ours[first]!r})")
            continue
        result.matched += overlap
        missing, extra = len(theirs) - overlap, len(ours) - overlap
        if missing:
            result.missing[ident] = missing
        if extra:
            result.extra[ident] = extra
        if missing > max_missing or extra > max_extra:
            result.problems.append(f"0x{ident:X}: {missing} bus frames not in the node's log, {extra} "
                                   f"node frames not in the bus log (allowed {max_missing}, {max_extra})")
    return result


def _without_subsequence(seq: Sequence[str], sub: Sequence[str]) -> tuple[list[str], int]:
    """``seq`` with ``sub``'s items removed where they occur in order (greedy), and how many of
    ``sub`` were not found."""
    rest, k = [], 0
    for v in seq:
        if k < len(sub) and v == sub[k]:
            k += 1
        else:
            rest.append(v)
    return rest, len(sub) - k


def _overlap(theirs: Sequence[str], ours: Sequence[str]) -> int | None:
    """The longest alignment of the two sequences in which they agree wherever both have a frame:
    its overlap length, or None when no alignment agrees (beyond a single frame)."""
    best: int | None = None
    # ours[i] is theirs[i + shift]; shifts where one sequence's first frame meets the other's
    shifts = {j for j, v in enumerate(theirs) if v == ours[0]}
    shifts |= {-i for i, v in enumerate(ours) if v == theirs[0]}
    for shift in shifts:
        lo, hi = max(0, -shift), min(len(ours), len(theirs) - shift)
        if hi - lo < 1:
            continue
        if all(ours[i] == theirs[i + shift] for i in range(lo, hi)) and (best is None or hi - lo > best):
            best = hi - lo
    return best if best is not None and (best > 1 or min(len(ours), len(theirs)) == 1) else None


def log2asc(path: Path, channel: str = "can0") -> str:
    """can-utils' ``log2asc -I path channel``: the Vector ASC text."""
    return subprocess.run(["log2asc", "-I", str(path), channel], capture_output=True, text=True,
                          check=True, timeout=600).stdout
