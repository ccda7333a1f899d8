"""Telemetry logs (.tlog): every MAVLink packet, both directions, as mavlogdump.py reads them.

Format: for each packet an 8-byte big-endian timestamp (µs since the Unix epoch) followed by the
packet bytes exactly as on the wire (signature included). pymavlink's ``setup_logfile`` writes
nothing on UDP connections, so the connection feeds this writer from its message hooks.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path
from typing import Any


class TlogWriter:
    """Append packets to a .tlog file; flushed after each packet so a killed run keeps its log."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("ab")
        self.count = 0

    def write(self, msg: Any, stamp: float | None = None) -> None:
        """Log one message (a pymavlink message with its packed bytes)."""
        buf = msg.get_msgbuf()
        if not buf:
            return
        usec = int((time.time() if stamp is None else stamp) * 1e6)
        self._fh.write(struct.pack(">Q", usec) + bytes(buf))
        self._fh.flush()
        self.count += 1

    def close(self) -> None:
        """Close the file."""
        self._fh.close()
