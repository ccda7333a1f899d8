"""The flight controller's tunables: named float parameters with defaults, bounds and descriptions.

This is the store behind MAVLink PARAM_* (it implements :class:`odin_fc.ground_link.ParameterSource`).
Names are at most 16 characters (the MAVLink param_id field). Values outside a parameter's bounds
are rejected with a message naming the parameter, never silently changed; integer-valued
parameters (modes, masks) are rounded. Stages read their values each tick through
:meth:`Parameters.get`, so a change applies at the next tick.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from odin_fc.model.params import default_params
from odin_fc.util.files import atomic_write_text

MAX_NAME_LENGTH = 16


class ParameterValueError(ValueError):
    """A parameter value is not a number or is outside its bounds; the message names the parameter."""


class UnknownParameterError(KeyError, ParameterValueError):
    """No parameter has this name (a KeyError, as ParameterSource.get promises, and a ValueError)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else "unknown parameter"


@dataclass(frozen=True)
class ParamDef:
    """Definition of one tunable."""

    name: str
    default: float
    minimum: float
    maximum: float
    description: str
    integer: bool = False  # modes, masks: stored as whole numbers

    def check(self, value: float) -> float:
        """The value to store for ``value``, or :class:`ParameterValueError` naming the parameter."""
        try:
            v = float(value)
        except (TypeError, ValueError) as exc:
            raise ParameterValueError(f"{self.name}: {value!r} is not a number") from exc
        if not math.isfinite(v):
            raise ParameterValueError(f"{self.name}: {value!r} is not finite")
        if self.integer:
            v = float(round(v))
        if not self.minimum <= v <= self.maximum:
            raise ParameterValueError(
                f"{self.name}: {v:g} is outside its bounds [{self.minimum:g}, {self.maximum:g}]"
            )
        return v


def _p(name: str, default: float, lo: float, hi: float, text: str, integer: bool = False) -> ParamDef:
    return ParamDef(name, float(default), float(lo), float(hi), text, integer)


