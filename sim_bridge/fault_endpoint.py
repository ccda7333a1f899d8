"""The simulator's own MAVLink component: thruster fault injection with MAV_CMD_INJECT_FAILURE.

The simulator is what fails thrusters in SITL, and the flight controller must not know about it,
so the simulator listens on its own UDP port (default 127.0.0.1:14560, system 1, component 25 =
MAV_COMP_ID_USER1) for COMMAND_LONG MAV_CMD_INJECT_FAILURE and applies it through
:class:`sim_bridge.faults.FaultInjector`:

=====================  ===============  =========================================================
param2 FAILURE_TYPE_*  simulator fault  parameters
=====================  ===============  =========================================================
OK (0)                 cleared
OFF (1)                dead
STUCK (2)              stuck            param4 = the thrust it is stuck at (N, default 0)
WRONG (4)              phantom          param4 = gain (default 0.8 when 0), param5 = bias (N)
SLOW (5)               weak             param4 = gain in (0, 1) (default 0.5 otherwise)
DELAYED (6)            silent           (no status frames; the thrust itself is right)
INTERMITTENT (7)       silent
GARBAGE (3)            unsupported
=====================  ===============  =========================================================

param1 must be FAILURE_UNIT_SYSTEM_MOTOR (101); param3 is the thruster 1..8 (0 = all eight).
Answers COMMAND_ACK (ACCEPTED, DENIED for bad values, UNSUPPORTED otherwise) plus a STATUSTEXT.

With a gated clock (``odin-sim vehicle --clock gated``) the same component serves the lockstep with
the ground station: ``ODIN_SIM_STEP`` grants vehicle time, ``ODIN_SIM_CLOCK`` says where the clock
stopped (sim_bridge.clock.ClockGate, docs/sitl.md).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any, Protocol

from odin_fc.link.udp import UdpEndpoint
from odin_fc.model.params import N_THRUSTERS
from odin_fc.protocol.mavlink import dialect as load_dialect
from sim_bridge.clock import ClockGate, ClockReport
from sim_bridge.faults import FaultError, FaultSpec

log = logging.getLogger(__name__)

DEFAULT_FAULT_ENDPOINT = "udpin:127.0.0.1:14560"
FAULT_COMPONENT_ID = 25  # MAV_COMP_ID_USER1
FAILURE_UNIT_SYSTEM_MOTOR = 101


class FaultSink(Protocol):
    """What the endpoint needs of the simulator (sim_bridge.faults.FaultInjector has it)."""

    def inject(self, thruster: int, spec: FaultSpec) -> None: ...

    def clear(self, thruster: int) -> None: ...


def fault_for(failure_type: int, param4: float, param5: float) -> FaultSpec | None:
    """The simulator fault of a FAILURE_TYPE (None = clear); ValueError if it has no equivalent."""
    if failure_type == 0:
        return None
    if failure_type == 1:
        return FaultSpec.dead()
    if failure_type == 2:
        return FaultSpec.stuck(param4)
    if failure_type == 4:
        return FaultSpec.phantom(param4 if param4 > 0 else 0.8, param5)
    if failure_type == 5:
        return FaultSpec.weak(param4 if 0 < param4 < 1 else 0.5)
    if failure_type in (6, 7):
        return FaultSpec.silent()
    raise ValueError(f"FAILURE_TYPE {failure_type} has no simulator equivalent")


def _whole(value: float) -> int | None:
    """``value`` as an int when it is a finite whole number, else None."""
    return int(value) if math.isfinite(value) and value == int(value) else None


class FaultEndpoint:
    """Serves MAV_CMD_INJECT_FAILURE on a UDP port in a background thread; a context manager."""

    def __init__(self, faults: FaultSink, endpoint: str = DEFAULT_FAULT_ENDPOINT, system_id: int = 1,
                 component_id: int = FAULT_COMPONENT_ID) -> None:
        self.faults = faults
        self.system_id = system_id
        self.component_id = component_id
        self._d = load_dialect()
        # Every ground station heard gets the clock reports for as long as the run lasts (a gated
        # clock may stand still for minutes while the ground station solves a replan).
        self._endpoint = UdpEndpoint(endpoint, self._make_parser, peer_timeout=math.inf)
        self._mav = self._d.MAVLink(self._endpoint, system_id, component_id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fault-endpoint", daemon=True)
        self._last_heartbeat = 0.0
        self._send_lock = threading.Lock()  # the simulator thread reports the clock through the same MAVLink
        self.applied: list[tuple[int, FaultSpec | None]] = []
        self.gate: ClockGate | None = None  # set for a gated clock: ODIN_SIM_STEP grants go there

    def send_clock(self, report: ClockReport) -> None:
        """ODIN_SIM_CLOCK to every peer (the gate calls this each time the clock stops)."""
        with self._send_lock:
            self._mav.odin_sim_clock_send(report.seq, report.time_us, report.tick, report.state,
                                          report.fc_mode)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._endpoint.address

    def _make_parser(self) -> Any:
        parser = self._d.MAVLink(None, self.system_id, self.component_id)
        parser.robust_parsing = True
        return parser

    def start(self) -> FaultEndpoint:
        """Serve in a background thread."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the socket."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._endpoint.close()

    def __enter__(self) -> FaultEndpoint:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if now - self._last_heartbeat >= 1.0:
                d = self._d
                with self._send_lock:
                    self._mav.heartbeat_send(d.MAV_TYPE_GENERIC, d.MAV_AUTOPILOT_INVALID, 0, 0,
                                             d.MAV_STATE_ACTIVE)
                self._last_heartbeat = now
            try:
                received = self._endpoint.receive() if self._endpoint.wait(0.1) else []
            except OSError:
                continue
            if self._endpoint.new_peer:
                self._endpoint.new_peer = False
                self._last_heartbeat = 0.0  # greet a new ground station at once
            for parser, data in received:
                self._handle_datagram(parser, data)

    def _handle_datagram(self, parser: Any, data: bytes) -> None:
        try:
            messages = parser.parse_buffer(data) or []
        except Exception:  # garbage must never stop the simulator
            return
        for msg in messages:
            if msg.get_type() == "ODIN_SIM_STEP":
                self._on_step(msg)
            elif msg.get_type() == "COMMAND_LONG":
                try:
                    self._on_command(msg)
                except Exception:
                    log.exception("fault endpoint: error handling a command")

    def _on_step(self, msg: Any) -> None:
        if self.gate is None or msg.target_system not in (0, self.system_id) \
                or msg.target_component not in (0, self.component_id):
            return
        pause = bool(msg.flags & self._d.ODIN_SIM_STEP_PAUSE_ON_MODE_CHANGE)
        self.gate.grant(int(msg.seq), int(msg.time_usec), pause)

    def _on_command(self, msg: Any) -> None:
        d = self._d
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, self.component_id):
            return
        result, text = d.MAV_RESULT_UNSUPPORTED, ""
        if msg.command == d.MAV_CMD_INJECT_FAILURE and msg.param1 == float(FAILURE_UNIT_SYSTEM_MOTOR):
            # Floats from anyone: NaN, inf or 2.5 must be refused, never reach int() (no ack at all).
            failure_type, instance = _whole(msg.param2), _whole(msg.param3)
            if failure_type is None or instance is None:
                result, text = d.MAV_RESULT_DENIED, "sim fault: param2, param3 must be whole numbers"
            else:
                result, text = self._inject(failure_type, instance, float(msg.param4), float(msg.param5))
        with self._send_lock:
            if text:
                severity = d.MAV_SEVERITY_WARNING if result == d.MAV_RESULT_ACCEPTED else d.MAV_SEVERITY_ERROR
                self._mav.statustext_send(severity, text[:50].encode("utf-8"))
            self._mav.command_ack_send(int(msg.command), result, 0, 0, msg.get_srcSystem(),
                                       msg.get_srcComponent())

    def _inject(self, failure_type: int, instance: int, param4: float, param5: float) -> tuple[int, str]:
        d = self._d
        if not 0 <= instance <= N_THRUSTERS:
            return d.MAV_RESULT_DENIED, f"sim fault: no thruster {instance}"
        try:
            spec = fault_for(failure_type, param4, param5)
        except ValueError as exc:
            return d.MAV_RESULT_UNSUPPORTED, f"sim fault: {exc}"[:50]
        except FaultError as exc:
            return d.MAV_RESULT_DENIED, f"sim fault: {exc}"
        thrusters = range(1, N_THRUSTERS + 1) if instance == 0 else (instance,)
        for t in thrusters:
            if spec is None:
                self.faults.clear(t)
            else:
                self.faults.inject(t, spec)
            self.applied.append((t, spec))
        what = "cleared" if spec is None else spec.describe()
        who = "all thrusters" if instance == 0 else f"thruster {instance}"
        return d.MAV_RESULT_ACCEPTED, f"sim fault: {who} {what}"
