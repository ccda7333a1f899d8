"""Typed messages exchanged by the flight-controller stages (like PX4 uORB topics).

The pipeline is one-way: sensors → estimator → executor → allocator → thruster driver → CAN.
Each stage reads the messages of the stage before it and publishes its own; no stage reaches
into another's internals. Messages are small frozen dataclasses with a timestamp in seconds of
the vehicle clock (simulated time in SITL).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag, StrEnum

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
    innovation: EstimatorInnovation | None = None  # what this step's measurements changed (or None)


@dataclass(frozen=True)
class EstimatorInnovation:
    """What one estimator step's measurements said against the model driven by the thrust it was given.

    Summed over a window, ``correction`` of the velocity and rate states is the change the model did
    not predict (an unexplained wrench × time / inertia), and ``accel`` is the unexplained specific
    force directly: odin_fc.health's model-based fault detection reads them.
    """

    time: float
    dt: float  # s, the prediction step before the update
    correction: FloatArray  # 12, posterior − prior state
    accel: FloatArray | None = None  # 3, m/s², measured − predicted specific force (None: not fused)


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
    # What the thrusters are expected to deliver (8, N) through the identified fault models
    # (gain·command + bias, clamped); None: the command itself (no identified fault).
    delivered: FloatArray | None = None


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
    SURFACE = 6  # closed-loop ascent, giving the mission up (ArduSub's SURFACE mode)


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


# --- Thruster fault identification (odin_fc.health -> executor, allocator, ground link) ----------


class ThrusterFaultKind(IntEnum):
    """What a faulty thruster is identified as; the values of MAVLink ODIN_THRUSTER_FAULT_KIND."""

    HEALTHY = 0
    DEAD = 1  # gain 0, bias 0
    STUCK = 2  # gain 0, bias = the measured thrust
    WEAK = 3  # gain in (0, 1), bias 0
    SILENT = 4  # no fresh status: not used, delivery unknown
    PHANTOM = 5  # status agrees with the command, the motion does not: gain, bias from the estimator
    UNKNOWN = 6  # faulty, not identified: not used


class FaultEvidence(IntFlag):
    """Which detectors saw a fault; the bits of MAVLink ODIN_FAULT_EVIDENCE."""

    NONE = 0
    ESC_FLAGS = 1
    STUCK = 2
    THRUST = 4
    CURRENT = 8
    SILENT = 16
    MODEL = 32
    FOREIGN = 64


#: Kinds whose thruster is still commanded (through its model); the others are commanded 0.
COMMANDED_KINDS = frozenset({ThrusterFaultKind.HEALTHY, ThrusterFaultKind.WEAK, ThrusterFaultKind.PHANTOM})


@dataclass(frozen=True)
class ThrusterFault:
    """The identification of one thruster (1..8): delivered = gain·command + bias in [thrust_min, thrust_max].

    ``thrust_min``/``thrust_max`` bound the thrust it can *deliver* now (dead [0, 0], stuck [s, s],
    weak gain × Table II bounds); the sigmas are 1-σ of the estimates (NaN: unknown).
    """

    time: float
    thruster: int
    kind: ThrusterFaultKind
    evidence: FaultEvidence
    gain: float
    gain_sigma: float
    bias: float
    bias_sigma: float
    thrust_min: float
    thrust_max: float
    detected_at: float
    evidence_since: float
    reason: str = ""

    @property
    def commanded(self) -> bool:
        """True when the thruster is still used through its model (weak, phantom)."""
        return self.kind in COMMANDED_KINDS and self.gain > 0.0

    @property
    def disturbance(self) -> float:
        """Thrust (N) it delivers whatever it is asked: the stuck thrust, else 0 (not known: 0)."""
        if self.kind == ThrusterFaultKind.STUCK and math.isfinite(self.bias):
            return self.bias
        return 0.0

    def delivered(self, command: float) -> float:
        """The thrust the model says ``command`` produces."""
        if not self.commanded:
            return self.disturbance
        return min(max(self.gain * command + self.bias, self.thrust_min), self.thrust_max)

    def command_for(self, delivered: float) -> float:
        """The command that makes it deliver ``delivered`` (clamped to what it can); 0 if not commanded."""
        if not self.commanded:
            return 0.0
        d = min(max(delivered, self.thrust_min), self.thrust_max)
        return (d - self.bias) / self.gain

    def same_identification(self, other: ThrusterFault | None, rel: float = 0.1, abs_n: float = 0.1) -> bool:
        """True when ``other`` says the same (kind, and gain/bias within a tenth): no re-publication."""
        if other is None or other.kind != self.kind or other.evidence != self.evidence:
            return False

        def close(a: float, b: float, tol: float) -> bool:
            return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol

        return close(self.gain, other.gain, rel) and close(self.bias, other.bias, abs_n)