#: Every tunable, in MAVLink param_index order. Gains are tuned for the SITL of the Table I model at
#: 50 Hz (docs/flight-controller.md explains the choices).
DEFINITIONS: tuple[ParamDef, ...] = (
    # mission
    _p("DIVE_DEPTH", 1.5, 0.2, 5.0, "Depth (m, positive down) of the closed-loop dive before playback"),
    _p("SETTLE_TOL_Z", 0.05, 0.005, 1.0, "Settle: allowed depth error (m)"),
    _p("SETTLE_TOL_ANG", 2.0, 0.1, 30.0, "Settle: allowed roll/pitch/yaw error (deg)"),
    _p("SETTLE_TOL_VEL", 0.05, 0.005, 1.0, "Settle: allowed linear speed (m/s) and angular rate (rad/s)"),
    _p("SETTLE_HOLD_S", 5.0, 0.0, 600.0, "Settle: time (s) all tolerances must hold before playback"),
    _p("DIVE_TIMEOUT_S", 180.0, 5.0, 3600.0, "Abort the mission if dive+settle take longer (s)"),
    _p("PLAN_END_ACTION", 0, 0, 1, "At plan end: 0 hold depth and attitude, 1 surface", integer=True),
    _p("SURFACE_DEPTH", 0.15, 0.0, 2.0, "Surface mode: depth (m) at which the vehicle disarms"),
    _p("THR_UNUSABLE", 0, 0, 255, "Bitmask of thrusters the allocator must not use (bit0 = thruster 1)",
       integer=True),
    # depth controller (earth z, force in N)
    _p("DEPTH_KP", 80.0, 0.0, 1000.0, "Depth PID proportional gain (N/m)"),
    _p("DEPTH_KI", 4.0, 0.0, 500.0, "Depth PID integral gain (N/(m s))"),
    _p("DEPTH_KD", 220.0, 0.0, 2000.0, "Depth PID derivative gain on depth rate (N/(m/s))"),
    _p("DEPTH_P_MAX", 45.0, 1.0, 200.0, "Limit of the depth P term (N): sets the dive speed"),
    _p("DEPTH_I_MAX", 10.0, 0.0, 100.0, "Limit of the depth integral term (N)"),
    _p("DEPTH_I_ZONE", 0.1, 0.0, 5.0, "Depth error (m) below which the integrator runs"),
    # attitude controllers (torque in N m)
    _p("ROLL_KP", 20.0, 0.0, 500.0, "Roll PID proportional gain (N m/rad)"),
    _p("ROLL_KI", 2.0, 0.0, 200.0, "Roll PID integral gain (N m/(rad s))"),
    _p("ROLL_KD", 10.0, 0.0, 200.0, "Roll PID derivative gain on roll rate (N m/(rad/s))"),
    _p("PITCH_KP", 20.0, 0.0, 500.0, "Pitch PID proportional gain (N m/rad)"),
    _p("PITCH_KI", 2.0, 0.0, 200.0, "Pitch PID integral gain (N m/(rad s))"),
    _p("PITCH_KD", 10.0, 0.0, 200.0, "Pitch PID derivative gain on pitch rate (N m/(rad/s))"),
    _p("YAW_KP", 15.0, 0.0, 500.0, "Yaw PID proportional gain (N m/rad)"),
    _p("YAW_KI", 1.0, 0.0, 200.0, "Yaw PID integral gain (N m/(rad s))"),
    _p("YAW_KD", 10.0, 0.0, 200.0, "Yaw PID derivative gain on yaw rate (N m/(rad/s))"),
    _p("ATT_I_MAX", 2.0, 0.0, 20.0, "Limit of each attitude integral term (N m)"),
    _p("ATT_TORQUE_MAX", 6.0, 0.1, 50.0, "Limit of each attitude P term (N m)"),
    _p("VEL_XY_KD", 60.0, 0.0, 1000.0, "Horizontal velocity damping (N/(m/s)), on the dead-reckoned speed"),
    # estimator (extended Kalman filter)
    _p("EKF_Q_POS", 1e-6, 0.0, 1.0, "Process noise density of x, y, z (m²/s)"),
    _p("EKF_Q_ANG", 1e-6, 0.0, 1.0, "Process noise density of roll, pitch, yaw (rad²/s)"),
    _p("EKF_Q_VEL", 1e-4, 0.0, 1.0, "Process noise density of u, v, w: model error ((m/s)²/s)"),
    _p("EKF_Q_RATE", 1e-3, 0.0, 1.0, "Process noise density of p, q, r: model error ((rad/s)²/s)"),
    _p("EKF_R_DEPTH", 0.01, 1e-5, 10.0, "Depth sensor noise, 1 sigma (m)"),
    _p("EKF_R_ATT", 0.005, 1e-5, 1.0, "Attitude reference noise, 1 sigma (rad)"),
    _p("EKF_R_GYRO", 0.005, 1e-5, 1.0, "Gyro noise, 1 sigma (rad/s)"),
    _p("EKF_R_ACCEL", 0.05, 1e-4, 10.0, "Accelerometer noise, 1 sigma (m/s²)"),
    _p("EKF_USE_ACCEL", 1, 0, 1, "Fuse the accelerometer (1) or not (0)", integer=True),
    _p("SENSOR_TIMEOUT_S", 0.5, 0.05, 10.0, "No estimate when depth or attitude are silent this long (s)"),
    # estimator: innovation gate and filter sanity (docs/flight-controller.md, "Sensor checks")
    _p("EKF_GATE_CHI1", 25.0, 1.0, 1e4, "Innovation gate, 1-dof readings (depth): chi-square limit of d^2"),
    _p("EKF_GATE_CHI3", 31.8, 1.0, 1e4, "Innovation gate, 3-dof readings (attitude, gyro, accel): d^2 limit"),
    _p("EKF_GATE_RST_S", 2.0, 0.1, 60.0, "Depth or attitude refused by the gate this long (s): filter reset"),
    _p("EKF_MAX_VEL", 3.0, 0.1, 100.0, "A speed estimate above this (m/s, any body axis) is absurd: reset"),
    # sensor checks (odin_fc/sensors): a reading outside these is dropped, counted and reported
    _p("SNS_DEPTH_MIN", -0.5, -10.0, 0.0, "Least plausible depth (m; negative: out of the water, weather)"),
    _p("SNS_DEPTH_MAX", 50.0, 0.5, 11000.0, "Greatest plausible depth (m): the vehicle's depth rating"),
    _p("SNS_DEPTH_RATE", 2.0, 0.01, 100.0, "Greatest plausible depth rate (m/s) between two readings"),
    _p("SNS_WTEMP_MIN", -5.0, -50.0, 50.0, "Least plausible water temperature at the depth sensor (C)"),
    _p("SNS_WTEMP_MAX", 45.0, -50.0, 150.0, "Greatest plausible water temperature at the depth sensor (C)"),
    _p("SNS_ATT_RATE", 3.0, 0.01, 100.0, "Greatest plausible change of roll/pitch/yaw readings (rad/s)"),
    _p("SNS_GYRO_MAX", 3.0, 0.01, 100.0, "Greatest plausible body rate reading (rad/s, each axis)"),
    _p("SNS_GYRO_RATE", 20.0, 0.01, 1e4, "Greatest plausible change of body rate readings (rad/s^2)"),
    _p("SNS_ACC_MAX", 20.0, 1.0, 1e3, "Greatest plausible specific force reading (m/s^2, each axis)"),
    _p("SNS_ACC_RATE", 50.0, 0.1, 1e5, "Greatest plausible change of specific force readings (m/s^3)"),
    _p("SNS_NOISE_K", 6.0, 0.0, 100.0, "Rate checks also allow this many EKF_R_* sigmas of reading noise"),
    _p("SNS_UNHEALTHY_S", 1.0, 0.0, 60.0, "A sensor with a reading refused this recently (s) is unhealthy"),
    # thruster watchdog
    _p("ESC_TIMEOUT_S", 0.5, 0.05, 10.0, "A thruster with no status frame for this long (s) is faulty"),
    _p("FAULT_DETECT", 1, 0, 1, "Hold position and mark a thruster unusable when its ESC reports a fault",
       integer=True),
    _p("ESC_CHK_MARGIN", 2.0, 0.0, 30.0,
       "ESC status with thrust beyond Table II bounds +- this (N) is dropped"),
    # thruster health (odin_fc/health): detection thresholds
    _p("HLTH_GRACE_S", 1.0, 0.0, 30.0, "After arming, time (s) the ESCs get to answer before any check"),
    _p("HLTH_SILENT_S", 0.15, 0.05, 10.0, "A thruster whose ESC sent no status for this long (s) has failed"),
    _p("HLTH_FLAG_N", 3, 1, 100, "Consecutive status frames with an ESC hardware fault bit before a failure",
       integer=True),
    _p("HLTH_MIS_N", 3, 1, 100, "Consecutive status frames with thrust or current off the command",
       integer=True),
    _p("HLTH_THR_ABS", 0.4, 0.01, 20.0, "Thrust check: allowed |reported - expected| (N), absolute part"),
    _p("HLTH_THR_REL", 0.15, 0.0, 2.0, "Thrust check: allowed error, fraction of the expected thrust"),
    _p("HLTH_CUR_ABS", 0.3, 0.01, 20.0, "Current check: allowed |current - Amps(expected)| (A), absolute"),
    _p("HLTH_CUR_REL", 0.15, 0.0, 2.0, "Current check: allowed error, fraction of the expected current"),
    _p("HLTH_TAU", default_params().esc_time_constant, 0.001, 5.0,
       "ESC lag model: time constant (s) from setpoint to thrust (default: vehicle.json's)"),
    _p("HLTH_STUCK_N", 8, 1, 100, "Stuck check: status frames in a row with a flat output", integer=True),
    _p("HLTH_STUCK_EPS", 0.01, 0.0, 5.0, "Stuck check: reported thrust moves less than this (N) a frame"),
    _p("HLTH_STUCK_DLT", 0.025, 0.001, 30.0, "Stuck check: ...while the expected moves this (N) a frame"),
    _p("HLTH_FOREIGN_N", 10, 1, 1000, "Command frames for one thruster from another node within 1 s "
       "before the thruster counts as failed (not under our command)", integer=True),
    # failsafes of the recovery (docs/fault-recovery.md)
    _p("FS_ACTION", 1, 0, 1, "Failsafe when no replan comes in FAULT_HOLD: 0 hold, 1 surface",
       integer=True),
    _p("FS_GCS_ENABLE", 2, 0, 2, "Link-loss failsafe in every armed mode (after FS_LINK_S): 0 continue "
       "(warn only), 1 hold depth and attitude, 2 surface", integer=True),
    _p("FS_REPLAN_S", 120.0, 1.0, 3600.0, "Failsafe: FAULT_HOLD this long (s, vehicle) without a resume"),
    _p("FS_LINK_S", 10.0, 1.0, 600.0, "Link-loss failsafe: no GCS heartbeat for this long (s, link clock)"),
    _p("FS_CTRL_MARGIN", 0.1, 0.0, 50.0, "Controllability: least force (N) left in each direction (sec 2.5)"),
    _p("FS_IDENT_S", 0.5, 0.0, 10.0, "Cannot-hold verdict on a stuck or dead reading (new, or under a "
       "steady command): hold this long (s) first, for its new command to tell it from weak"),
    _p("FS_PASSIVE_MIN_N", 1.5, 0.0, 50.0, "Uncontrollable failsafe: thrusters off only if that rises with "
       "this net force (N); less, the survivors' best ascent when it rises more"),
    _p("PHAN_DETECT", 1, 0, 1, "Model-based (phantom thrust) detection: 1 on, 0 off", integer=True),
    _p("PHAN_WINDOW_S", 1.0, 0.2, 10.0, "Phantom detection: sliding window of the wrench fit (s)"),
    _p("PHAN_GLR", 15.0, 1.0, 1e6, "Phantom detection: likelihood ratio of the best thruster to raise it"),
    _p("PHAN_CONFIRM_S", 0.3, 0.0, 10.0, "Phantom detection: time (s) the same thruster stays over PHAN_GLR"),
    _p("PHAN_MIN_N", 0.3, 0.0, 10.0, "Phantom detection: least fitted thrust error (N) to raise it"),
    _p("PHAN_HOLDOFF_S", 2.0, 0.0, 30.0, "Phantom detection: s without samples after a fault model changed"),
    _p("PHAN_REISO_S", 10.0, 1.0, 600.0,
       "Phantom re-isolation: least time (s) of samples before moving the fault to a same-torque thruster"),
    _p("PHAN_REISO_MAX", 2, 0, 10, "Phantom re-isolation: most moves of the fault an arming", integer=True),
    _p("PHAN_AMBIG", 1, 0, 1, "Phantom: torque twins it cannot tell apart stay one ambiguous fault, "
       "weighted by likelihood, until one wins by PHAN_GLR: 1 on, 0 off (commit to the best)", integer=True),
    _p("PHAN_MAX", 3, 1, 8, "Phantom detection: most thrusters latched at once (each found on what the "
       "ones before leave unexplained)", integer=True),
    _p("PHAN_ID_MEMORY_S", 30.0, 2.0, 600.0, "Phantom gain/bias fit after the latch: forgetting time (s)"),
    _p("PHAN_GAIN_SIG", 0.1, 0.001, 10.0,
       "Phantom gain/bias fit: prior 1-sigma of the gain around its last value"),
    _p("PHAN_RECKON", 1, 0, 1, "Phantom: redo the dead reckoning of x, y when its model changes: 1 on, 0 off",
       integer=True),
    _p("PHAN_TWIN_FORCE", 1, 0, 1, "Phantom: weigh torque twins also by the accelerometer, each against "
       "the velocity its own model implies, and fit vertical twins together as both phantoms: 1 on, 0 off",
       integer=True),
    _p("PHAN_MIN_DEPTH", 0.3, 0.0, 100.0, "Phantom detection: only deeper than this (m; the surface floors)"),
    _p("PLAN_REFINE_NS", 1.0, 0.0, 100.0,
       "Playback goes on after a fault refinement if the rest asks at most this (N s) beyond the bounds"),
    _p("PLAN_END_TOL_Z", 0.1, 0.005, 10.0, "Plan end: depth error (m, own estimate) that raises a warning"),
    _p("PLAN_END_TOL_ANG", 10.0, 0.1, 180.0, "Plan end: roll/pitch/yaw error (deg, own estimate) that warns"),
)


