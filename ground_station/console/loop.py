"""The console's loop: commands from stdin (a terminal or a pipe), telemetry in between.

Lines are read in a thread, so the main thread keeps reading telemetry and heartbeating whether or
not the operator types. On a terminal there is a prompt with line editing (readline, if Python has
it); from a pipe the commands run one after the other and the console ends at end of input, which
is how scripts and tests drive it.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
from typing import TextIO

from ground_station.console.session import ConsoleSession

PROMPT = "odin> "


def _reader(stream: TextIO, lines: queue.Queue[str | None], interactive: bool) -> None:
    try:
        while True:
            if interactive:
                try:
                    line = input(PROMPT)
                except EOFError:
                    break
            else:
                line = stream.readline()
                if not line:
                    break
            lines.put(line)
    finally:
        lines.put(None)


def run(session: ConsoleSession, stream: TextIO | None = None) -> int:
    """Serve commands until quit or end of input; 0, or 1 if any command failed."""
    stream = stream or sys.stdin
    interactive = stream.isatty()
    if interactive:
        with contextlib.suppress(ImportError):
            import readline  # noqa: F401  (line editing and history for input())
    lines: queue.Queue[str | None] = queue.Queue()
    threading.Thread(target=_reader, args=(stream, lines, interactive), name="console-input",
                     daemon=True).start()
    try:
        while True:
            try:
                line = lines.get_nowait()
            except queue.Empty:
                session.pump(0.1)
                continue
            if line is None:
                break
            if not interactive and line.strip():
                session.say(f"> {line.strip()}")
            if not session.execute(line):
                break
    except KeyboardInterrupt:
        session.say("interrupted")
    finally:
        session.close()
    return 1 if session.failures else 0
