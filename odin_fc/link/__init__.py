"""MAVLink vehicle side: heartbeat, telemetry, commands, parameters, plan upload/download, plan store.

``MavlinkLink`` implements :class:`odin_fc.ground_link.GroundLink`, ``PlanStore`` implements
:class:`odin_fc.ground_link.PlanSource`. docs/mavlink.md describes the protocol.
"""

from odin_fc.link.mavlink_link import DEFAULT_ENDPOINT, LinkConfig, MavlinkLink
from odin_fc.link.plan_store import PlanStore
from odin_fc.link.telemetry import LinkCounters

__all__ = ["DEFAULT_ENDPOINT", "LinkConfig", "LinkCounters", "MavlinkLink", "PlanStore"]