#: Parameters that change the thruster geometry or the failsafes: refused over the link while
#: armed (THR_UNUSABLE during playback would silently zero a thruster of the open-loop plan).
LOCKED_WHEN_ARMED_PREFIXES = ("FS_",)
LOCKED_WHEN_ARMED_NAMES = frozenset({"THR_UNUSABLE", "FAULT_DETECT"})


def locked_when_armed(name: str) -> bool:
    """True for parameters that must not change while the vehicle is armed."""
    return name in LOCKED_WHEN_ARMED_NAMES or name.startswith(LOCKED_WHEN_ARMED_PREFIXES)


class Parameters:
    """The tunables store (:class:`odin_fc.ground_link.ParameterSource`), optionally backed by a file.

    With a ``path``, values that differ from the defaults are loaded from that JSON file at start
    and every accepted :meth:`set` rewrites it atomically, so tuning survives a restart.
    """

    def __init__(self, path: str | Path | None = None, definitions: Iterable[ParamDef] = DEFINITIONS) -> None:
        self._defs = {d.name: d for d in definitions}
        for d in self._defs.values():
            if len(d.name) > MAX_NAME_LENGTH:
                raise ValueError(f"parameter name '{d.name}' is longer than {MAX_NAME_LENGTH} characters")
            d.check(d.default)
        self._order = list(self._defs)
        self._values = {d.name: d.default for d in self._defs.values()}
        self._listeners: list[Callable[[str, float], None]] = []
        self.path = Path(path) if path is not None else None
        if self.path is not None and self.path.exists():
            self._load(self.path)

    # --- ParameterSource --------------------------------------------------------------------

    def names(self) -> list[str]:
        """All parameter names in a fixed order (the MAVLink param_index)."""
        return list(self._order)

    def get(self, name: str) -> float:
        """Current value; KeyError naming the parameter if unknown."""
        try:
            return self._values[name]
        except KeyError:
            raise UnknownParameterError(f"unknown parameter '{name}'") from None

    def set(self, name: str, value: float) -> float:
        """Set a parameter; :class:`ParameterValueError` when out of bounds. Returns the value in force."""
        d = self.definition(name)
        v = d.check(value)
        self._values[name] = v
        if self.path is not None:
            self.save(self.path)
        for listener in self._listeners:
            listener(name, v)
        return v

    # --- extras ---------------------------------------------------------------------------

    def definition(self, name: str) -> ParamDef:
        """The definition of ``name`` (bounds, description)."""
        try:
            return self._defs[name]
        except KeyError:
            raise UnknownParameterError(f"unknown parameter '{name}'") from None

    def subscribe(self, listener: Callable[[str, float], None]) -> None:
        """Call ``listener(name, value)`` after every accepted change."""
        self._listeners.append(listener)

    def as_dict(self) -> dict[str, float]:
        """All current values."""
        return {n: self._values[n] for n in self._order}

    def save(self, path: str | Path) -> None:
        """Write the values that differ from their defaults, atomically."""
        changed = {n: v for n, v in self.as_dict().items() if v != self._defs[n].default}
        text = json.dumps({"format": "odin-fc-params", "version": 1, "values": changed}, indent=1)
        atomic_write_text(path, text)

    def _load(self, path: Path) -> None:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:  # not readable, not UTF-8, not JSON
            raise ParameterValueError(f"{path}: cannot read the parameter file ({exc})") from exc
        values = doc.get("values") if isinstance(doc, dict) else None
        if not isinstance(doc, dict) or doc.get("format") != "odin-fc-params" or not isinstance(values, dict):
            raise ParameterValueError(f"{path}: not an odin-fc-params file")
        for name, value in values.items():
            try:
                self._values[name] = self.definition(name).check(value)
            except ParameterValueError as exc:
                raise ParameterValueError(f"{path}: {exc}") from exc

    def unusable_mask(self) -> frozenset[int]:
        """Thrusters (1..8) marked unusable by THR_UNUSABLE."""
        mask = int(self.get("THR_UNUSABLE"))
        return frozenset(i + 1 for i in range(8) if mask >> i & 1)
