"""Commands (COMMAND_LONG → COMMAND_ACK) and parameters (PARAM_*) from the ground.

Command mapping (docs/mavlink.md): arm/disarm = MAV_CMD_COMPONENT_ARM_DISARM, start =
MAV_CMD_MISSION_START, abort = MAV_CMD_DO_FLIGHTTERMINATION (param1 = 1), resume =
MAV_CMD_DO_PAUSE_CONTINUE (param1 = 1), fault = MAV_CMD_INJECT_FAILURE (sent to the simulator's
fault endpoint in SITL).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ground_station.link.connection import GroundConnection, LinkError
from odin_fc.protocol.modes import Mode

#: FAILURE_TYPE_* by the names the CLI accepts.
FAILURE_TYPES = {
    "ok": 0, "off": 1, "stuck": 2, "garbage": 3, "wrong": 4, "slow": 5, "delayed": 6, "intermittent": 7,
}
FAILURE_UNIT_SYSTEM_MOTOR = 101


@dataclass(frozen=True)
class CommandOutcome:
    """A COMMAND_ACK, decoded."""

    command: int
    result: int
    result_name: str
    reason: str  # the vehicle's STATUSTEXT explaining a denial, if any

    @property
    def accepted(self) -> bool:
        """True for MAV_RESULT_ACCEPTED."""
        return self.result == 0


def command_long(
    gc: GroundConnection,
    command: int,
    params: tuple[float, ...] = (),
    *,
    timeout: float = 1.5,
    attempts: int = 3,
) -> CommandOutcome:
    """Send COMMAND_LONG (retransmitted with ``confirmation`` + 1) until its COMMAND_ACK arrives."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    began = gc.clock.stamp()
    for confirmation in range(max(attempts, 1)):
        gc.mav.command_long_send(gc.target_system, gc.target_component, command, confirmation, *p)
        ack = gc.wait("COMMAND_ACK", timeout, lambda m: m.command == command)
        if ack is not None:
            # The vehicle sends a denial's STATUSTEXT just before the ack.
            reason = gc.last_text(began) if ack.result != 0 else ""
            entry = gc.d.enums["MAV_RESULT"].get(int(ack.result))
            return CommandOutcome(command, int(ack.result), entry.name if entry else str(ack.result), reason)
    name = gc.d.enums["MAV_CMD"][command].name if command in gc.d.enums["MAV_CMD"] else str(command)
    raise LinkError(f"no COMMAND_ACK for {name} after {attempts} attempts")


def arm(gc: GroundConnection, armed: bool = True) -> CommandOutcome:
    """Arm (or disarm) the vehicle."""
    return command_long(gc, gc.d.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if armed else 0.0,))


def start_mission(gc: GroundConnection) -> CommandOutcome:
    """Dive, settle, then play the stored plan."""
    return command_long(gc, gc.d.MAV_CMD_MISSION_START, (0.0, 0.0))


def abort(gc: GroundConnection) -> CommandOutcome:
    """Thrusters to zero from any state; the vehicle surfaces by buoyancy."""
    return command_long(gc, gc.d.MAV_CMD_DO_FLIGHTTERMINATION, (1.0,))


def surface(gc: GroundConnection) -> CommandOutcome:
    """Give the mission up: the vehicle's closed-loop ascent (SURFACE, custom mode 9 as ArduSub's),
    asked the way pymavlink's ``set_mode`` (MAVProxy's ``mode``) asks."""
    return command_long(gc, gc.d.MAV_CMD_DO_SET_MODE,
                        (float(gc.d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(Mode.SURFACE)))


def resume(gc: GroundConnection) -> CommandOutcome:
    """Resume playback after a replan upload in FAULT_HOLD."""
    return command_long(gc, gc.d.MAV_CMD_DO_PAUSE_CONTINUE, (1.0,))


def inject_failure(gc: GroundConnection, thruster: int, failure: str) -> CommandOutcome:
    """MAV_CMD_INJECT_FAILURE for thruster 1..8 (``failure`` is a key of :data:`FAILURE_TYPES`)."""
    if not 1 <= thruster <= 8:
        raise ValueError(f"thruster: {thruster} is not a thruster number 1..8")
    if failure not in FAILURE_TYPES:
        raise ValueError(f"failure type: '{failure}' is not one of {', '.join(FAILURE_TYPES)}")
    return command_long(gc, gc.d.MAV_CMD_INJECT_FAILURE,
                        (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPES[failure], thruster))


# --- parameters ----------------------------------------------------------------------------------


def _name(msg: Any) -> str:
    value = msg.param_id
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")


def param_list(gc: GroundConnection, timeout: float = 10.0) -> dict[str, float]:
    """All parameters, in the vehicle's index order (missing ones re-requested by index)."""
    gc.mav.param_request_list_send(gc.target_system, gc.target_component)
    values: dict[int, tuple[str, float]] = {}
    total: int | None = None
    deadline = gc.clock.now() + timeout
    last_progress = gc.clock.now()
    while total is None or len(values) < total:
        if gc.clock.now() > deadline:
            raise LinkError(f"parameter list incomplete: {len(values)}/{total if total is not None else '?'}")
        msg = gc.wait("PARAM_VALUE", 0.1)
        if msg is not None:
            total = int(msg.param_count)
            if 0 <= msg.param_index < total and msg.param_index not in values:
                values[int(msg.param_index)] = (_name(msg), float(msg.param_value))
                last_progress = gc.clock.now()
            continue
        if total == 0:
            break
        if gc.clock.now() - last_progress > 0.5:
            if total is None:
                gc.mav.param_request_list_send(gc.target_system, gc.target_component)
            else:
                for index in range(total):
                    if index not in values:
                        gc.mav.param_request_read_send(gc.target_system, gc.target_component, b"", index)
            last_progress = gc.clock.now()
    return {name: value for _, (name, value) in sorted(values.items())}


def param_get(gc: GroundConnection, name: str, attempts: int = 3) -> float:
    """One parameter's value."""
    for _ in range(attempts):
        gc.mav.param_request_read_send(gc.target_system, gc.target_component, name.encode("ascii"), -1)
        msg = gc.wait("PARAM_VALUE", 1.0, lambda m: _name(m) == name)
        if msg is not None:
            return float(msg.param_value)
    raise LinkError(f"parameter {name}: no answer (unknown name?)")


def param_set(gc: GroundConnection, name: str, value: float, attempts: int = 3) -> float:
    """Set a parameter; return the value the vehicle now uses (it may refuse: compare)."""
    if len(name) > 16:
        raise ValueError(f"parameter name '{name}': longer than 16 characters")
    for _ in range(attempts):
        gc.mav.param_set_send(gc.target_system, gc.target_component, name.encode("ascii"), float(value),
                              gc.d.MAV_PARAM_TYPE_REAL32)
        msg = gc.wait("PARAM_VALUE", 1.0, lambda m: _name(m) == name)
        if msg is not None:
            return float(msg.param_value)
    raise LinkError(f"parameter {name}: no answer to PARAM_SET (unknown name?)")
