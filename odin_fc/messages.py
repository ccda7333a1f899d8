"""Typed messages exchanged by the flight-controller stages (like PX4 uORB topics).

The pipeline is one-way: sensors → estimator → executor → allocator → thruster driver → CAN.
Each stage reads the messages of the stage before it and publishes its own; no stage reaches
into another's internals. Messages are small frozen dataclasses with a timestamp in seconds of
the vehicle clock (simulated time in SITL).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, StrEnum

from odin_fc.model.params import FloatArray
from odin_fc.protocol.modes import Mode as Mode  # re-exported: the stages use it from here


class SensorFault(StrEnum):
    """Why a sensor reading was refused (odin_fc.sensors checks, odin_fc.estimator gate)."""

    NON_FINITE = "non-finite"  # NaN or infinity in a signal
    RANGE = "out-of-range"  # outside the SNS_*_MAX limits of what the vehicle can experience
    RATE = "rate"  # changed faster since the last accepted reading than physics allows
    INNOVATION = "innovation"  # inconsistent with the estimate (Mahalanobis gate of the EKF)
    SILENT = "silent"  # no accepted reading for longer than SENSOR_TIMEOUT_S


#: The four sensor channels, in the order of :attr:`SensorSample.health` (field names of SensorSample).
SENSOR_NAMES = ("depth", "attitude", "gyro", "accel")


@dataclass(frozen=True)
class SensorStatus:
    """Health of one sensor channel: healthy, or the last reason a reading was refused."""

    sensor: str  # one of SENSOR_NAMES
    healthy: bool = True
    fault: SensorFault | None = None  # the latest refusal's kind while unhealthy
    reason: str = ""  # a sentence with the value and the limit
    rejected: int = 0  # readings refused since start (all kinds)
    since: float | None = None  # vehicle time the sensor became unhealthy


@dataclass(frozen=True)
class SensorSample:
    """One set of onboard sensor readings (what the vehicle can measure, not the truth).

    Every field holds only readings that passed the sensor checks (odin_fc.sensors); ``health``
    says, per channel (SENSOR_NAMES order), whether readings are being refused and why.
    """

    time: float
    depth: float | None = None  # m, positive down, from the pressure sensor
    pressure: float | None = None  # Pa, absolute
    gyro: FloatArray | None = None  # rad/s, body (p, q, r)
    accel: FloatArray | None = None  # m/s², body specific force
    attitude: FloatArray | None = None  # rad, (roll, pitch, yaw) from the attitude reference (AHRS)
    health: tuple[SensorStatus, ...] = ()


@dataclass(frozen=True)
class ThrusterStatus:
    """Telemetry of one ESC, decoded from its CAN status frame."""

    time: float
    thruster: int  # 1..8
    thrust: float  # N, measured/estimated by the ESC
    rpm: float
    current: float  # A
    temperature: float  # °C
    fault_flags: int
    counter: int


@dataclass(frozen=True)
class StateEstimate:
    """The estimator's output: the 12-state χ and its 1-sigma uncertainty."""

    time: float
    state: FloatArray  # (x, y, z, φ, θ, ψ, u, v, w, p, q, r)
    sigma: FloatArray  # 12, standard deviations
    horizontal_dead_reckoned: bool = True  # x, y have no onboard sensor: integrated from the model
    # Sensor channels whose readings the innovation gate refused recently (SNS_UNHEALTHY_S), as
    # SensorStatus with fault INNOVATION; healthy channels are not listed.
    gated: tuple[SensorStatus, ...] = ()
    resets: int = 0  # filter resets since start (non-finite/absurd state, or a long gate lock-out)


@dataclass(frozen=True)
class WrenchRequest:
    """Closed-loop request: a body wrench (surge, sway, heave, roll, pitch, yaw) for the allocator."""

    time: float
    wrench: FloatArray  # 6


@dataclass(frozen=True)
class ThrustRequest:
    """Open-loop request: the eight thrusts straight from the plan (N, thruster 1..8 order)."""

    time: float
    thrust: FloatArray  # 8


@dataclass(frozen=True)
class ThrustCommand:
    """The allocator's output, what the thruster driver sends: 8 thrusts and the arm flag."""

    time: float
    thrust: FloatArray  # 8, N, within bounds, unusable thrusters at 0
    armed: bool
    saturated: tuple[bool, ...] = field(default=(False,) * 8)
    residual: float = 0.0  # |requested − achieved| wrench norm, when a wrench was requested


@dataclass(frozen=True)
class ExecutorStatus:
    """Mode and mission progress, for telemetry and logs."""

    time: float
    mode: Mode
    plan_id: int | None
    plan_progress: float  # seconds into playback
    reason: str = ""


# --- Operator side: what the ground link hands to the executor, and what it reports back ---------


class CommandKind(IntEnum):
    """Operator commands the executor understands (arrive over MAVLink COMMAND_LONG)."""

    ARM = 1
    DISARM = 2
    START_MISSION = 3  # dive, settle, then play the stored plan
    ABORT = 4  # thrusters to zero from any state: the vehicle surfaces by buoyancy
    RESUME_PLAYBACK = 5  # after a replan upload in FAULT_HOLD


@dataclass(frozen=True)
class OperatorCommand:
    """One operator command; ``reply`` is filled by the executor (accepted, and why not)."""

    time: float
    kind: CommandKind
    source: str = "mavlink"


@dataclass(frozen=True)
class CommandResult:
    """The executor's answer to an :class:`OperatorCommand`."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class VehicleEvent:
    """Something worth telling the operator (mode change, fault detected, plan rejected...)."""

    time: float
    severity: int  # MAV_SEVERITY: 0 emergency .. 6 info
    text: str
