"""Simulated onboard sensors: depth (pressure), IMU (gyro + accelerometer) and attitude (AHRS).

Each sensor samples the true state on the physics substep grid at its own rate, adds a constant
bias and white Gaussian noise, and becomes a CAN frame (``SENSOR_DEPTH``, ``SENSOR_GYRO``,
``SENSOR_ACCEL``, ``SENSOR_ATTITUDE``) stamped with its sample time. The frames of the samples
taken during a control period are sent at the start of the next tick, before ``SITL_SYNC``.

The accelerometer measures body specific force, f = a − g: (ν̇ + Ω × ν) − g·Rᵀk, with ν̇ from the
substep's finite difference (so that at the surface boundary it reads −g·Rᵀk, as a floating
vehicle's would). The sensors sit at the centre of gravity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from odin_fc.model.params import FloatArray, VehicleParams
from odin_fc.protocol.can.codec import encode

_TWO_PI = 2.0 * math.pi


def _vec3(value: tuple[float, float, float] | list[float] | FloatArray, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"sensor config: {name} must be 3 finite numbers, got {value!r}")
    return arr


@dataclass(frozen=True)
class SensorConfig:
    """Rates (Hz), noise (1-sigma) and constant biases of the simulated sensors."""

    imu_rate: float = 100.0
    attitude_rate: float = 50.0
    depth_rate: float = 25.0
    gyro_noise: float = 0.002  # rad/s
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise: float = 0.02  # m/s²
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    attitude_noise: tuple[float, float, float] = (0.002, 0.002, 0.005)  # rad: roll, pitch, yaw
    attitude_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pressure_noise: float = 20.0  # Pa (2 mm of water)
    pressure_bias: float = 0.0  # Pa
    water_temperature: float = 20.0  # °C
    temperature_noise: float = 0.01  # °C

    def __post_init__(self) -> None:
        for name in ("imu_rate", "attitude_rate", "depth_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"sensor config: {name} must be > 0 Hz, got {value}")
        for name in ("gyro_noise", "accel_noise", "pressure_noise", "temperature_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"sensor config: {name} must be >= 0, got {value}")
        for name in ("gyro_bias", "accel_bias", "attitude_noise", "attitude_bias"):
            _vec3(getattr(self, name), name)


def _decimation(rate: float, physics_rate: float, name: str) -> int:
    ratio = physics_rate / rate
    m = round(ratio)
    if m < 1 or abs(ratio - m) > 1e-6:
        raise ValueError(
            f"sensor config: {name}={rate:g} Hz must divide the physics rate {physics_rate:g} Hz"
        )
    return m


def wrap_angle(angle: FloatArray | float) -> FloatArray:
    """Wrap to [-π, π)."""
    return np.mod(np.asarray(angle) + math.pi, _TWO_PI) - math.pi


class SensorSuite:
    """Turns true states on the substep grid into sensor frames.

    Noise comes from one seeded generator, drawn in blocks (the same sequence whatever the block
    size), and the arithmetic is on Python floats: per sample it is a handful of operations, where
    numpy's per-call cost would dominate.
    """

    _BLOCK = 4096

    def __init__(self, params: VehicleParams, config: SensorConfig, physics_dt: float,
                 rng: np.random.Generator) -> None:
        self.params = params
        self.config = config
        self.h = physics_dt
        physics_rate = 1.0 / physics_dt
        self.m_imu = _decimation(config.imu_rate, physics_rate, "imu_rate")
        self.m_att = _decimation(config.attitude_rate, physics_rate, "attitude_rate")
        self.m_depth = _decimation(config.depth_rate, physics_rate, "depth_rate")
        self.rng = rng
        self._normals: list[float] = []
        self._next = 0
        self.gyro_bias = [float(v) for v in _vec3(config.gyro_bias, "gyro_bias")]
        self.accel_bias = [float(v) for v in _vec3(config.accel_bias, "accel_bias")]
        self.att_noise = [float(v) for v in _vec3(config.attitude_noise, "attitude_noise")]
        self.att_bias = [float(v) for v in _vec3(config.attitude_bias, "attitude_bias")]
        self._counters = {"SENSOR_GYRO": 0, "SENSOR_ACCEL": 0, "SENSOR_ATTITUDE": 0, "SENSOR_DEPTH": 0}
        self._g = float(params.gravity)

    def _noise(self) -> float:
        if self._next >= len(self._normals):
            self._normals = self.rng.standard_normal(self._BLOCK).tolist()
            self._next = 0
        v = self._normals[self._next]
        self._next += 1
        return v

    def _count(self, name: str) -> int:
        c = self._counters[name]
        self._counters[name] = (c + 1) & 0xFF
        return c

    def sample(self, substep: int, x: FloatArray, x_prev: FloatArray) -> list[can.Message]:
        """Frames of the sensors due at global substep index ``substep`` (vehicle time substep·h).

        ``x`` is the true state then, ``x_prev`` one substep earlier (for the accelerometer).
        """
        frames: list[can.Message] = []
        imu = substep % self.m_imu == 0
        att = substep % self.m_att == 0
        depth = substep % self.m_depth == 0
        if not (imu or att or depth):
            return frames
        t = substep * self.h
        cfg = self.config
        noise = self._noise
        xs = x.tolist()
        if imu:
            p, q, r = xs[9], xs[10], xs[11]
            b = self.gyro_bias
            sg = cfg.gyro_noise
            frames.append(encode("SENSOR_GYRO", timestamp=t, P=p + b[0] + sg * noise(),
                                 Q=q + b[1] + sg * noise(), R=r + b[2] + sg * noise(),
                                 Counter=self._count("SENSOR_GYRO")))
            u, v, w = xs[6], xs[7], xs[8]
            up, vp, wp = float(x_prev[6]), float(x_prev[7]), float(x_prev[8])
            phi, theta = xs[3], xs[4]
            ct = math.cos(theta)
            g = self._g
            inv_h = 1.0 / self.h
            # f = ν̇ + Ω × ν − g·Rᵀk
            ax = (u - up) * inv_h + (q * w - r * v) + g * math.sin(theta)
            ay = (v - vp) * inv_h + (r * u - p * w) - g * math.sin(phi) * ct
            az = (w - wp) * inv_h + (p * v - q * u) - g * math.cos(phi) * ct
            b = self.accel_bias
            sa = cfg.accel_noise
            frames.append(encode("SENSOR_ACCEL", timestamp=t, Ax=ax + b[0] + sa * noise(),
                                 Ay=ay + b[1] + sa * noise(), Az=az + b[2] + sa * noise(),
                                 Counter=self._count("SENSOR_ACCEL")))
        if att:
            b, s = self.att_bias, self.att_noise
            roll = _wrap(xs[3] + b[0] + s[0] * noise())
            pitch = _wrap(xs[4] + b[1] + s[1] * noise())
            yaw = _wrap(xs[5] + b[2] + s[2] * noise())
            frames.append(encode("SENSOR_ATTITUDE", timestamp=t, Roll=roll, Pitch=pitch, Yaw=yaw,
                                 Counter=self._count("SENSOR_ATTITUDE")))
        if depth:
            pressure = self.params.pressure_at_depth(xs[2]) + cfg.pressure_bias + cfg.pressure_noise * noise()
            temp = cfg.water_temperature + cfg.temperature_noise * noise()
            frames.append(encode("SENSOR_DEPTH", timestamp=t, Pressure=pressure, Temperature=temp,
                                 Counter=self._count("SENSOR_DEPTH")))
        return frames


def _wrap(angle: float) -> float:
    """Wrap one angle to [-π, π)."""
    return (angle + math.pi) % _TWO_PI - math.pi
