"""Follow a vehicle's telemetry: mode changes, vehicle time, depth, attitude, charge, events, faults.

It reads common.xml messages (so it follows any vehicle that speaks them) plus ODIN_PLAN_STATUS
for the plan identity and ODIN_THRUSTER_FAULT for the vehicle's identification of each faulty
thruster (typed fields; event texts are shown, never parsed for faults), and it keeps the series
the mission report plots.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ground_station.link.statustext import TextAssembler
from ground_station.mission.faults import ThrusterFault, fault_from_message
from odin_fc.protocol.modes import Mode

#: "[12.34] ..." : the vehicle stamps its event texts with its own clock (seconds).
_STAMP = re.compile(r"^\[(?P<t>-?\d+(?:\.\d+)?)\]\s*(?P<text>.*)$", re.S)


_ESC_FAILURE_GENERIC = 64  # ESC_FAILURE_FLAGS.ESC_FAILURE_GENERIC (common.xml)


def mode_name(value: int) -> str:
    """Executor mode name for a HEARTBEAT custom_mode value."""
    try:
        return Mode(value).name
    except ValueError:
        return f"MODE_{value}"


@dataclass
class TelemetryMonitor:
    """State of the vehicle as seen from the ground, updated message by message."""

    vehicle_time: float = 0.0  # s, newest time_boot_ms seen
    mode: int | None = None
    armed: bool = False
    depth: float = math.nan
    attitude: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    consumed: float = 0.0  # A·s
    current: float = 0.0  # A
    plan_id: int | None = None
    knot: int = 0
    knots: int = 0
    phases: list[tuple[float, str]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)
    esc_failure_flags: list[int] = field(default_factory=lambda: [0] * 8)
    _series_t: list[float] = field(default_factory=list)
    _series_depth: list[float] = field(default_factory=list)
    _series_att: list[tuple[float, float, float]] = field(default_factory=list)
    _texts: TextAssembler = field(default_factory=TextAssembler)  # chunked STATUSTEXT being joined
    vehicle_system: int = 1
    vehicle_component: int = 1
    odometry: tuple[float, np.ndarray] | None = None  # (vehicle time, 12-state in the mission frame)
    unusable: set[int] = field(default_factory=set)  # thrusters the vehicle reported unusable (1..8)
    detections: list[tuple[float, int, str]] = field(default_factory=list)  # (detected, thruster, what)
    faults: dict[int, ThrusterFault] = field(default_factory=dict)  # latest identification per thruster
    fault_reports: list[ThrusterFault] = field(default_factory=list)  # each new or changed identification

    def handle(self, msg: Any) -> None:
        """Take one received message into account."""
        kind = msg.get_type()
        if msg.get_srcSystem() != self.vehicle_system:
            return
        stamp = getattr(msg, "time_boot_ms", None)
        if stamp is not None:
            self.vehicle_time = max(self.vehicle_time, stamp / 1000.0)
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)

    # --- per message ----------------------------------------------------------------------------

    def _on_heartbeat(self, msg: Any) -> None:
        if msg.get_srcComponent() != self.vehicle_component or msg.type == 6:  # 6: MAV_TYPE_GCS
            return
        self.armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
        if msg.custom_mode != self.mode:
            self.mode = int(msg.custom_mode)
            self.phases.append((self._switch_time(mode_name(self.mode)), mode_name(self.mode)))

    def _switch_time(self, name: str) -> float:
        """Vehicle time of the switch into mode ``name``: the vehicle's own stamp on its "A -> B" event
        (sent just before the heartbeat that shows the new mode), else the newest telemetry time."""
        since = self.phases[-1][0] if self.phases else -math.inf
        for when, text in reversed(self.events):
            if when < since:
                break
            if text.rstrip().endswith(f"-> {name}") or f"-> {name} " in text or f"-> {name}:" in text:
                return when
        return self.vehicle_time

    def _on_attitude(self, msg: Any) -> None:
        self.attitude = (float(msg.roll), float(msg.pitch), float(msg.yaw))
        self._sample()

    def _on_local_position_ned(self, msg: Any) -> None:
        self.depth = float(msg.z)

    def _on_named_value_float(self, msg: Any) -> None:
        name = msg.name.decode() if isinstance(msg.name, bytes) else str(msg.name)
        if name.rstrip("\x00") == "consumed":
            self.consumed = float(msg.value)

    def _on_battery_status(self, msg: Any) -> None:
        if msg.current_battery >= 0:
            self.current = msg.current_battery / 100.0

    def _on_mission_current(self, msg: Any) -> None:
        self.knot = int(msg.seq)
        self.knots = int(getattr(msg, "total", 0))

    def _on_odin_plan_status(self, msg: Any) -> None:
        # The plan identity (pymavlink's common.xml has no MISSION_CURRENT.mission_id).
        self.plan_id = int(msg.plan_id) if msg.plan_id else self.plan_id

    def _on_esc_info(self, msg: Any) -> None:
        base = int(msg.index)
        for i, flags in enumerate(msg.failure_flags):
            if 0 <= base + i < 8:
                self.esc_failure_flags[base + i] = int(flags)
                if int(flags) & _ESC_FAILURE_GENERIC:  # the vehicle marks unusable thrusters GENERIC
                    self.unusable.add(base + i + 1)

    def _on_odin_thruster_fault(self, msg: Any) -> None:
        fault = fault_from_message(msg)
        if fault is None:  # malformed (thruster outside 1..8, unknown kind): ignored
            return
        n = fault.thruster
        if fault.healthy:
            if self.faults.pop(n, None) is not None:
                self.fault_reports.append(fault)
            self.unusable.discard(n)
            return
        before = self.faults.get(n)
        self.faults[n] = fault
        if before is None or _changed(before, fault):  # the 1 Hz repeats are not news
            self.fault_reports.append(fault)
        if n not in self.unusable:
            self.unusable.add(n)
        if before is None:
            self.detections.append((fault.detected, n, fault.describe()))

    def _on_odometry(self, msg: Any) -> None:
        w, x, y, z = (float(v) for v in msg.q)
        # ZYX Euler from the quaternion (the project's convention, R = Rz(ψ) Ry(θ) Rx(φ)).
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        state = np.array([msg.x, msg.y, msg.z, roll, pitch, yaw, msg.vx, msg.vy, msg.vz,
                          msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
        self.odometry = (msg.time_usec / 1e6, state)

    def _on_statustext(self, msg: Any) -> None:
        text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else str(msg.text)
        text = text.rstrip("\x00")
        for done in self._texts.add(int(getattr(msg, "id", 0) or 0), text):
            self._event(done)

    def _event(self, text: str) -> None:
        match = _STAMP.match(text)
        when = float(match.group("t")) if match else self.vehicle_time
        body = match.group("text") if match else text
        self.events.append((when, body))

    def _sample(self) -> None:
        self._series_t.append(self.vehicle_time)
        self._series_depth.append(self.depth)
        self._series_att.append(self.attitude)

    # --- queries --------------------------------------------------------------------------------

    def mode_is(self, *modes: Mode) -> bool:
        """True when the vehicle's current mode is one of ``modes``."""
        return self.mode is not None and self.mode in {int(m) for m in modes}

    def first_time_in(self, mode: Mode) -> float | None:
        """Vehicle time of the first switch into ``mode`` (from the stamped event when there is one)."""
        for when, text in self.events:
            if f"-> {mode.name}" in text:
                return when
        for when, name in self.phases:
            if name == mode.name:
                return when
        return None

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(time, depth, attitude[n, 3]) sampled at the ATTITUDE rate."""
        return (np.array(self._series_t), np.array(self._series_depth),
                np.array(self._series_att).reshape(-1, 3))


def _changed(old: ThrusterFault, new: ThrusterFault) -> bool:
    """A new identification (kind, bounds or detection), not a 1 Hz repeat of the same one."""
    def same(a: float, b: float) -> bool:
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-6 * max(1.0, abs(a))

    pairs = ((old.thrust_min, new.thrust_min), (old.thrust_max, new.thrust_max), (old.gain, new.gain),
             (old.bias, new.bias))
    return old.kind != new.kind or old.detected != new.detected or not all(same(a, b) for a, b in pairs)
