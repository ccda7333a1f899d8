"""Plausibility checks of sensor readings: finite, in range, and not changing faster than physics allows.

Every reading decoded from a sensor frame passes :meth:`Checker.check` before the estimator sees
it. A CAN frame can carry anything (a corrupt or spoofed node, a bit error the CRC missed): the
codec turns any 8 bytes into numbers inside the DBC ranges, which are far wider than what ODIN can
experience (a 43 km depth, 3.2 rad/s turns). Limits are FC parameters (``SNS_*``, defaults derived
from the vehicle model in docs/flight-controller.md); the noise allowance of the rate checks is
``SNS_NOISE_K`` times the sensor's ``EKF_R_*`` sigma, so readings are judged with the noise the
estimator assumes.

A rate check compares a reading with the last *accepted* reading of the same channel: the allowed
change grows with the time since then, so a channel that refused a true jump accepts it again after
(jump − allowance) / rate seconds, and a bad reading that slipped through cannot lock it out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from odin_fc.ground_link import ParameterSource
from odin_fc.messages import SensorFault
from odin_fc.model.frames import wrap_angle

#: Frames are stamped with the tick time at which they are read (several readings of a tick share
#: it), so the rate checks allow at least this much time (s) between two readings: one 50 Hz period.
RATE_DT_FLOOR = 0.02
HALF_PI = 0.5 * math.pi


@dataclass(frozen=True)
class Limits:
    """A snapshot of the ``SNS_*`` / ``EKF_R_*`` parameters (taken once per tick)."""

    depth_min: float
    depth_max: float
    depth_rate: float
    wtemp_min: float
    wtemp_max: float
    att_rate: float
    gyro_max: float
    gyro_rate: float
    acc_max: float
    acc_rate: float
    noise_depth: float  # allowances (k sigma) of the rate checks
    noise_att: float
    noise_gyro: float
    noise_acc: float

    @classmethod
    def from_params(cls, p: ParameterSource) -> Limits:
        """Read the limits from the parameter store."""
        g = p.get
        k = g("SNS_NOISE_K")
        return cls(g("SNS_DEPTH_MIN"), g("SNS_DEPTH_MAX"), g("SNS_DEPTH_RATE"), g("SNS_WTEMP_MIN"),
                   g("SNS_WTEMP_MAX"), g("SNS_ATT_RATE"), g("SNS_GYRO_MAX"), g("SNS_GYRO_RATE"),
                   g("SNS_ACC_MAX"), g("SNS_ACC_RATE"), k * g("EKF_R_DEPTH"), k * g("EKF_R_ATT"),
                   k * g("EKF_R_GYRO"), k * g("EKF_R_ACCEL"))


@dataclass(frozen=True)
class Refusal:
    """Why one reading was refused."""

    fault: SensorFault
    reason: str


def _finite(values: tuple[float, ...], what: str) -> Refusal | None:
    for v in values:
        if not math.isfinite(v):
            return Refusal(SensorFault.NON_FINITE, f"{what} {v} is not finite")
    return None


def _rate(values: tuple[float, ...], last: tuple[float, ...] | None, dt: float, rate: float,
          allowance: float, what: str, unit: str, angles: tuple[bool, ...] | None = None) -> Refusal | None:
    """Refusal when any component moved more than ``rate·max(dt, floor) + allowance`` since ``last``."""
    if last is None:
        return None
    dt = max(dt, RATE_DT_FLOOR)
    allowed = rate * dt + allowance
    # The common case in plain comparisons, unrolled (this runs for every sensor frame).
    if angles is None:
        if len(values) == 3:
            x, y, z = values
            a, b, c = last
            if -allowed <= x - a <= allowed and -allowed <= y - b <= allowed and -allowed <= z - c <= allowed:
                return None
        elif -allowed <= values[0] - last[0] <= allowed:
            return None
    for i, (v, w) in enumerate(zip(values, last, strict=True)):
        d = v - w
        if angles is not None and angles[i]:
            d = wrap_angle(d)
        if abs(d) > allowed:
            return Refusal(SensorFault.RATE, f"{what} moved {abs(d):.3g} {unit} in {dt:.3f} s "
                                             f"(allowed {allowed:.3g})")
    return None


def _within(values: tuple[float, ...], bound: float) -> bool:
    """All three |v| ≤ bound (False for NaN)."""
    x, y, z = values
    return -bound <= x <= bound and -bound <= y <= bound and -bound <= z <= bound


def check_depth(depth: float, water_temp: float, last: tuple[float, ...] | None, dt: float,
                lim: Limits) -> Refusal | None:
    """Depth (m, from the pressure) and the sensor's water temperature (°C)."""
    bad = _finite((depth, water_temp), "depth/temperature")
    if bad is not None:
        return bad
    if not lim.depth_min <= depth <= lim.depth_max:
        return Refusal(SensorFault.RANGE,
                       f"depth {depth:.4g} m outside [{lim.depth_min:g}, {lim.depth_max:g}] m")
    if not lim.wtemp_min <= water_temp <= lim.wtemp_max:
        return Refusal(SensorFault.RANGE, f"water temperature {water_temp:.4g} degC outside "
                                          f"[{lim.wtemp_min:g}, {lim.wtemp_max:g}] degC")
    return _rate((depth,), last, dt, lim.depth_rate, lim.noise_depth, "depth", "m")


_ATT_ANGLES = (True, False, True)  # roll and yaw wrap at ±π; pitch lives in [−π/2, π/2]


def check_attitude(att: tuple[float, float, float], last: tuple[float, ...] | None, dt: float,
                   lim: Limits) -> Refusal | None:
    """Roll, pitch, yaw (rad, ZYX Euler): roll and yaw within ±π, pitch within ±π/2."""
    bad = _finite(att, "attitude")
    if bad is not None:
        return bad
    roll, pitch, yaw = att
    if abs(roll) > math.pi or abs(pitch) > HALF_PI or abs(yaw) > math.pi:
        return Refusal(SensorFault.RANGE, f"attitude ({roll:.4g}, {pitch:.4g}, {yaw:.4g}) rad outside "
                                          "roll, yaw in [-pi, pi], pitch in [-pi/2, pi/2]")
    return _rate(att, last, dt, lim.att_rate, lim.noise_att, "attitude", "rad", _ATT_ANGLES)


def _check_vector(v: tuple[float, float, float], last: tuple[float, ...] | None, dt: float, bound: float,
                  rate: float, allowance: float, what: str, unit: str) -> Refusal | None:
    """A 3-axis reading: every |component| ≤ ``bound``, then the rate check."""
    if _within(v, bound):
        return _rate(v, last, dt, rate, allowance, what, unit)
    # Out of range or NaN (a NaN fails every comparison): say which.
    return _finite(v, what) or Refusal(
        SensorFault.RANGE, f"{what} ({v[0]:.4g}, {v[1]:.4g}, {v[2]:.4g}) {unit} beyond +-{bound:g} {unit}")


def check_gyro(rates: tuple[float, float, float], last: tuple[float, ...] | None, dt: float,
               lim: Limits) -> Refusal | None:
    """Body rates (rad/s)."""
    return _check_vector(rates, last, dt, lim.gyro_max, lim.gyro_rate, lim.noise_gyro, "gyro", "rad/s")


def check_accel(force: tuple[float, float, float], last: tuple[float, ...] | None, dt: float,
                lim: Limits) -> Refusal | None:
    """Body specific force (m/s²)."""
    return _check_vector(force, last, dt, lim.acc_max, lim.acc_rate, lim.noise_acc, "accel", "m/s^2")
