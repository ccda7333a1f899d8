"""The command protocol (COMMAND_LONG / COMMAND_INT / COMMAND_ACK) and stream-rate requests.

Operator commands (arm, disarm, start, abort, resume) go to the executor and are acknowledged when
it answers (:meth:`CommandHandler.reply`), FAILED if it does not within
:data:`COMMAND_REPLY_TIMEOUT`; queries (AUTOPILOT_VERSION, home, message intervals) are answered here.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

from odin_fc.link.context import Handler, LinkContext
from odin_fc.link.telemetry import DEFAULT_RATES
from odin_fc.messages import CommandKind, CommandResult, OperatorCommand
from odin_fc.protocol.modes import Mode

log = logging.getLogger(__name__)

#: An executor command not answered within this many seconds is acknowledged as FAILED.
COMMAND_REPLY_TIMEOUT = 5.0
#: Fastest stream rate a ground station may ask for (Hz): the control tick.
MAX_STREAM_RATE_HZ = 50.0
#: Longest interval (µs) SET_MESSAGE_INTERVAL may ask for: MESSAGE_INTERVAL.interval_us is an
#: int32, so a longer one could not be reported back (GET_MESSAGE_INTERVAL would fail to pack).
MAX_INTERVAL_US = 2**31 - 1

#: MAV_DATA_STREAM groups -> our telemetry streams (ArduPilot's grouping, where one exists).
_DATA_STREAMS: dict[int, tuple[str, ...]] = {
    0: tuple(DEFAULT_RATES),  # ALL
    1: ("SCALED_PRESSURE",),  # RAW_SENSORS
    2: ("SYS_STATUS", "BATTERY_STATUS", "MISSION_CURRENT", "ODIN_PLAN_STATUS"),  # EXTENDED_STATUS
    3: ("ACTUATOR_OUTPUT_STATUS", "ESC_STATUS", "ESC_INFO"),  # RC_CHANNELS (ArduPilot: SERVO_OUTPUT_RAW)
    6: ("LOCAL_POSITION_NED", "ODOMETRY"),  # POSITION
    10: ("ATTITUDE",),  # EXTRA1
    11: ("VFR_HUD",),  # EXTRA2
}


@dataclass
class _Pending:
    op: OperatorCommand
    command: int
    system: int
    component: int
    asked: float


class CommandHandler:
    """COMMAND_LONG, COMMAND_INT and REQUEST_DATA_STREAM; acks for the executor's answers."""

    def __init__(self, ctx: LinkContext, default_rates: dict[str, float]) -> None:
        self.ctx = ctx
        self.default_rates = default_rates  # the configured rates, restored by interval 0
        self._pending: dict[int, _Pending] = {}

    def handlers(self) -> dict[str, Handler]:
        """The messages this protocol answers."""
        return {"COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
                "REQUEST_DATA_STREAM": self._on_request_data_stream}

    def tick(self) -> None:
        """Acknowledge as FAILED the commands the executor did not answer in time."""
        now, failed = self.ctx.clock(), self.ctx.d.MAV_RESULT_FAILED
        for key, p in list(self._pending.items()):
            if now - p.asked > COMMAND_REPLY_TIMEOUT:
                del self._pending[key]
                log.warning("executor did not answer %s within %.0f s", p.op.kind.name, COMMAND_REPLY_TIMEOUT)
                self.ctx.mav.command_ack_send(p.command, failed, 0, 0, p.system, p.component)

    def reply(self, command: OperatorCommand, result: CommandResult) -> None:
        """COMMAND_ACK for a command returned by a poll (with a STATUSTEXT saying why on denial)."""
        pending = self._pending.pop(id(command), None)
        if pending is None:
            return
        d = self.ctx.d
        code = d.MAV_RESULT_ACCEPTED if result.accepted else d.MAV_RESULT_DENIED
        if not result.accepted:
            # The reason goes first, so the ground has it when the ack arrives.
            text = f"{command.kind.name.lower()} denied" + (f": {result.reason}" if result.reason else "")
            self.ctx.statustext(d.MAV_SEVERITY_WARNING, text)
        self.ctx.mav.command_ack_send(pending.command, code, 0, 0, pending.system, pending.component)

    def _on_command_long(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d, mav = self.ctx.d, self.ctx.mav
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        cmd = int(msg.command)
        kind: CommandKind | None = None
        result = d.MAV_RESULT_UNSUPPORTED
        if cmd == d.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                kind = CommandKind.ARM
            elif msg.param1 == 0.0:
                kind = CommandKind.DISARM
            else:
                result = d.MAV_RESULT_DENIED
        elif cmd == d.MAV_CMD_MISSION_START:
            kind = CommandKind.START_MISSION
        elif cmd == d.MAV_CMD_DO_FLIGHTTERMINATION:
            # Abort: thrusters to zero, the vehicle surfaces by its own buoyancy (irreversible for
            # this dive, like flight termination). param1 <= 0.5 would mean "do not terminate".
            if msg.param1 > 0.5:
                kind = CommandKind.ABORT
            else:
                result = d.MAV_RESULT_DENIED
        elif cmd == d.MAV_CMD_DO_PAUSE_CONTINUE:
            if msg.param1 == 1.0:
                kind = CommandKind.RESUME_PLAYBACK
        elif cmd == d.MAV_CMD_DO_SET_MODE:
            # What pymavlink's set_mode (MAVProxy's "mode") sends: param1 the base-mode flags,
            # param2 the custom mode. Only SURFACE may be asked for; the vehicle chooses its
            # other modes itself. Float comparisons: NaN or inf never reach int().
            custom = msg.param1 == float(d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) or \
                msg.param1 == float(d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_SAFETY_ARMED)
            if custom and msg.param2 == float(Mode.SURFACE):
                kind = CommandKind.SURFACE
            else:
                result = d.MAV_RESULT_DENIED
        elif cmd in (d.MAV_CMD_REQUEST_MESSAGE, d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            # param1 is a float from anyone: inf/nan must not reach int() (found by the fuzz bench).
            wants_version = cmd == d.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES or \
                msg.param1 == float(d.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            if wants_version:
                self._send_autopilot_version()
                result = d.MAV_RESULT_ACCEPTED
        elif cmd == d.MAV_CMD_GET_HOME_POSITION:
            # No GNSS under water: latitude/longitude 0; x, y, z = 0 is the estimator frame's
            # origin at the surface. Without an answer MAVProxy asks again every 2 s for ever.
            mav.home_position_send(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
            result = d.MAV_RESULT_ACCEPTED
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(msg.param1, msg.param2)
        elif cmd == d.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._send_message_interval(msg.param1)
        # MAV_CMD_INJECT_FAILURE is answered UNSUPPORTED: thruster faults are injected in the
        # simulator (sim_bridge.fault_endpoint), never by the flight controller (docs/mavlink.md).
        if kind is None:
            mav.command_ack_send(cmd, result, 0, 0, system, component)
            return
        for p in self._pending.values():
            if (p.command, p.system, p.component, p.op.kind) == (cmd, system, component, kind):
                return  # a retransmission of a command the executor has not answered yet
        op = OperatorCommand(time=self.ctx.vehicle_time(), kind=kind, source=f"mavlink:{system}/{component}")
        self._pending[id(op)] = _Pending(op, cmd, system, component, self.ctx.clock())
        commands.append(op)

    def _on_command_int(self, msg: Any, commands: list[OperatorCommand]) -> None:
        self.ctx.mav.command_ack_send(int(msg.command), self.ctx.d.MAV_RESULT_UNSUPPORTED, 0, 0,
                                      msg.get_srcSystem(), msg.get_srcComponent())

    def _stream_of(self, message_id: float) -> str | None:
        """The telemetry stream named by a message id parameter (None: not one of ours)."""
        if not (math.isfinite(message_id) and message_id == int(message_id)):
            return None
        names = {getattr(self.ctx.d, f"MAVLINK_MSG_ID_{n}", -1): n for n in DEFAULT_RATES}
        return names.get(int(message_id))

    def _set_message_interval(self, message_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its default, else the interval."""
        d = self.ctx.d
        name = self._stream_of(message_id)
        if name is None:
            return d.MAV_RESULT_DENIED if message_id == 0 else d.MAV_RESULT_UNSUPPORTED  # HEARTBEAT is 1 Hz
        rates = self.ctx.telemetry.rates
        if interval_us == -1:
            rates[name] = 0.0
        elif interval_us == 0:
            rates[name] = self.default_rates.get(name, DEFAULT_RATES[name])
        elif math.isfinite(interval_us) and 0 < interval_us <= MAX_INTERVAL_US:
            rates[name] = min(1e6 / interval_us, MAX_STREAM_RATE_HZ)  # no faster than the control tick
        else:
            return d.MAV_RESULT_DENIED
        return d.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg: Any, commands: list[OperatorCommand]) -> None:
        """REQUEST_DATA_STREAM (MAVProxy's ``streamrate``): a group of streams at one rate, as ArduPilot."""
        names = _DATA_STREAMS.get(int(msg.req_stream_id))
        if names is None:
            return
        rate = min(float(msg.req_message_rate), MAX_STREAM_RATE_HZ) if msg.start_stop else 0.0
        if msg.start_stop and rate <= 0:
            return  # start with rate 0: nothing sensible to do
        for name in names:
            self.ctx.telemetry.rates[name] = rate

    def _send_message_interval(self, message_id: float) -> int:
        """MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL (interval µs, -1 = not sent)."""
        name = self._stream_of(message_id)
        if name is None:
            return self.ctx.d.MAV_RESULT_UNSUPPORTED
        rate = self.ctx.telemetry.rates.get(name, 0.0)
        interval = min(round(1e6 / rate), MAX_INTERVAL_US) if rate > 0 else -1
        self.ctx.mav.message_interval_send(int(message_id), interval)
        return self.ctx.d.MAV_RESULT_ACCEPTED

    def _send_autopilot_version(self) -> None:
        d = self.ctx.d
        caps = (d.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | d.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        self.ctx.mav.autopilot_version_send(caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
