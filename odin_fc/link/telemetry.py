"""Vehicle telemetry as common.xml messages, each stream at its own rate.

What is sent (docs/mavlink.md has the field-by-field table):
HEARTBEAT (MAV_TYPE_SUBMARINE, custom_mode = executor Mode), SYS_STATUS (honest sensor bits),
ATTITUDE, SCALED_PRESSURE, LOCAL_POSITION_NED (z = depth estimate, down) and VFR_HUD (alt = −depth,
as ArduSub does), BATTERY_STATUS (total current, consumed charge in mAh) with NAMED_VALUE_FLOAT
"consumed" (the exact A·s criterion), ACTUATOR_OUTPUT_STATUS (the eight commanded thrusts),
ESC_INFO / ESC_STATUS (per-thruster), MISSION_CURRENT (playback progress) with ODIN_PLAN_STATUS
(the plan identity; pymavlink's common.xml has no MISSION_CURRENT.mission_id),
ODOMETRY (the state estimate in the plan frame, for replanning after a thruster failure) and
STATUSTEXT for every vehicle event, stamped "[12.34] " with the vehicle time (s) of the event.
"""

from __future__ import annotations

import math
import unicodedata
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from odin_fc.ground_link import VehicleTelemetry
from odin_fc.messages import Mode, ThrusterFault
from odin_fc.model.frames import relative_state, rotation
from odin_fc.model.params import N_THRUSTERS
from odin_fc.plan import Plan
from odin_fc.protocol.can.codec import EscFault

#: Default stream rates in Hz (HEARTBEAT is always 1 Hz, plus one at every mode change).
DEFAULT_RATES: dict[str, float] = {
    "SYS_STATUS": 2.0,
    "ATTITUDE": 10.0,
    "SCALED_PRESSURE": 5.0,
    "LOCAL_POSITION_NED": 5.0,
    "VFR_HUD": 5.0,
    "BATTERY_STATUS": 1.0,
    "ACTUATOR_OUTPUT_STATUS": 5.0,
    "ESC_STATUS": 5.0,
    "ESC_INFO": 1.0,
    "MISSION_CURRENT": 2.0,
    "ODIN_PLAN_STATUS": 1.0,
    "ODOMETRY": 5.0,
    "ODIN_THRUSTER_FAULT": 1.0,  # each latched fault, while armed (news is sent at once as well)
}

#: Tolerance on a stream's due time (s): tick times are sums of floats, so 0.1 may come as 0.09999.
_DUE_SLACK = 1e-6
#: A sensor reading older than this (s, vehicle clock) counts as unhealthy in SYS_STATUS.
SENSOR_STALE_AFTER = 0.5
STATUSTEXT_CHUNK = 50

# Executor modes in which the plan is being flown or held (MISSION_CURRENT.mission_state).
_ACTIVE_MODES = {Mode.DIVE, Mode.SETTLE, Mode.PLAYBACK}


def esc_failure_flags(fault_flags: int, d: Any) -> int:
    """Map the CAN ESC fault bits (odin_fc.protocol.can.EscFault) to MAVLink ESC_FAILURE_FLAGS."""
    out = 0
    if fault_flags & EscFault.OVERCURRENT:
        out |= d.ESC_FAILURE_OVER_CURRENT
    if fault_flags & EscFault.OVERTEMP:
        out |= d.ESC_FAILURE_OVER_TEMPERATURE
    if fault_flags & (EscFault.CMD_TIMEOUT | EscFault.STALE_COUNTER):
        out |= d.ESC_FAILURE_INCONSISTENT_CMD
    if fault_flags & EscFault.MISMATCH:
        out |= d.ESC_FAILURE_MOTOR_STUCK
    if fault_flags & EscFault.INTERNAL:
        out |= d.ESC_FAILURE_GENERIC
    return out


#: ASCII stand-ins for characters our texts may contain that NFKD does not reduce to ASCII.
_ASCII = {"°": " deg", "µ": "u", "μ": "u", "σ": "sigma", "±": "+/-", "·": ".", "—": "-", "–": "-",
          "→": "->", "←": "<-", "≤": "<=", "≥": ">=", "≈": "~", "×": "x", "‘": "'", "’": "'",
          "“": '"', "”": '"', "∪": "u", "§": "sec "}


def ascii_text(text: str) -> str:
    """``text`` in ASCII: accents dropped (é -> e), common symbols spelled out, anything else '?'."""
    out = []
    for ch in text:
        if ch.isascii():
            out.append(ch)
            continue
        if ch in _ASCII:
            out.append(_ASCII[ch])
            continue
        plain = unicodedata.normalize("NFKD", ch).encode("ascii", "ignore").decode("ascii")
        out.append(plain or "?")
    return "".join(out)


