"""A candump-format (``candump -L``) log of the CAN bus, readable by ``python -m cantools decode``.

Each line is ``(seconds) channel ID#DATA T|R`` (``ID##<flags>DATA`` for CAN FD, the error flag id
for error frames), the format of python-can's ``CanutilsLogWriter``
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

# SocketCAN's flags, as python-can's canutils writer uses them (linux/can.h, linux/can/error.h).
_ERROR_FRAME_ID = 0x20000000 | 0x00000080  # CAN_ERR_FLAG | CAN_ERR_BUSERROR
_CANFD_BRS, _CANFD_ESI = 0x01, 0x02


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
        stamp = f"({self.epoch + time:f}) {self.channel}"
        if msg.is_error_frame:
            # As python-can writes it: the error flag id, no direction. Written as a data frame of its
            # arbitration id, a hostile node's error frame would read back as a command nobody sent.
            self._file.write(f"{stamp} {_ERROR_FRAME_ID:08X}#{msg.data.hex().upper()}\n")
            self.frames += 1
            return
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        if msg.is_remote_frame:
            body = "R"
        elif msg.is_fd:  # candump's ID##<flags><data>: a 64-byte FD frame is not a classic frame
            flags = _CANFD_BRS if msg.bitrate_switch else 0
            flags |= _CANFD_ESI if msg.error_state_indicator else 0
            body = f"#{flags:X}{msg.data.hex().upper()}"
        else:
            body = msg.data.hex().upper()
        direction = "R" if received else "T"
        self._file.write(f"{stamp} {ident}#{body} {direction}\n")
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
