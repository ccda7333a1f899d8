"""The small interface between the flight controller and its ground link (MAVLink on ODIN).

The application loop (odin_fc/app.py) owns one object implementing :class:`GroundLink`. Once per
control tick it calls :meth:`GroundLink.poll` to collect operator commands and
:meth:`GroundLink.publish` to hand over the latest telemetry. The link decides what to stream and
when; it never reaches into the stages. Plans arrive through the link into a :class:`PlanSource`,
and tunables through a :class:`ParameterSource`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from odin_fc.messages import (
    CommandResult,
    ExecutorStatus,
    OperatorCommand,
    SensorSample,
    SensorStatus,
    StateEstimate,
    ThrustCommand,
    ThrusterFault,
    ThrusterStatus,
    VehicleEvent,
)
from odin_fc.model.params import FloatArray
from odin_fc.plan import Plan


@dataclass(frozen=True)
class VehicleTelemetry:
    """Everything the link may report, as of one control tick."""

    time: float
    status: ExecutorStatus
    estimate: StateEstimate | None
    sensors: SensorSample | None
    command: ThrustCommand | None
    thrusters: tuple[ThrusterStatus | None, ...]  # 8, None where no status frame arrived yet
    consumed_charge: float  # A·s since arming, from ESC currents (the paper's criterion)
    current: float  # A, total of the eight ESCs now
    unusable_thrusters: tuple[int, ...] = ()
    events: tuple[VehicleEvent, ...] = field(default=())  # new since the previous tick
    # Earth-frame estimate where the mission's first playback started: the origin of the plan frame
    # that ODOMETRY reports in (None before playback). Added for the fault recovery (replanning).
    plan_origin: FloatArray | None = None
    # Per sensor channel (messages.SENSOR_NAMES): refused by the sensor checks or the estimator's
    # innovation gate recently, or silent (no accepted reading for SENSOR_TIMEOUT_S): the one source
    # of the SYS_STATUS sensor health bits (a channel not listed is not healthy).
    sensor_health: tuple[SensorStatus, ...] = ()
    water_temperature: float | None = None  # °C, from the depth sensor's frame
    # The identification of every latched thruster fault (ODIN_THRUSTER_FAULT at 1 Hz while armed)...
    thruster_faults: tuple[ThrusterFault, ...] = ()
    # ... and the news of this tick, sent at once: new, re-identified, cleared (kind HEALTHY).
    fault_reports: tuple[ThrusterFault, ...] = ()
    # CAN frames refused or not understood so far (unknown id, bad DLC, foreign, refused SITL_SYNC,
    # stale or implausible ESC status, ...): SYS_STATUS errors_comm adds them to the link's errors.
    can_errors: int = 0


class PlanSource(Protocol):
    """Where the executor finds the plan to fly (kept by the link's plan store)."""

    def current(self) -> Plan | None:
        """The stored, validated plan, or None."""
        ...


class ParameterSource(Protocol):
    """Named float tunables (MAVLink PARAM_* names, at most 16 characters)."""

    def names(self) -> list[str]:
        """All parameter names, in a fixed order (that order is the MAVLink param_index)."""
        ...

    def get(self, name: str) -> float:
        """Current value of a parameter; KeyError if unknown."""
        ...

    def set(self, name: str, value: float) -> float:
        """Set a parameter (clamped or rejected per its definition); returns the value now in force."""
        ...


class GroundLink(Protocol):
    """One ground link; MAVLink is the implementation, tests may use a fake."""

    def poll(self, now: float) -> list[OperatorCommand]:
        """Read what arrived since the last call; return the operator commands for the executor."""
        ...

    def reply(self, command: OperatorCommand, result: CommandResult) -> None:
        """Answer a command returned by :meth:`poll` (COMMAND_ACK on MAVLink)."""
        ...

    def publish(self, telemetry: VehicleTelemetry) -> None:
        """Hand over the latest telemetry; the link streams it at its own rates."""
        ...

    def ground_silence(self) -> float | None:
        """Seconds since a ground station was last heard (inf: never), or None when the link cannot
        tell (a scripted link): then the executor's link-loss failsafe does not run."""
        ...

    def close(self) -> None:
        """Release sockets and files."""
        ...
