"""A candump-format (``candump -L``) log of the CAN bus, readable by ``python -m cantools decode``.

Each line is ``(seconds) channel ID#DATA T|R``, the format of python-can's ``CanutilsLogWriter``
(what ``can.Logger('x.log')`` returns) and of ``candump -L``; T is a frame this node sent, R one it
received (can-utils' ``log2asc`` writes them as Tx/Rx). The seconds are ``epoch + time``: in SITL
the run's start (UNIX time) plus the vehicle clock, so the stamps are real dates (``log2asc`` writes
one header, not one per frame of the first second as it does for stamps near 0) and a log of a
deterministic run started with the same epoch is itself deterministic. Read it back with::

    python -m cantools decode odin_fc/protocol/can/odin.dbc < can.log
    log2asc -I can.log can0 > can.asc
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import TextIO

import can


class CandumpLogger:
    """Write frames to a candump ``-L`` log; stamps each with ``epoch`` + the time you give (vehicle clock).

    The line format is exactly python-can's ``CanutilsLogWriter`` (``can.Logger('x.log')``), written
    here directly because the SITL loop logs every frame: no message copy, one formatted string.
    """

    def __init__(self, path: str | Path, channel: str = "can0", epoch: float = 0.0) -> None:
        self.path = Path(path)
        self.epoch = epoch  # added to every stamp: UNIX time of the clock's zero
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.channel = channel
        self._file: TextIO | None = open(self.path, "w", encoding="ascii", buffering=1 << 16)  # noqa: SIM115
        self.frames = 0

    def log(self, msg: can.Message, time: float, *, received: bool) -> None:
        """Log ``msg`` at ``epoch + time`` seconds; ``received`` marks it R (else T: sent by this node)."""
        if self._file is None:
            raise ValueError(f"candump log {self.path} is closed")
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        body = "R" if msg.is_remote_frame else msg.data.hex().upper()
        direction = "R" if received else "T"
        self._file.write(f"({self.epoch + time:f}) {self.channel} {ident}#{body} {direction}\n")
        self.frames += 1

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> CandumpLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
