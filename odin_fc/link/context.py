"""What the link's protocol handlers share: the sender, the dialect, telemetry and the link clock.

The link is split as ArduPilot's GCS_MAVLink splits it: one handler per protocol (commands,
parameters, mission protocol, signing), each with the messages it answers (:data:`Handler`) and a
``tick()`` run once per poll. :class:`odin_fc.link.mavlink_link.MavlinkLink` owns the socket,
dispatches the messages and calls the ticks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from odin_fc.link.telemetry import LinkCounters, TelemetryStreamer
from odin_fc.messages import OperatorCommand

#: A message handler: (message, the poll's list of new operator commands to append to).
Handler = Callable[[Any, list[OperatorCommand]], None]


@dataclass
class LinkContext:
    """The link's shared state, handed to every protocol handler."""

    mav: Any  # the dialect's MAVLink sender (pymavlink)
    d: Any  # the dialect module (constants)
    telemetry: TelemetryStreamer  # statustext, latest telemetry, stream rates, plan status
    counters: LinkCounters
    clock: Callable[[], float]  # the link clock (vehicle clock by default)
    vehicle_time: Callable[[], float]  # the ``now`` of the current poll

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (shorthand for the handlers)."""
        self.telemetry.statustext(severity, text)


def text_field(value: Any) -> str:
    """A MAVLink char[] field as str (pymavlink gives str, or bytes for undecodable content)."""
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")
