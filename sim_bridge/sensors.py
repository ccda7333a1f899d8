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

from odin_fc.model.frames import down_in_body, wrap_angle
from odin_fc.model.params import FloatArray, VehicleParams
from odin_fc.protocol.can.codec import MessageCodec, message_codec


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
        self._n_gyro = self._n_accel = self._n_att = self._n_depth = 0  # rolling 8-bit frame counters
        self._g = float(params.gravity)
        self._m_min = math.gcd(self.m_imu, self.m_att, self.m_depth)  # every due substep is a multiple
        # Per-message codecs: the values go in positionally, in DBC signal order.
        self._gyro = _codec("SENSOR_GYRO", ("P", "Q", "R", "Counter"))
        self._accel = _codec("SENSOR_ACCEL", ("Ax", "Ay", "Az", "Counter"))
        self._attitude = _codec("SENSOR_ATTITUDE", ("Roll", "Pitch", "Yaw", "Counter"))
        self._depth = _codec("SENSOR_DEPTH", ("Pressure", "Temperature", "Counter"))

    def _noise(self) -> float:
        if self._next >= len(self._normals):
            self._normals = self.rng.standard_normal(self._BLOCK).tolist()
            self._next = 0
        v = self._normals[self._next]
        self._next += 1
        return v

    def _noise3(self) -> tuple[float, float, float]:
        """Three draws at once (the same values, in the same order, as three :meth:`_noise` calls)."""
        i = self._next
        if i + 3 <= len(self._normals):
            self._next = i + 3
            n = self._normals
            return n[i], n[i + 1], n[i + 2]
        return self._noise(), self._noise(), self._noise()

    def sample(self, substep: int, x: FloatArray, x_prev: FloatArray) -> list[can.Message]:
        """Frames of the sensors due at global substep index ``substep`` (vehicle time substep·h).

        ``x`` is the true state then, ``x_prev`` one substep earlier (for the accelerometer).
        """
        frames: list[can.Message] = []
        self._sample(frames, substep, x.tolist(), x_prev.tolist())
        return frames

    def sample_period(self, first: int, states: FloatArray, x_prev: FloatArray) -> list[can.Message]:
        """Frames of the substeps ``first``, ``first + 1``, ... (one per row of ``states``, the true
        state after each substep; ``x_prev`` is the state before the first one), in time order.

        The same frames as calling :meth:`sample` substep by substep, with one call per period.
        """
        frames: list[can.Message] = []
        prev = x_prev.tolist()
        sample = self._sample
        m = self._m_min
        for j, xs in enumerate(states.tolist()):
            substep = first + j
            if substep % m == 0:  # skip substeps where no sensor is due without a call
                sample(frames, substep, xs, prev)
            prev = xs
        return frames

    def _sample(self, frames: list[can.Message], substep: int, xs: list[float], xp: list[float]) -> None:
        imu = substep % self.m_imu == 0
        att = substep % self.m_att == 0
        depth = substep % self.m_depth == 0
        if not (imu or att or depth):
            return
        t = substep * self.h
        cfg = self.config
        if imu:
            p, q, r = xs[9], xs[10], xs[11]
            b = self.gyro_bias
            sg = cfg.gyro_noise
            n0, n1, n2 = self._noise3()
            c = self._n_gyro
            self._n_gyro = (c + 1) & 0xFF
            frames.append(self._gyro.encode(p + b[0] + sg * n0, q + b[1] + sg * n1, r + b[2] + sg * n2, c,
                                            timestamp=t))
            u, v, w = xs[6], xs[7], xs[8]
            up, vp, wp = xp[6], xp[7], xp[8]
            dx, dy, dz = down_in_body(xs[3], xs[4])
            g = self._g
            inv_h = 1.0 / self.h
            # f = ν̇ + Ω × ν − g·Rᵀk
            ax = (u - up) * inv_h + (q * w - r * v) - g * dx
            ay = (v - vp) * inv_h + (r * u - p * w) - g * dy
            az = (w - wp) * inv_h + (p * v - q * u) - g * dz
            b = self.accel_bias
            sa = cfg.accel_noise
            n0, n1, n2 = self._noise3()
            c = self._n_accel
            self._n_accel = (c + 1) & 0xFF
            frames.append(self._accel.encode(ax + b[0] + sa * n0, ay + b[1] + sa * n1, az + b[2] + sa * n2, c,
                                             timestamp=t))
        if att:
            b, s = self.att_bias, self.att_noise
            n0, n1, n2 = self._noise3()
            roll = wrap_angle(xs[3] + b[0] + s[0] * n0)  # an AHRS reports [-π, π)
            pitch = wrap_angle(xs[4] + b[1] + s[1] * n1)
            yaw = wrap_angle(xs[5] + b[2] + s[2] * n2)
            c = self._n_att
            self._n_att = (c + 1) & 0xFF
            frames.append(self._attitude.encode(roll, pitch, yaw, c, timestamp=t))
        if depth:
            noise = self._noise
            pressure = self.params.pressure_at_depth(xs[2]) + cfg.pressure_bias + cfg.pressure_noise * noise()
            temp = cfg.water_temperature + cfg.temperature_noise * noise()
            c = self._n_depth
            self._n_depth = (c + 1) & 0xFF
            frames.append(self._depth.encode(pressure, temp, c, timestamp=t))


def _codec(name: str, signals: tuple[str, ...]) -> MessageCodec:
    """The codec of ``name``, checked to take ``signals`` in this order (the DBC is the authority)."""
    codec = message_codec(name)
    if codec.signal_names != signals:
        raise RuntimeError(f"{name} signals in the DBC are {codec.signal_names}, "
                           f"the simulator sends {signals}")
    return codec
