"""The flight controller's own status on CAN (``FC_STATUS``), as a DroneCAN NodeStatus.

Sent at every change of mode, arming or unusable set, and at least once a second, so any node
on the bus (a logger, lights, a payload; in SITL the simulator, which times faults relative to
mission events with it) knows what the vehicle is doing without a MAVLink link.
"""

from __future__ import annotations

from collections.abc import Iterable

import can

from odin_fc.protocol.can.codec import message_codec
from odin_fc.protocol.modes import Mode

#: The frame is repeated after this long (s, vehicle clock) without a change.
REPEAT_PERIOD = 1.0


class NodeStatusPublisher:
    """Builds the ``FC_STATUS`` frames to send this tick (none, or one)."""

    def __init__(self) -> None:
        self._codec = message_codec("FC_STATUS")
        if self._codec.signal_names != ("Mode", "Armed", "UnusableMask", "Counter"):  # positional below
            raise RuntimeError(f"FC_STATUS signals in the DBC are {self._codec.signal_names}")
        self._last: tuple[int, int, int] | None = None
        self._last_sent = 0.0
        self._counter = 0

    def frames(self, now: float, mode: Mode, armed: bool, unusable: Iterable[int]) -> list[can.Message]:
        """The frame due at vehicle time ``now``: on any change, else every REPEAT_PERIOD."""
        mask = 0
        for thruster in unusable:
            mask |= 1 << (int(thruster) - 1)
        content = (int(mode), int(bool(armed)), mask & 0xFF)
        if content == self._last and now - self._last_sent < REPEAT_PERIOD - 1e-6:
            return []
        self._last, self._last_sent = content, now
        self._counter = (self._counter + 1) & 0xFF
        return [self._codec.encode(*content, self._counter, timestamp=now)]
