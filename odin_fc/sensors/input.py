"""Stage 1: sensor input, decoded CAN sensor frames -> one :class:`SensorSample` per tick.

The application decodes every frame once (odin_fc.protocol.can.codec) and hands the sensor frames
here. Within one control tick the IMU may deliver several samples (100 Hz against a 50 Hz loop),
the depth sensor none or one (25 Hz): gyro and accelerometer samples of a tick are averaged
(less noise, same information), the attitude and pressure readings are the latest. A field is
None in the tick's sample when its sensor sent nothing since the previous tick, so the
estimator fuses each reading exactly once. Repeated rolling counters (a stale or duplicated
frame) are dropped and counted.

Every reading is checked first (:mod:`odin_fc.sensors.checks`: finite, in range, plausible rate of
change). A refused reading is dropped and counted, and its channel is reported unhealthy
(:class:`SensorStatus` in ``SensorSample.health``, with the reason) until no reading was refused
for ``SNS_UNHEALTHY_S``; a channel with no accepted reading for ``SENSOR_TIMEOUT_S`` is unhealthy
as silent. Each change of health is also a :class:`VehicleEvent` (STATUSTEXT on the link).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from odin_fc.ground_link import ParameterSource
from odin_fc.messages import SENSOR_NAMES, SensorFault, SensorSample, SensorStatus, VehicleEvent
from odin_fc.model import VehicleParams, default_params
from odin_fc.model.params import FloatArray
from odin_fc.parameters import Parameters
from odin_fc.sensors.checks import Limits, Refusal, check_accel, check_attitude, check_depth, check_gyro

log = logging.getLogger(__name__)

SENSOR_FRAMES = ("SENSOR_DEPTH", "SENSOR_GYRO", "SENSOR_ACCEL", "SENSOR_ATTITUDE")
#: The SensorSample channel of each sensor frame.
CHANNEL_OF = {"SENSOR_DEPTH": "depth", "SENSOR_GYRO": "gyro", "SENSOR_ACCEL": "accel",
              "SENSOR_ATTITUDE": "attitude"}
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6
#: A channel that keeps flipping (an intermittent bad node) is announced at most this often (s);
#: the episodes in between still show in SensorSample.health / SYS_STATUS and are counted.
EVENT_INTERVAL = 10.0


@dataclass
class SensorHealth:
    """Per-sensor frame counts, for logs and tests (health itself is :class:`SensorStatus`)."""

    frames: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_FRAMES, 0))
    duplicates: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_FRAMES, 0))
    #: Readings refused by the checks, per frame name and per SensorFault value.
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(SENSOR_FRAMES, 0))
    rejected_by_kind: dict[str, int] = field(default_factory=dict)


@dataclass
class _Channel:
    """Check state of one channel: the last accepted reading and the latest refusal."""

    name: str
    last: tuple[float, ...] | None = None
    last_time: float = -np.inf  # vehicle time of the last accepted reading
    rejected: int = 0
    refusal: Refusal | None = None
    refused_at: float = -np.inf
    unhealthy_since: float | None = None
    announced: bool = False  # the current/last unhealthy episode was announced by an event
    last_warning: float = -np.inf
    quiet_episodes: int = 0  # unhealthy episodes not announced since the last warning
    status: SensorStatus | None = None  # cached, rebuilt when the health or the count changes


class SensorInput:
    """Collects decoded sensor frames between ticks and emits one :class:`SensorSample` a tick."""

    def __init__(self, vehicle: VehicleParams | None = None, params: ParameterSource | None = None) -> None:
        self.vehicle = vehicle or default_params()
        self.tunables: ParameterSource = params if params is not None else Parameters()  # the defaults
        self.health = SensorHealth()
        self._limits = Limits.from_params(self.tunables)
        # Rebuild the limits only after a parameter change when the store can say so (Parameters does).
        subscribe = getattr(self.tunables, "subscribe", None)
        self._limits_stale = not callable(subscribe)  # True: re-read every tick
        self._limits_changed = False
        if callable(subscribe):
            subscribe(self._on_parameter)
        self._channels = {n: _Channel(n) for n in SENSOR_NAMES}
        self._counters: dict[str, int] = {}
        self._gyro: list[FloatArray] = []
        self._accel: list[FloatArray] = []
        self._attitude: FloatArray | None = None
        self._pressure: float | None = None
        self._depth: float | None = None
        self._events: list[VehicleEvent] = []
        self._status: tuple[SensorStatus, ...] = ()
        self.last_known: SensorSample | None = None  # every field at its most recent value

    def handle(self, name: str, signals: Mapping[str, float], now: float) -> bool:
        """Take one decoded frame; returns False when it is not a sensor frame (or a duplicate).

        A reading that fails its checks is dropped and counted (returns True: it was a sensor frame).
        """
        if name not in SENSOR_FRAMES:
            return False
        counter = int(signals.get("Counter", -1))
        if self._counters.get(name) == counter:
            self.health.duplicates[name] += 1
            return False
        self._counters[name] = counter
        self.health.frames[name] += 1
        ch = self._channels[CHANNEL_OF[name]]
        dt = now - ch.last_time
        lim = self._limits
        v3: tuple[float, ...]
        if name == "SENSOR_GYRO":
            v3 = (float(signals["P"]), float(signals["Q"]), float(signals["R"]))
            bad = check_gyro(v3, ch.last, dt, lim)
            if bad is None:
                self._gyro.append(np.array(v3))
        elif name == "SENSOR_ACCEL":
            v3 = (float(signals["Ax"]), float(signals["Ay"]), float(signals["Az"]))
            bad = check_accel(v3, ch.last, dt, lim)
            if bad is None:
                self._accel.append(np.array(v3))
        elif name == "SENSOR_ATTITUDE":
            v3 = (float(signals["Roll"]), float(signals["Pitch"]), float(signals["Yaw"]))
            bad = check_attitude(v3, ch.last, dt, lim)
            if bad is None:
                self._attitude = np.array(v3)
        else:
            pressure = float(signals["Pressure"])
            depth = self.vehicle.depth_from_pressure(pressure)
            v3 = (depth,)
            bad = check_depth(depth, float(signals["Temperature"]), ch.last, dt, lim)
            if bad is None:
                self._pressure, self._depth = pressure, depth
        if bad is None:
            ch.last, ch.last_time = v3, now
        else:
            self._refuse(ch, name, bad, now)
        return True

    def _refuse(self, ch: _Channel, frame: str, bad: Refusal, now: float) -> None:
        ch.rejected += 1
        ch.refusal, ch.refused_at = bad, now
        self.health.rejected[frame] += 1
        kinds = self.health.rejected_by_kind
        kinds[bad.fault.value] = kinds.get(bad.fault.value, 0) + 1
        if ch.rejected <= 3 or ch.rejected % 1000 == 0:
            log.warning("%s reading refused (%d so far): %s: %s", ch.name, ch.rejected, bad.fault.value,
                        bad.reason)

    def sample(self, now: float) -> SensorSample:
        """The readings gathered since the previous call, stamped ``now``; clears the buffers."""
        gyro = _mean(self._gyro)
        accel = _mean(self._accel)
        pressure, depth = self._pressure, self._depth
        s = SensorSample(time=now, depth=depth, pressure=pressure, gyro=gyro, accel=accel,
                         attitude=self._attitude, health=self._health(now))
        self._gyro, self._accel = [], []
        self._attitude, self._pressure, self._depth = None, None, None
        k = self.last_known
        self.last_known = s if k is None else SensorSample(
            time=now,
            depth=k.depth if depth is None else depth,
            pressure=k.pressure if pressure is None else pressure,
            gyro=k.gyro if gyro is None else gyro,
            accel=k.accel if accel is None else accel,
            attitude=k.attitude if s.attitude is None else s.attitude,
            health=s.health,
        )
        if self._limits_stale or self._limits_changed:  # parameter changes apply from the next tick
            self._limits = Limits.from_params(self.tunables)
            self._limits_changed = False
        return s

    def _on_parameter(self, name: str, value: float) -> None:
        self._limits_changed = True

    def drain_events(self) -> list[VehicleEvent]:
        """Health changes since the last call (for STATUSTEXT)."""
        out, self._events = self._events, []
        return out

    def _health(self, now: float) -> tuple[SensorStatus, ...]:
        hold = self.tunables.get("SNS_UNHEALTHY_S")
        timeout = self.tunables.get("SENSOR_TIMEOUT_S")
        changed = False
        for ch in self._channels.values():
            refusal = ch.refusal if now - ch.refused_at <= hold else None
            silent = now - ch.last_time > timeout
            st = ch.status
            if refusal is None and not silent:
                if st is not None and st.healthy and st.rejected == ch.rejected:
                    continue
                if ch.unhealthy_since is not None and ch.announced:
                    self._events.append(VehicleEvent(now, MAV_SEVERITY_INFO, (
                        f"sensor {ch.name} healthy again ({ch.rejected} readings refused so far)")))
                ch.unhealthy_since = None
                ch.status = SensorStatus(ch.name, True, rejected=ch.rejected)
                changed = True
                continue
            if refusal is not None:
                fault, reason = refusal.fault, refusal.reason
            else:
                fault = SensorFault.SILENT
                reason = (f"no accepted reading for more than SENSOR_TIMEOUT_S {timeout:g} s"
                          if np.isfinite(ch.last_time) else "no accepted reading yet")
            if st is not None and not st.healthy and st.fault == fault and st.rejected == ch.rejected:
                continue
            if ch.unhealthy_since is None:
                ch.unhealthy_since = now
                # One event per episode, not per refusal (a flood of bad frames is one warning), and
                # at most one every EVENT_INTERVAL per channel.
                ch.announced = now - ch.last_warning >= EVENT_INTERVAL
                if ch.announced:
                    n = ch.quiet_episodes
                    quiet = f", {n} episodes since the last report" if n else ""
                    self._events.append(VehicleEvent(now, MAV_SEVERITY_WARNING, (
                        f"sensor {ch.name} unhealthy: {fault.value}: {reason} "
                        f"({ch.rejected} readings refused so far{quiet})")))
                    ch.last_warning, ch.quiet_episodes = now, 0
                else:
                    ch.quiet_episodes += 1
            ch.status = SensorStatus(ch.name, False, fault, reason, ch.rejected, ch.unhealthy_since)
            changed = True
        if changed or not self._status:
            self._status = tuple(ch.status for ch in self._channels.values() if ch.status is not None)
        return self._status

    @property
    def rejected(self) -> dict[str, int]:
        """Readings refused since start, per channel (SENSOR_NAMES)."""
        return {n: ch.rejected for n, ch in self._channels.items()}


def _mean(samples: list[FloatArray]) -> FloatArray | None:
    if not samples:
        return None
    if len(samples) == 1:
        return samples[0]
    total = samples[0].copy()
    for v in samples[1:]:  # a plain sum: np.mean costs ~10x more for two 3-vectors
        total += v
    return total / len(samples)
