"""Stage 1: sensor input, decoded CAN sensor frames -> one :class:`SensorSample` per tick.

The application decodes every frame once (odin_fc.protocol.can.codec) and hands the sensor frames
here. Within one control tick the IMU may deliver several samples (100 Hz against a 50 Hz loop),
the depth sensor none or one (25 Hz): gyro and accelerometer samples of a tick are averaged
(less noise, same information), the attitude and pressure readings are the latest. A field is
None in the tick's sample when its sensor sent nothing since the previous tick, so the
estimator fuses each reading exactly once. Repeated rolling counters (a stale or duplicated
frame) are dropped and counted.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from odin_fc.messages import SensorSample
from odin_fc.model import VehicleParams, default_params
from odin_fc.model.params import FloatArray

log = logging.getLogger(__name__)

SENSOR_FRAMES = ("SENSOR_DEPTH", "SENSOR_GYRO", "SENSOR_ACCEL", "SENSOR_ATTITUDE")


@dataclass
class SensorHealth:
    """Per-sensor frame counts and last arrival (vehicle time), for telemetry and watchdogs."""

    frames: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_FRAMES, 0))
    duplicates: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_FRAMES, 0))
    last_seen: dict[str, float] = field(default_factory=dict)

    def silent(self, now: float, timeout: float) -> list[str]:
        """Sensors with no frame for more than ``timeout`` seconds (or never)."""
        return [n for n in SENSOR_FRAMES if now - self.last_seen.get(n, -np.inf) > timeout]


class SensorInput:
    """Collects decoded sensor frames between ticks and emits one :class:`SensorSample` a tick."""

    def __init__(self, vehicle: VehicleParams | None = None) -> None:
        self.vehicle = vehicle or default_params()
        self.health = SensorHealth()
        self._counters: dict[str, int] = {}
        self._gyro: list[FloatArray] = []
        self._accel: list[FloatArray] = []
        self._attitude: FloatArray | None = None
        self._pressure: float | None = None
        self.latest: SensorSample | None = None
        self.last_known: SensorSample | None = None  # every field at its most recent value

    def handle(self, name: str, signals: Mapping[str, float], now: float) -> bool:
        """Take one decoded frame; returns False when it is not a sensor frame (or a duplicate)."""
        if name not in SENSOR_FRAMES:
            return False
        counter = int(signals.get("Counter", -1))
        if self._counters.get(name) == counter:
            self.health.duplicates[name] += 1
            return False
        self._counters[name] = counter
        self.health.frames[name] += 1
        self.health.last_seen[name] = now
        if name == "SENSOR_GYRO":
            self._gyro.append(np.array([signals["P"], signals["Q"], signals["R"]], dtype=float))
        elif name == "SENSOR_ACCEL":
            self._accel.append(np.array([signals["Ax"], signals["Ay"], signals["Az"]], dtype=float))
        elif name == "SENSOR_ATTITUDE":
            self._attitude = np.array([signals["Roll"], signals["Pitch"], signals["Yaw"]], dtype=float)
        else:
            self._pressure = float(signals["Pressure"])
        return True

    def sample(self, now: float) -> SensorSample:
        """The readings gathered since the previous call, stamped ``now``; clears the buffers."""
        gyro = _mean(self._gyro)
        accel = _mean(self._accel)
        pressure = self._pressure
        depth = None if pressure is None else self.vehicle.depth_from_pressure(pressure)
        s = SensorSample(time=now, depth=depth, pressure=pressure, gyro=gyro, accel=accel,
                         attitude=self._attitude)
        self._gyro, self._accel = [], []
        self._attitude, self._pressure = None, None
        self.latest = s
        k = self.last_known
        self.last_known = s if k is None else SensorSample(
            time=now,
            depth=k.depth if depth is None else depth,
            pressure=k.pressure if pressure is None else pressure,
            gyro=k.gyro if gyro is None else gyro,
            accel=k.accel if accel is None else accel,
            attitude=k.attitude if s.attitude is None else s.attitude,
        )
        return s


def _mean(samples: list[FloatArray]) -> FloatArray | None:
    if not samples:
        return None
    if len(samples) == 1:
        return samples[0]
    total = samples[0].copy()
    for v in samples[1:]:  # a plain sum: np.mean costs ~10x more for two 3-vectors
        total += v
    return total / len(samples)
