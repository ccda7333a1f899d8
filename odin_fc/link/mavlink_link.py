"""MavlinkLink: the flight controller's ground link over MAVLink 2 / UDP (implements GroundLink).

Driven entirely by the control loop: :meth:`poll` drains the socket without blocking and runs every
protocol, :meth:`publish` streams telemetry. No thread, so no locks around the executor, the plan
store or the parameters. Everything runs on the vehicle clock passed to :meth:`poll` (simulated
seconds in SITL lockstep, monotonic seconds on hardware): stream rates, protocol timeouts,
liveness. So in SITL the link behaves the same at any speed-up, and a run is reproducible.

One handler per protocol, as ArduPilot's GCS_MAVLink splits them: commands
(:mod:`odin_fc.link.command_handler`), parameters (:mod:`odin_fc.link.param_handler`), the mission
protocol for plans (:mod:`odin_fc.link.mission_handler`), signing (:mod:`odin_fc.link.signing_handler`).
This module owns the socket, the GCS heartbeat rule, dispatch and the vehicle heartbeat.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from odin_fc.ground_link import ParameterSource, VehicleTelemetry
from odin_fc.link.command_handler import CommandHandler
from odin_fc.link.context import Handler, LinkContext
from odin_fc.link.endpoints import open_endpoint
from odin_fc.link.mission_handler import MissionHandler
from odin_fc.link.param_handler import ParamHandler
from odin_fc.link.plan_store import PlanStore
from odin_fc.link.plan_upload import PlanReceiver
from odin_fc.link.signing import NEW_STREAM_WINDOW_S, LinkSigning
from odin_fc.link.signing_handler import SigningHandler
from odin_fc.link.telemetry import DEFAULT_RATES, LinkCounters, TelemetryStreamer
from odin_fc.messages import CommandResult, OperatorCommand
from odin_fc.protocol.mavlink import dialect as load_dialect

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "udpin:127.0.0.1:14550"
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
        self.config = cfg = config or LinkConfig()
        self.plans = plans
        self.parameters = parameters
        self.counters = LinkCounters()
        self._now = 0.0
        # The vehicle clock by default: the time of the last poll() (one control tick).
        clock = clock if clock is not None else self._vehicle_time
        self._clock = clock
        self._d = load_dialect()
        self._endpoint = endpoint_factory(cfg.endpoint, self._make_parser, clock)
        self._mav = self._d.MAVLink(self._endpoint, cfg.system_id, cfg.component_id)
        self._telemetry = TelemetryStreamer(self._mav, self._d, self.counters, plans.current, dict(cfg.rates))
        ctx = LinkContext(self._mav, self._d, self._telemetry, self.counters, clock, self._vehicle_time)
        self._signing = SigningHandler(ctx, cfg.signing_key, cfg.signing_state, wall_clock,
                                       cfg.new_stream_window)
        self._gcs_heard = -math.inf  # link clock of the last valid GCS heartbeat
        receiver = PlanReceiver(self._mav, clock, self._d, cfg.window, cfg.item_timeout, cfg.max_retries)
        self._commands = CommandHandler(ctx, dict(cfg.rates))
        self._params = ParamHandler(ctx, parameters)
        self._mission = MissionHandler(ctx, plans, receiver, cfg.blocking_saves)
        self._handlers: dict[str, Handler] = {
            **self._commands.handlers(), **self._params.handlers(), **self._mission.handlers(),
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
        }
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
        self._signing.stamp_outgoing()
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
                if hasattr(parser, "trusted"):
                    parser.trusted = True  # this peer speaks for a ground station (udp.DatagramParser)
                try:
                    self._handle(msg, commands)
                except Exception:
                    log.exception("error handling %s", msg.get_type())
                    self.counters.malformed += 1
        self._mission.tick()
        self._params.tick()
        self._commands.tick()
        self._signing.tick()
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
        self._commands.reply(command, result)

    def publish(self, telemetry: VehicleTelemetry) -> None:
        """Stream the latest telemetry at the configured rates."""
        self._signing.stamp_outgoing()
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
        return self._signing.signing

    def close(self) -> None:
        """Save the signing state, close the socket."""
        self._signing.close()
        self._endpoint.close()

    # --- dispatch --------------------------------------------------------------------------------

    def _make_parser(self) -> Any:
        # One parser per peer address (framing state), without a key: signatures are checked by
        # the link's one LinkSigning (see _authentic), never per address.
        parser = self._d.MAVLink(None, self.config.system_id, self.config.component_id)
        parser.robust_parsing = True
        return parser

    def _authentic(self, msg: Any) -> bool:
        """Signing (when on) accepts ``msg``. Notes GCS heartbeats."""
        if not self._signing.accepts(msg):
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
        handler = self._handlers.get(msg.get_type())
        if handler is None or not self._for_us(msg):
            return
        handler(msg, commands)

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
