"""MavlinkLink: the flight controller's ground link over MAVLink 2 / UDP (implements GroundLink).

Driven entirely by the control loop: :meth:`poll` drains the socket without blocking and runs every
protocol (commands, parameters, plan upload/download, signing checks, heartbeat), :meth:`publish`
streams telemetry. No thread, so no locks around the executor, the plan store or the parameters.
Everything runs on the vehicle clock passed to :meth:`poll` (simulated seconds in SITL lockstep,
monotonic seconds on hardware): stream rates, protocol timeouts, liveness. So in SITL the link
behaves the same at any speed-up, and a run is reproducible.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from odin_fc.ground_link import ParameterSource, VehicleTelemetry
from odin_fc.link.endpoints import open_endpoint
from odin_fc.link.plan_store import PendingSave, PlanStore
from odin_fc.link.plan_upload import PlanReceiver, UploadError
from odin_fc.link.signing import NEW_STREAM_WINDOW_S, LinkSigning, Verdict
from odin_fc.link.telemetry import DEFAULT_RATES, LinkCounters, TelemetryStreamer
from odin_fc.messages import CommandKind, CommandResult, Mode, OperatorCommand
from odin_fc.parameters import locked_when_armed
from odin_fc.plan import PlanError
from odin_fc.protocol.mavlink import dialect as load_dialect
from odin_fc.protocol.mavlink.plan_items import (
    CRITERION_CODES,
    PLAN_MISSION_TYPE,
    WirePlan,
    failed_mask,
    params_hash,
    plan_from_wire,
    wire_plan,
)

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "udpin:127.0.0.1:14550"
#: An executor command not answered within this many seconds is acknowledged as FAILED.
COMMAND_REPLY_TIMEOUT = 5.0
PARAMS_PER_POLL = 20
#: Fastest stream rate a ground station may ask for (Hz): the control tick.
MAX_STREAM_RATE_HZ = 50.0
SIGNING_REPORT_PERIOD = 10.0
# MAVLink FTP opcodes / error code used to refuse FTP (mavlink.io/en/services/ftp.html).
FTP_OP_ACK, FTP_OP_NAK, FTP_ERR_UNKNOWN_COMMAND = 128, 129, 7


@dataclass(frozen=True)
class LinkConfig:
    """Settings of the vehicle link (all have working defaults for SITL on loopback)."""

    endpoint: str = DEFAULT_ENDPOINT
    system_id: int = 1
    component_id: int = 1  # MAV_COMP_ID_AUTOPILOT1
    signing_key: bytes | None = None  # 32 bytes: accept only packets signed with it
    signing_state: Path | None = None  # file keeping the signing timestamp and streams (FC state dir)
    new_stream_window: float = NEW_STREAM_WINDOW_S  # s a new signed stream may lag the link's newest
    gcs_system_id: int = 255  # only this system's GCS heartbeats count as "ground heard" (0: any)
    window: int = 64  # plan knots requested ahead
    item_timeout: float = 0.25
    max_retries: int = 5
    rates: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES.items())
    # Lockstep (SITL): wait for an uploaded plan to be on disk within the tick, so the upload is
    # acknowledged at a defined vehicle time (the wall time a write takes must not change a run).
    # On hardware the write runs beside the control loop and is acknowledged when it is done.
    blocking_saves: bool = False

    def __post_init__(self) -> None:
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError(f"signing_key: expected 32 bytes, got {len(self.signing_key)}")
        if not 1 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("system_id/component_id: expected 1..255")
        if not 0 <= self.gcs_system_id <= 255:
            raise ValueError("gcs_system_id: expected 0..255")
        if not (math.isfinite(self.new_stream_window) and self.new_stream_window >= 0):
            raise ValueError("new_stream_window: expected a finite number >= 0")


@dataclass
class _Pending:
    op: OperatorCommand
    command: int
    system: int
    component: int
    asked: float


class MavlinkLink:
    """The vehicle end of the MAVLink link."""

    def __init__(
        self,
        plans: PlanStore,
        parameters: ParameterSource | None = None,
        config: LinkConfig | None = None,
        clock: Callable[[], float] | None = None,
        wall_clock: Callable[[], float] = time.time,
        endpoint_factory: Callable[..., Any] = open_endpoint,
    ) -> None:
        """``wall_clock`` (UTC seconds) drives the signing timestamps; ``endpoint_factory(spec,
        make_parser, clock)`` builds the endpoint (the fuzz bench feeds datagrams from memory)."""
        self.config = config or LinkConfig()
        self.plans = plans
        self.parameters = parameters
        self.counters = LinkCounters()
        self._now = 0.0
        # The vehicle clock by default: the time of the last poll() (one control tick).
        clock = clock if clock is not None else self._vehicle_time
        self._clock = clock
        self._d = load_dialect()
        self._endpoint = endpoint_factory(self.config.endpoint, self._make_parser, clock)
        self._mav = self._d.MAVLink(self._endpoint, self.config.system_id, self.config.component_id)
        # One signing state for the whole link (streams by sysid/compid/link id, not by address).
        self._signing: LinkSigning | None = None
        if self.config.signing_key is not None:
            self._signing = LinkSigning(self.config.signing_key, self.config.signing_state, wall_clock,
                                        self.config.new_stream_window)
            self._signing.setup_sender(self._mav)
        self._gcs_heard = -math.inf  # link clock of the last valid GCS heartbeat
        self._receiver = PlanReceiver(self._mav, clock, self._d, self.config.window,
                                      self.config.item_timeout, self.config.max_retries)
        self._telemetry = TelemetryStreamer(self._mav, self._d, self.counters, plans.current,
                                            dict(self.config.rates))
        self._pending: dict[int, _Pending] = {}
        self._param_queue: list[int] = []
        self._wire_cache: tuple[int, WirePlan] | None = None
        self._saving: tuple[PendingSave, int, int] | None = None
        self._signing_reported = (0, 0, 0)
        self._signing_report_at = clock()
        # Said to every ground station that connects (at start-up nobody is listening yet).
        self._greeting: list[tuple[int, str]] = []
        if plans.load_error:
            self._greeting.append((self._d.MAV_SEVERITY_ERROR, f"stored plan not loaded: {plans.load_error}"))

    # --- GroundLink ------------------------------------------------------------------------------

    @property
    def address(self) -> tuple[str, int]:
        """The (host, port) of the link's (first) transport."""
        return self._endpoint.address

    def _vehicle_time(self) -> float:
        return self._now

    def poll(self, now: float) -> list[OperatorCommand]:
        """Handle everything that arrived; return new operator commands for the executor."""
        self._now = now
        self._stamp_outgoing()
        commands: list[OperatorCommand] = []
        for parser, datagram in self._endpoint.receive():
            try:
                messages = parser.parse_buffer(datagram) or []
            except Exception:  # pymavlink raises assorted errors on garbage; never let them out
                self.counters.malformed += 1
                continue
            for msg in messages:
                if msg.get_type() == "BAD_DATA":
                    self.counters.malformed += 1
                    continue
                if not self._authentic(msg):
                    continue
                try:
                    self._handle(msg, commands)
                except Exception:
                    log.exception("error handling %s", msg.get_type())
                    self.counters.malformed += 1
        self._tick_upload()
        self._check_saving()
        self._send_params()
        self._expire_pending()
        self._report_signing()
        wall = self._clock()
        if self._endpoint.new_peer:
            self._endpoint.new_peer = False
            self._telemetry.send_heartbeat(wall)
            for severity, text in self._greeting:
                self._telemetry.statustext(severity, text)
        elif self._telemetry.heartbeat_due(wall):
            self._telemetry.send_heartbeat(wall)
        return commands

    def reply(self, command: OperatorCommand, result: CommandResult) -> None:
        """COMMAND_ACK for a command returned by :meth:`poll` (with a STATUSTEXT saying why on denial)."""
        pending = self._pending.pop(id(command), None)
        if pending is None:
            return
        d = self._d
        code = d.MAV_RESULT_ACCEPTED if result.accepted else d.MAV_RESULT_DENIED
        if not result.accepted:
            # The reason goes first, so the ground has it when the ack arrives.
            text = f"{command.kind.name.lower()} denied" + (f": {result.reason}" if result.reason else "")
            self._telemetry.statustext(d.MAV_SEVERITY_WARNING, text)
        self._mav.command_ack_send(pending.command, code, 0, 0, pending.system, pending.component)

    def publish(self, telemetry: VehicleTelemetry) -> None:
        """Stream the latest telemetry at the configured rates."""
        self._stamp_outgoing()
        self._telemetry.publish(telemetry, self._clock())

    def ground_silence(self) -> float:
        """Seconds (link clock) since a ground station's valid HEARTBEAT; inf if none ever came.

        Only a HEARTBEAT of MAV_TYPE_GCS from ``gcs_system_id`` (ArduPilot's SYSID_MYGCS rule),
        signed with the key when signing is on, counts: junk, or packets of any other kind, do not.
        """
        return self._clock() - self._gcs_heard

    @property
    def signing(self) -> LinkSigning | None:
        """The link's signing state (None: signing off)."""
        return self._signing

    def close(self) -> None:
        """Save the signing state, close the socket."""
        if self._signing is not None:
            self._signing.save()
        self._endpoint.close()

    # --- dispatch --------------------------------------------------------------------------------

    def _make_parser(self) -> Any:
        # One parser per peer address (framing state), without a key: signatures are checked by
        # the link's one LinkSigning (see _authentic), never per address.
        parser = self._d.MAVLink(None, self.config.system_id, self.config.component_id)
        parser.robust_parsing = True
        return parser

    def _stamp_outgoing(self) -> None:
        if self._signing is not None:
            self._signing.stamp_outgoing(self._mav)

    def _authentic(self, msg: Any) -> bool:
        """Signing (when on) accepts ``msg``; counts rejections by kind. Notes GCS heartbeats."""
        if self._signing is not None:
            verdict = self._signing.check(msg.get_msgbuf())
            if verdict is not Verdict.OK:
                c = self.counters
                if verdict is Verdict.UNSIGNED:
                    c.rejected_unsigned += 1
                elif verdict is Verdict.BAD_SIGNATURE:
                    c.rejected_bad_signature += 1
                else:
                    c.rejected_replay += 1
                return False
        if msg.get_type() == "HEARTBEAT" and msg.type == self._d.MAV_TYPE_GCS:
            wanted = self.config.gcs_system_id
            if wanted in (0, msg.get_srcSystem()):
                self._gcs_heard = self._clock()
        return True

    def _for_us(self, msg: Any) -> bool:
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        ok = system in (0, self.config.system_id) and component in (0, self.config.component_id)
        if not ok:
            self.counters.ignored_not_for_us += 1
        return ok

    def _handle(self, msg: Any, commands: list[OperatorCommand]) -> None:
        kind = msg.get_type()
        handler = self._handlers.get(kind)
        if handler is None or not self._for_us(msg):
            return
        handler(self, msg, commands)

    # --- commands --------------------------------------------------------------------------------

    def _on_command_long(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self._d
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
            self._mav.home_position_send(0, 0, 0, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
            result = d.MAV_RESULT_ACCEPTED
        elif cmd == d.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(msg.param1, msg.param2)
        elif cmd == d.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._send_message_interval(msg.param1)
        # MAV_CMD_INJECT_FAILURE is answered UNSUPPORTED: thruster faults are injected in the
        # simulator (sim_bridge.fault_endpoint), never by the flight controller (docs/mavlink.md).
        if kind is None:
            self._mav.command_ack_send(cmd, result, 0, 0, system, component)
            return
        for p in self._pending.values():
            if (p.command, p.system, p.component, p.op.kind) == (cmd, system, component, kind):
                return  # a retransmission of a command the executor has not answered yet
        op = OperatorCommand(time=self._now, kind=kind, source=f"mavlink:{system}/{component}")
        self._pending[id(op)] = _Pending(op, cmd, system, component, self._clock())
        commands.append(op)

    def _on_command_int(self, msg: Any, commands: list[OperatorCommand]) -> None:
        self._mav.command_ack_send(int(msg.command), self._d.MAV_RESULT_UNSUPPORTED, 0, 0,
                                   msg.get_srcSystem(), msg.get_srcComponent())

    def _expire_pending(self) -> None:
        now = self._clock()
        for key, p in list(self._pending.items()):
            if now - p.asked > COMMAND_REPLY_TIMEOUT:
                del self._pending[key]
                log.warning("executor did not answer %s within %.0f s", p.op.kind.name, COMMAND_REPLY_TIMEOUT)
                self._mav.command_ack_send(p.command, self._d.MAV_RESULT_FAILED, 0, 0, p.system, p.component)

    def _stream_of(self, message_id: float) -> str | None:
        """The telemetry stream named by a message id parameter (None: not one of ours)."""
        if not (math.isfinite(message_id) and message_id == int(message_id)):
            return None
        names = {getattr(self._d, f"MAVLINK_MSG_ID_{n}", -1): n for n in DEFAULT_RATES}
        return names.get(int(message_id))

    def _set_message_interval(self, message_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its default, else the interval."""
        d = self._d
        name = self._stream_of(message_id)
        if name is None:
            return d.MAV_RESULT_DENIED if message_id == 0 else d.MAV_RESULT_UNSUPPORTED  # HEARTBEAT is 1 Hz
        rates = self._telemetry.rates
        if interval_us == -1:
            rates[name] = 0.0
        elif interval_us == 0:
            rates[name] = dict(self.config.rates).get(name, DEFAULT_RATES[name])
        elif math.isfinite(interval_us) and interval_us > 0:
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
            self._telemetry.rates[name] = rate

    def _send_message_interval(self, message_id: float) -> int:
        """MAV_CMD_GET_MESSAGE_INTERVAL: MESSAGE_INTERVAL (interval µs, -1 = not sent)."""
        name = self._stream_of(message_id)
        if name is None:
            return self._d.MAV_RESULT_UNSUPPORTED
        rate = self._telemetry.rates.get(name, 0.0)
        self._mav.message_interval_send(int(message_id), round(1e6 / rate) if rate > 0 else -1)
        return self._d.MAV_RESULT_ACCEPTED

    def _send_autopilot_version(self) -> None:
        d = self._d
        caps = (d.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | d.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | d.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
        self._mav.autopilot_version_send(caps, 0x00010000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)

    # --- parameters ------------------------------------------------------------------------------

    def _param_names(self) -> list[str]:
        return self.parameters.names() if self.parameters is not None else []

    def _send_param(self, index: int, names: list[str]) -> None:
        assert self.parameters is not None
        name = names[index]
        self._mav.param_value_send(name.encode("ascii"), float(self.parameters.get(name)),
                                   self._d.MAV_PARAM_TYPE_REAL32, len(names), index)

    def _on_param_request_list(self, msg: Any, commands: list[OperatorCommand]) -> None:
        self._param_queue = list(range(len(self._param_names())))

    def _on_param_request_read(self, msg: Any, commands: list[OperatorCommand]) -> None:
        names = self._param_names()
        index = int(msg.param_index)
        if index < 0:
            name = _text(msg.param_id)
            if name not in names:
                return
            index = names.index(name)
        if 0 <= index < len(names):
            self._send_param(index, names)

    def _on_param_set(self, msg: Any, commands: list[OperatorCommand]) -> None:
        names = self._param_names()
        name = _text(msg.param_id)
        if name not in names or self.parameters is None:
            self._telemetry.statustext(self._d.MAV_SEVERITY_WARNING, f"param set: unknown parameter {name}")
            return
        latest = self._telemetry.latest
        mode = latest.status.mode if latest is not None else Mode.DISARMED
        if locked_when_armed(name) and mode not in (Mode.DISARMED, Mode.ABORT):
            self._telemetry.statustext(
                self._d.MAV_SEVERITY_WARNING,
                f"param set refused: {name} cannot change while armed ({mode.name}); disarm first")
            self._send_param(names.index(name), names)
            return
        try:
            self.parameters.set(name, float(msg.param_value))
        except (ValueError, KeyError) as exc:
            self._telemetry.statustext(self._d.MAV_SEVERITY_WARNING, f"param set rejected: {exc}")
        # Always answer with the value now in force, so the ground sees whether it took.
        self._send_param(names.index(name), names)

    def _send_params(self) -> None:
        if not self._param_queue:
            return
        names = self._param_names()
        batch, self._param_queue = self._param_queue[:PARAMS_PER_POLL], self._param_queue[PARAMS_PER_POLL:]
        for index in batch:
            if index < len(names):
                self._send_param(index, names)

    # --- plan upload / download (mission protocol) -----------------------------------------------

    def _mission_ack(self, system: int, component: int, result: int,
                     mission_type: int = PLAN_MISSION_TYPE) -> None:
        self._mav.mission_ack_send(system, component, result, mission_type)
        if mission_type == PLAN_MISSION_TYPE:
            # Our common.xml has no MISSION_ACK.opaque_id: the plan now in force follows at once.
            self._telemetry.send_plan_status(self._d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK,
                                             (system, component), result)

    def _on_mission_count(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self._d
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.mission_type != PLAN_MISSION_TYPE:
            self._mission_ack(system, component, d.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        latest = self._telemetry.latest
        if latest is not None and latest.status.mode == Mode.PLAYBACK:
            self._telemetry.statustext(d.MAV_SEVERITY_WARNING, "plan upload refused: playback running")
            self._mission_ack(system, component, d.MAV_MISSION_DENIED)
            return
        saving = self._saving
        if saving is not None and (saving[1], saving[2]) == (system, component) \
                and saving[0].plan.n_knots == msg.count:
            return  # complete and being written (the ground re-sent its count): the ack follows
        partner = self._receiver.partner()
        if partner is not None and partner != (system, component):
            # One upload at a time: a second ground station is told so instead of replacing the
            # running transfer (two uploaders replacing each other would livelock).
            self._telemetry.statustext(
                d.MAV_SEVERITY_WARNING,
                f"plan upload refused: busy with an upload from {partner[0]}/{partner[1]}")
            self._mission_ack(system, component, d.MAV_MISSION_DENIED)
            return
        try:
            self._receiver.start(system, component, int(msg.count))
        except UploadError as exc:
            self._upload_failed(system, component, exc)

    def _on_odin_plan_item(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if self._already_have(msg, system, component):
            return
        try:
            wire = self._receiver.on_item(msg, system, component)
        except UploadError as exc:
            self._upload_failed(system, component, exc)
            return
        if wire is not None:
            self._store_upload(system, component, wire)

    def _already_have(self, msg: Any, system: int, component: int) -> bool:
        """First item of a transfer names a plan already on board or being written: end it early.

        (Typically our MISSION_ACK was lost and the ground uploads again.) The identity comes with
        the items, so this is decided at the first item rather than at MISSION_COUNT.
        """
        r = self._receiver
        if r.partner() != (system, component) or r.plan_id is not None:
            return False
        if msg.mission_type != PLAN_MISSION_TYPE:
            return False
        if self._saving is not None and self._saving[0].plan.plan_id == msg.plan_id:
            r.cancel()  # the ack follows when it is on disk
            return True
        stored = self._stored_wire()
        if stored is not None and stored.plan_id == msg.plan_id and stored.n_knots == r.count \
                and _item_matches(msg, stored):
            r.cancel()
            self._telemetry.last_upload_result = self._d.MAV_MISSION_ACCEPTED
            self._mission_ack(system, component, self._d.MAV_MISSION_ACCEPTED)
            return True
        return False

    def _store_upload(self, system: int, component: int, wire: WirePlan) -> None:
        d = self._d
        if wire.params_hash == 0:
            # 0 would mean "no parameters named" and skip the check that the plan was computed
            # for this vehicle's parameters: over the link every plan must name them.
            tag = params_hash(self.plans.params.sha256)
            self._upload_failed(system, component, UploadError(
                d.MAV_MISSION_DENIED, "plan rejected: params_hash 0 (the plan must name the vehicle "
                f"parameters it was computed for; this vehicle's tag is {tag:#010x})"))
            return
        plan = plan_from_wire(wire, self.plans.params, note=f"uploaded over MAVLink by {system}/{component}")
        if self._saving is not None:
            self._saving[0].wait()  # rare: two uploads back to back; keep the writes in order
            self._check_saving()
        try:
            job = self.plans.replace_in_background(plan)
        except PlanError as exc:
            result = d.MAV_MISSION_DENIED if "params_sha256" in str(exc) else d.MAV_MISSION_INVALID
            self._upload_failed(system, component, UploadError(result, f"plan rejected: {exc}"))
            return
        self._saving = (job, system, component)
        self._check_saving()

    def _check_saving(self) -> None:
        """Acknowledge the upload whose plan finished writing (ACCEPTED only once it is on disk)."""
        if self._saving is None:
            return
        if self.config.blocking_saves:
            self._saving[0].wait()
        if not self._saving[0].done():
            return
        job, system, component = self._saving
        self._saving = None
        d = self._d
        if job.error is not None:
            self._upload_failed(system, component,
                                UploadError(d.MAV_MISSION_ERROR, f"plan not saved: {job.error}"))
            return
        plan = job.plan
        self._telemetry.statustext(
            d.MAV_SEVERITY_INFO,
            f"plan {plan.plan_id:08x} stored: {plan.n_knots} knots, {plan.duration:.1f} s",
        )
        self._telemetry.last_upload_result = d.MAV_MISSION_ACCEPTED
        self._mission_ack(system, component, d.MAV_MISSION_ACCEPTED)

    def _upload_failed(self, system: int, component: int, exc: UploadError) -> None:
        self.counters.uploads_failed += 1
        self._telemetry.last_upload_result = exc.result
        self._telemetry.statustext(self._d.MAV_SEVERITY_WARNING, exc.reason)  # before the ack: see reply()
        self._mission_ack(system, component, exc.result)

    def _tick_upload(self) -> None:
        partner = self._receiver.partner()
        try:
            self._receiver.tick()
        except UploadError as exc:
            if partner is not None:
                self._upload_failed(*partner, exc)

    def _on_mission_ack(self, msg: Any, commands: list[OperatorCommand]) -> None:
        # During an upload, any MISSION_ACK from the uploader ends it (the spec's cancel is
        # MAV_MISSION_OPERATION_CANCELLED); the stored plan is untouched.
        partner = self._receiver.partner()
        if msg.mission_type == PLAN_MISSION_TYPE and partner == (msg.get_srcSystem(), msg.get_srcComponent()):
            self._receiver.cancel()
            self._telemetry.statustext(self._d.MAV_SEVERITY_INFO, "plan upload cancelled; previous plan kept")

    def _on_mission_request_list(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        wire = self._stored_wire() if msg.mission_type == PLAN_MISSION_TYPE else None
        count = 0 if wire is None else wire.n_knots
        self._mav.mission_count_send(system, component, count, msg.mission_type)
        if msg.mission_type == PLAN_MISSION_TYPE:
            # No MISSION_COUNT.opaque_id in our common.xml: the identity to check follows at once.
            self._telemetry.send_plan_status(self._d.ODIN_PLAN_STATUS_TRIGGER_MISSION_COUNT,
                                             (system, component))

    def _on_mission_request_int(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        wire = self._stored_wire() if msg.mission_type == PLAN_MISSION_TYPE else None
        seq = int(msg.seq)
        if wire is None or not 0 <= seq < wire.n_knots:
            self._mission_ack(system, component, self._d.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        self._mav.odin_plan_item_send(
            system, component, seq, PLAN_MISSION_TYPE, wire.plan_id, float(wire.times[seq]),
            [float(x) for x in wire.thrusts[seq]], wire.failed_mask, CRITERION_CODES[wire.criterion],
            wire.params_hash,
        )

    def _on_mission_clear_all(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self._d
        # Clearing the thrust plan over the link is not offered: a new upload replaces it.
        ours = msg.mission_type == PLAN_MISSION_TYPE
        result = d.MAV_MISSION_UNSUPPORTED if ours else d.MAV_MISSION_ACCEPTED
        self._mission_ack(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type)

    def _stored_wire(self) -> WirePlan | None:
        plan = self.plans.current()
        if plan is None:
            return None
        if self._wire_cache is None or self._wire_cache[0] != id(plan):
            self._wire_cache = (id(plan), wire_plan(plan))
        return self._wire_cache[1]

    def _report_signing(self) -> None:
        now = self._clock()
        c = self.counters
        counts = (c.rejected_unsigned, c.rejected_bad_signature, c.rejected_replay)
        if counts != self._signing_reported and now - self._signing_report_at >= SIGNING_REPORT_PERIOD:
            self._signing_reported, self._signing_report_at = counts, now
            self._telemetry.statustext(
                self._d.MAV_SEVERITY_WARNING,
                f"signing: rejected {counts[0]} unsigned, {counts[1]} badly signed, "
                f"{counts[2]} replayed packets",
            )

    # --- MAVLink FTP: not offered ------------------------------------------------------------

    def _on_file_transfer_protocol(self, msg: Any, commands: list[OperatorCommand]) -> None:
        # Answer every FTP request with NAK "unknown command" rather than silence: MAVProxy then
        # falls back to PARAM_REQUEST_LIST at once instead of waiting for its FTP timeout.
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", payload)
        if opcode in (FTP_OP_ACK, FTP_OP_NAK):
            return
        reply = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes([FTP_ERR_UNKNOWN_COMMAND])
        self._mav.file_transfer_protocol_send(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                              list(reply.ljust(251, b"\0")))

    _handlers: ClassVar[dict[str, Callable[[MavlinkLink, Any, list[OperatorCommand]], None]]] = {
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_COUNT": _on_mission_count,
        "ODIN_PLAN_ITEM": _on_odin_plan_item,
        "MISSION_ACK": _on_mission_ack,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_REQUEST_INT": _on_mission_request_int,
        "MISSION_REQUEST": _on_mission_request_int,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer_protocol,
        "REQUEST_DATA_STREAM": _on_request_data_stream,
    }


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


def _item_matches(msg: Any, wire: WirePlan) -> bool:
    """An ODIN_PLAN_ITEM agrees with the stored plan in everything it carries (not just plan_id)."""
    seq = int(msg.seq)
    if not 0 <= seq < wire.n_knots:
        return False
    thrust = np.asarray(list(msg.thrust), dtype=np.float32).astype(np.float64)
    return (
        CRITERION_CODES[wire.criterion] == msg.criterion
        and wire.params_hash == msg.params_hash
        and failed_mask(wire.failed) == msg.failed_mask
        and float(np.float32(wire.times[seq])) == float(np.float32(msg.time))
        and thrust.shape == (wire.thrusts.shape[1],)
        and bool(np.array_equal(thrust, wire.thrusts[seq]))
    )


def _text(value: Any) -> str:
    """A MAVLink char[] field as str (pymavlink gives str, or bytes for undecodable content)."""
    if isinstance(value, bytes):
        value = value.decode("ascii", "replace")
    return str(value).rstrip("\x00")

