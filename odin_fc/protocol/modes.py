"""The flight controller's modes, as every protocol shows them.

The value is the MAVLink HEARTBEAT ``custom_mode`` and the ``Mode`` signal of the CAN frame
``FC_STATUS``: a protocol definition, so the ground station and the simulator may use it too.

Numbers follow ArduSub's ``custom_mode`` where the meaning matches, so MAVProxy and QGroundControl,
which name a submarine's custom modes by ArduSub's table, show a fitting name (docs/mavlink.md):
DISARMED as MANUAL (ArduSub's disarmed default), ARMED as STABILIZE, DIVE as GUIDED (to a depth),
SETTLE as ALT_HOLD, PLAYBACK as AUTO, PLAN_END_HOLD as POSHOLD, SURFACE as SURFACE. ABORT,
FAULT_HOLD and LINK_HOLD have no ArduSub counterpart and take numbers ArduSub does not use.
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    """Executor modes; the value is the MAVLink custom_mode shown in HEARTBEAT."""

    DISARMED = 19  # ArduSub MANUAL
    ARMED = 0  # ArduSub STABILIZE
    DIVE = 4  # ArduSub GUIDED
    SETTLE = 2  # ArduSub ALT_HOLD
    PLAYBACK = 3  # ArduSub AUTO
    PLAN_END_HOLD = 16  # ArduSub POSHOLD
    SURFACE = 9  # ArduSub SURFACE
    ABORT = 30  # thrusters off, rising by buoyancy (no ArduSub mode)
    FAULT_HOLD = 31  # holding after a thruster failure, waiting for a new plan (no ArduSub mode)
    LINK_HOLD = 32  # link-loss failsafe (FS_GCS_ENABLE 1): holding depth and attitude (no ArduSub mode)


#: ArduSub's name for each mode that has one (what MAVProxy and QGroundControl display).
ARDUSUB_NAMES = {
    Mode.DISARMED: "MANUAL", Mode.ARMED: "STABILIZE", Mode.DIVE: "GUIDED", Mode.SETTLE: "ALT_HOLD",
    Mode.PLAYBACK: "AUTO", Mode.PLAN_END_HOLD: "POSHOLD", Mode.SURFACE: "SURFACE",
}
