"""The flight controller's modes, as every protocol shows them.

The value is the MAVLink HEARTBEAT ``custom_mode`` and the ``Mode`` signal of the CAN frame
``FC_STATUS``: a protocol definition, so the ground station and the simulator may use it too.
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    """Executor modes; the value is the MAVLink custom_mode shown in HEARTBEAT."""

    DISARMED = 0
    ARMED = 1
    DIVE = 2
    SETTLE = 3
    PLAYBACK = 4
    PLAN_END_HOLD = 5
    SURFACE = 6
    ABORT = 7
    FAULT_HOLD = 8
    LINK_HOLD = 9  # link-loss failsafe (FS_GCS_ENABLE 1): holding depth and attitude