def statustext_chunks(text: str) -> list[bytes]:
    """Split ``text`` into STATUSTEXT pieces of 50 bytes (MAVLink 2 chunking), in ASCII.

    Every piece but the last must be exactly 50 bytes: a receiver takes a shorter piece as the end
    of the text. UTF-8 would then split multi-byte characters across pieces, and pymavlink (so
    MAVProxy and our ground station) decodes each char[50] as ASCII anyway, one replacement
    character per byte. So the text goes as ASCII (:func:`ascii_text`): full 50-byte pieces, no
    character ever split, readable on every ground station.
    """
    raw = ascii_text(text).encode("ascii")
    pieces = [raw[i:i + STATUSTEXT_CHUNK] for i in range(0, max(len(raw), 1), STATUSTEXT_CHUNK)]
    if len(pieces) > 1 and len(pieces[-1]) == STATUSTEXT_CHUNK:
        pieces.append(b"")  # a chunked text ends with a short chunk, so the receiver knows it is complete
    return pieces


def stamped(time: float, text: str) -> str:
    """An event text with the vehicle time in front, "[12.34] text" (the ground times events by it)."""
    return f"[{time:.2f}] {text}"


@dataclass
class LinkCounters:
    """What the link counts; SYS_STATUS carries them (errors_comm, plus CAN errors; errors_count1..4)."""

    malformed: int = 0  # datagrams/packets that did not parse (CRC, length, garbage)
    rejected_unsigned: int = 0  # signing on: packets without a signature
    rejected_bad_signature: int = 0  # signing on: wrong key (or a forged/corrupted signature)
    rejected_replay: int = 0  # signing on: right key, but a timestamp already seen or too old
    uploads_failed: int = 0
    ignored_not_for_us: int = 0  # addressed to another system/component


class TelemetryStreamer:
    """Builds and sends telemetry messages; :meth:`publish` sends what is due at vehicle time ``now``."""

    def __init__(
        self,
        mav: Any,
        dialect: Any,
        counters: LinkCounters,
        plan: Callable[[], Plan | None],
        rates: dict[str, float] | None = None,
    ) -> None:
        self._mav = mav
        self._d = dialect
        self._counters = counters
        self._plan = plan
        self.rates = dict(DEFAULT_RATES if rates is None else rates)
        self._next_due: dict[str, float] = {}  # vehicle time each stream is next due
        self._last_heartbeat = -math.inf
        self._latest: VehicleTelemetry | None = None
        self._last_mode: Mode | None = None
        self._plan_id_cache: tuple[Plan, int] | None = None
        #: MAV_MISSION_RESULT of the last plan upload (ODIN_PLAN_STATUS.result); None before any.
        self.last_upload_result: int | None = None
        self._text_id = 0

    @property
    def latest(self) -> VehicleTelemetry | None:
        """The last telemetry handed over."""
        return self._latest

    def heartbeat_due(self, now: float) -> bool:
        """True when a 1 Hz heartbeat is due."""
        return now - self._last_heartbeat >= 1.0 - _DUE_SLACK

    def send_heartbeat(self, now: float) -> None:
        """HEARTBEAT: submarine, custom_mode = executor Mode, SAFETY_ARMED when armed."""
        d = self._d
        t = self._latest
        mode = t.status.mode if t is not None else Mode.DISARMED
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode != Mode.DISARMED:
            base |= d.MAV_MODE_FLAG_SAFETY_ARMED
        if t is None:
            state = d.MAV_STATE_BOOT
        elif mode == Mode.ABORT:
            state = d.MAV_STATE_EMERGENCY
        elif mode in (Mode.FAULT_HOLD, Mode.LINK_HOLD):
            state = d.MAV_STATE_CRITICAL
        elif mode == Mode.DISARMED:
            state = d.MAV_STATE_STANDBY
        else:
            state = d.MAV_STATE_ACTIVE
        self._mav.heartbeat_send(d.MAV_TYPE_SUBMARINE, d.MAV_AUTOPILOT_GENERIC, base, int(mode), state)
        self._last_heartbeat = now

    def publish(self, telemetry: VehicleTelemetry, now: float) -> None:
        """Take new telemetry; send its events at once and each stream when due."""
        self._latest = telemetry
        for event in telemetry.events:
            self.statustext(event.severity, stamped(event.time, event.text))
        for fault in telemetry.fault_reports:
            self.send_thruster_fault(fault)
        if telemetry.status.mode != self._last_mode:
            self._last_mode = telemetry.status.mode
            self.send_heartbeat(now)  # a mode change is shown at once, not up to 1 s later
            self._next_due.pop("MISSION_CURRENT", None)
            self._next_due.pop("ODIN_PLAN_STATUS", None)
        for name, rate in self.rates.items():
            if rate <= 0:
                continue
            due = self._next_due.get(name, -math.inf)
            if now >= due - _DUE_SLACK:
                # The next one is due one period after this one was *due*, not after now: a 10 Hz
                # stream on a 50 Hz tick sends every 5th tick, not every 6th (no 1/6 slow drift).
                # After a gap (first send, or a pause) it restarts from now rather than bursting.
                period = 1.0 / rate
                self._next_due[name] = due + period if now - due < period else now + period
                getattr(self, f"_send_{name.lower()}")(telemetry)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, chunked (id, chunk_seq) when longer than 50 bytes."""
        chunks = statustext_chunks(text)
        ident = 0
        if len(chunks) > 1:
            self._text_id = (self._text_id % 65535) + 1
            ident = self._text_id
        for i, chunk in enumerate(chunks):
            self._mav.statustext_send(int(severity), chunk, ident, i)

    def send_plan_status(self, trigger: int, target: tuple[int, int] = (0, 0),
                         result: int | None = None) -> None:
        """ODIN_PLAN_STATUS: the plan on board (identity, knots, playback state) and a transfer result.

        ``trigger`` is an ODIN_PLAN_STATUS_TRIGGER; ``result`` the MAV_MISSION_RESULT of the
        MISSION_ACK just sent (None: the last upload's, UINT8_MAX if there was none).
        """
        d = self._d
        plan = self._plan()
        state = d.MISSION_STATE_NO_MISSION
        if plan is not None and self._latest is not None:
            state = self._mission_progress(self._latest, plan)[1]
        elif plan is not None:
            state = d.MISSION_STATE_NOT_STARTED
        if result is None:
            result = 255 if self.last_upload_result is None else self.last_upload_result
        self._mav.odin_plan_status_send(
            target[0], target[1], trigger, d.MAV_MISSION_TYPE_ODIN_THRUST_PLAN,
            self._plan_id(plan) if plan is not None else 0, plan.n_knots if plan is not None else 0,
            result, state,
        )

    def send_thruster_fault(self, f: ThrusterFault) -> None:
        """ODIN_THRUSTER_FAULT: one thruster's identification (delivered = gain·command + bias)."""
        def usec(t: float) -> int:
            return int(max(t, 0.0) * 1e6) if math.isfinite(t) else 0

        self._mav.odin_thruster_fault_send(
            usec(f.time), usec(f.detected_at), usec(f.evidence_since), f.thruster, int(f.kind),
            int(f.evidence), float(f.gain), float(f.gain_sigma), float(f.bias), float(f.bias_sigma),
            float(f.thrust_min), float(f.thrust_max))

    # --- streams ---------------------------------------------------------------------------------

    def _send_odin_thruster_fault(self, t: VehicleTelemetry) -> None:
        if t.status.mode == Mode.DISARMED:
            return
        for fault in t.thruster_faults:
            self.send_thruster_fault(fault)

    def _boot_ms(self, t: VehicleTelemetry) -> int:
        return int(max(t.time, 0.0) * 1000) & 0xFFFFFFFF

    def _usec(self, t: VehicleTelemetry) -> int:
        return int(max(t.time, 0.0) * 1e6)

    def _attitude(self, t: VehicleTelemetry) -> tuple[float, float, float] | None:
        if t.estimate is not None:
            s = t.estimate.state
            return float(s[3]), float(s[4]), float(s[5])
        if t.sensors is not None and t.sensors.attitude is not None:
            a = t.sensors.attitude
            return float(a[0]), float(a[1]), float(a[2])
        return None

    def _depth(self, t: VehicleTelemetry) -> float | None:
        if t.estimate is not None:
            return float(t.estimate.state[2])
        if t.sensors is not None and t.sensors.depth is not None:
            return float(t.sensors.depth)
        return None

    def _send_sys_status(self, t: VehicleTelemetry) -> None:
        d = self._d
        bits = {
            d.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro",
            d.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accel",
            d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE: "depth",
            d.MAV_SYS_STATUS_AHRS: "attitude",
        }
        present = d.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        healthy = 0
        # Healthy while its readings keep coming and are accepted: SensorStatus is unhealthy when
        # they are refused (checks, innovation gate) or silent (none accepted for SENSOR_TIMEOUT_S).
        status = {h.sensor: h.healthy for h in t.sensor_health}
        for bit, channel in bits.items():
            present |= bit
            if status.get(channel, False):
                healthy |= bit
        if not t.unusable_thrusters and all(x is not None for x in t.thrusters):
            healthy |= d.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        # No geofence (not present, not enabled), so none is breached: health bit set, as ArduPilot
        # does; a zero here makes MAVProxy announce "fence breach".
        healthy |= d.MAV_SYS_STATUS_GEOFENCE
        c = self._counters
        current_ca = round(t.current * 100) if math.isfinite(t.current) else -1
        self._mav.sys_status_send(
            present, present, healthy, 0,
            65535, max(min(current_ca, 32767), -1), -1,
            0, min(c.malformed + t.can_errors, 65535),  # errors_comm: "UART, I2C, SPI, CAN" errors
            min(c.rejected_unsigned, 65535), min(c.rejected_bad_signature, 65535),
            min(c.uploads_failed, 65535), min(c.rejected_replay, 65535),
        )

    def _send_attitude(self, t: VehicleTelemetry) -> None:
        att = self._attitude(t)
        if att is None:
            return
        rates = (0.0, 0.0, 0.0)
        if t.estimate is not None:
            rates = tuple(float(x) for x in t.estimate.state[9:12])  # type: ignore[assignment]
        elif t.sensors is not None and t.sensors.gyro is not None:
            rates = tuple(float(x) for x in t.sensors.gyro)  # type: ignore[assignment]
        self._mav.attitude_send(self._boot_ms(t), *att, *rates)

    def _send_scaled_pressure(self, t: VehicleTelemetry) -> None:
        if t.sensors is None or t.sensors.pressure is None:
            return
        temp = t.water_temperature
        cdeg = 0 if temp is None or not math.isfinite(temp) else max(-32767, min(32767, round(temp * 100)))
        self._mav.scaled_pressure_send(self._boot_ms(t), float(t.sensors.pressure) / 100.0, 0.0, cdeg)

    def _send_local_position_ned(self, t: VehicleTelemetry) -> None:
        if t.estimate is None:
            return
        s = t.estimate.state
        v_earth = rotation(float(s[3]), float(s[4]), float(s[5])) @ np.asarray(s[6:9], dtype=float)
        self._mav.local_position_ned_send(self._boot_ms(t), float(s[0]), float(s[1]), float(s[2]),
                                          float(v_earth[0]), float(v_earth[1]), float(v_earth[2]))

    def _send_vfr_hud(self, t: VehicleTelemetry) -> None:
        depth = self._depth(t)
        if depth is None:
            return
        att = self._attitude(t)
        heading = round(math.degrees(att[2])) % 360 if att is not None else 0
        speed = climb = 0.0
        if t.estimate is not None:
            s = t.estimate.state
            v = rotation(float(s[3]), float(s[4]), float(s[5])) @ np.asarray(s[6:9], dtype=float)
            speed, climb = float(math.hypot(v[0], v[1])), float(-v[2])
        self._mav.vfr_hud_send(0.0, speed, heading, 0, -depth, climb)

    def _send_battery_status(self, t: VehicleTelemetry) -> None:
        current_ca = round(t.current * 100) if math.isfinite(t.current) else -1
        consumed_mah = round(t.consumed_charge / 3.6) if math.isfinite(t.consumed_charge) else -1
        self._mav.battery_status_send(
            0, self._d.MAV_BATTERY_FUNCTION_PROPULSION, self._d.MAV_BATTERY_TYPE_UNKNOWN, 32767,
            [65535] * 10, max(min(current_ca, 32767), -1), consumed_mah, -1, -1,
        )
        # mAh has a 3.6 A·s resolution; the criterion is compared in A·s, so send it exactly as well.
        self._mav.named_value_float_send(self._boot_ms(t), b"consumed", float(t.consumed_charge))

    def _send_actuator_output_status(self, t: VehicleTelemetry) -> None:
        if t.command is None:
            return
        values = [float(x) for x in t.command.thrust] + [0.0] * (32 - N_THRUSTERS)
        self._mav.actuator_output_status_send(self._usec(t), (1 << N_THRUSTERS) - 1, values)

    def _send_esc_status(self, t: VehicleTelemetry) -> None:
        for index in (0, 4):
            group = t.thrusters[index:index + 4]
            rpm = [round(s.rpm) if s is not None else 0 for s in group]
            current = [float(s.current) if s is not None else math.nan for s in group]
            self._mav.esc_status_send(index, self._usec(t), rpm, [math.nan] * 4, current)

    def _send_esc_info(self, t: VehicleTelemetry) -> None:
        d = self._d
        for index in (0, 4):
            group = t.thrusters[index:index + 4]
            online = 0
            flags, temps, errors = [], [], []
            for i, s in enumerate(group):
                unusable = (index + i + 1) in t.unusable_thrusters
                if s is not None and t.time - s.time <= SENSOR_STALE_AFTER:
                    online |= 1 << i
                f = esc_failure_flags(s.fault_flags, d) if s is not None else 0
                if unusable:
                    f |= d.ESC_FAILURE_GENERIC
                flags.append(f)
                temps.append(round(s.temperature * 100) if s is not None else 32767)
                errors.append(0)
            counter = max((s.counter for s in group if s is not None), default=0) & 0xFFFF
            self._mav.esc_info_send(index, self._usec(t), counter, N_THRUSTERS, d.ESC_CONNECTION_TYPE_CAN,
                                    online, flags, errors, temps)

    def _send_odometry(self, t: VehicleTelemetry) -> None:
        """ODOMETRY in the plan frame (MAV_FRAME_LOCAL_FRD: origin and x axis at the mission's playback
        start; z down), body velocities and rates (MAV_FRAME_BODY_FRD); covariances from the 1σ.
        Sent only once playback started (before it there is no plan frame)."""
        if t.estimate is None or t.plan_origin is None:
            return
        d = self._d
        x = relative_state(t.plan_origin, t.estimate.state)
        var = np.square(np.asarray(t.estimate.sigma, dtype=float))
        pose_cov = [0.0] * 21
        vel_cov = [0.0] * 21
        for k, j in enumerate(_COV_DIAGONAL):
            pose_cov[j] = float(var[k])
            vel_cov[j] = float(var[6 + k])
        self._mav.odometry_send(
            self._usec(t), d.MAV_FRAME_LOCAL_FRD, d.MAV_FRAME_BODY_FRD,
            float(x[0]), float(x[1]), float(x[2]), euler_to_quaternion(float(x[3]), float(x[4]), float(x[5])),
            float(x[6]), float(x[7]), float(x[8]), float(x[9]), float(x[10]), float(x[11]),
            pose_cov, vel_cov, 0, d.MAV_ESTIMATOR_TYPE_NAIVE, 0,
        )

    def _send_mission_current(self, t: VehicleTelemetry) -> None:
        d = self._d
        plan = self._plan()
        if plan is None:
            self._mav.mission_current_send(0, 65535, d.MISSION_STATE_NO_MISSION, 0)
            return
        seq, state, in_mission = self._mission_progress(t, plan)
        self._mav.mission_current_send(seq, plan.n_knots, state, in_mission)

    def _send_odin_plan_status(self, t: VehicleTelemetry) -> None:
        self.send_plan_status(self._d.ODIN_PLAN_STATUS_TRIGGER_PERIODIC)

    def _plan_id(self, plan: Plan) -> int:
        if self._plan_id_cache is None or self._plan_id_cache[0] is not plan:
            self._plan_id_cache = (plan, plan.plan_id)  # hashing 10 000 knots is not free: once per plan
        return self._plan_id_cache[1]

    def _mission_progress(self, t: VehicleTelemetry, plan: Plan) -> tuple[int, int, int]:
        """(knot being played, MISSION_STATE, mission_mode 1 in mission / 2 not) for ``plan``."""
        d = self._d
        mode = t.status.mode
        seq = 0
        if mode in (Mode.PLAYBACK, Mode.FAULT_HOLD, Mode.LINK_HOLD):
            seq = int(np.searchsorted(plan.knot_times, t.status.plan_progress, side="right")) - 1
            seq = min(max(seq, 0), plan.n_knots - 1)
            state = d.MISSION_STATE_ACTIVE if mode == Mode.PLAYBACK else d.MISSION_STATE_PAUSED
        elif mode in (Mode.PLAN_END_HOLD,):
            seq, state = plan.n_knots - 1, d.MISSION_STATE_COMPLETE
        else:
            state = d.MISSION_STATE_NOT_STARTED
        in_mission = 1 if mode in _ACTIVE_MODES or mode in (Mode.PLAN_END_HOLD, Mode.FAULT_HOLD,
                                                             Mode.LINK_HOLD) else 2
        return seq, state, in_mission


def euler_to_quaternion(phi: float, theta: float, psi: float) -> list[float]:
    """(w, x, y, z) of R = Rz(ψ) Ry(θ) Rx(φ)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


#: Diagonal positions in the 21-element upper-triangular 6x6 covariance of ODOMETRY.
_COV_DIAGONAL = (0, 6, 11, 15, 18, 20)

