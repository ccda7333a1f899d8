"""One thruster-fault vocabulary on the ground: the one ``--fault`` uses, sent as MAV_CMD_INJECT_FAILURE.

``odin-gs fault N KIND[=ARGS]``, the console's ``fault`` and ``mission run --fault N:KIND[=ARGS]@WHEN``
all name faults as the simulator does (:mod:`sim_bridge.faults`). On the wire, to the simulator's
fault endpoint, each becomes a MAVLink FAILURE_TYPE (``sim_bridge.fault_endpoint`` maps it back):

=================  ====================  ======================  ==============================
kind               FAILURE_TYPE          param4 / param5         also accepted (FAILURE_TYPE name)
=================  ====================  ======================  ==============================
``dead``           OFF (1)                                       ``off``
``stuck=T``        STUCK (2)             T: thrust (N)           ``stuck`` (T = 0)
``weak=G``         SLOW (5)              G: gain in (0, 1)       ``slow`` (G = 0.5)
``phantom=G[,B]``  WRONG (4)             G: gain > 0, B: bias N  ``wrong`` (G = 0.8)
``silent``         DELAYED (6)                                   ``delayed``, ``intermittent``
``clear``          OK (0)                                        ``ok``
=================  ====================  ======================  ==============================

FAILURE_TYPE GARBAGE has no simulator equivalent. Thruster 0 means all eight.
"""

from __future__ import annotations

from dataclasses import dataclass

from ground_station.link.connection import GroundConnection
from ground_station.link.operations import FAILURE_UNIT_SYSTEM_MOTOR, CommandOutcome, command_long
from odin_fc.protocol.faults import FaultError, FaultKind, parse_fault

#: FAILURE_TYPE names accepted as aliases, and the kind (with default arguments) they stand for.
ALIASES = {"off": "dead", "ok": "clear", "slow": "weak", "wrong": "phantom", "delayed": "silent",
           "intermittent": "silent"}
_DEFAULT_ARGS = {"stuck": "=0", "weak": "=0.5", "phantom": "=0.8,0"}
KINDS = ("dead", "stuck=T", "weak=G", "phantom=G[,B]", "silent", "clear")
FAILURE_OK, FAILURE_OFF, FAILURE_STUCK, FAILURE_WRONG, FAILURE_SLOW, FAILURE_DELAYED = 0, 1, 2, 4, 5, 6


@dataclass(frozen=True)
class FaultCommand:
    """A thruster fault as MAV_CMD_INJECT_FAILURE parameters."""

    thruster: int  # 1..8, 0 = all
    kind: str  # the canonical text, e.g. "weak=0.3"
    failure_type: int
    param4: float = 0.0
    param5: float = 0.0


def parse_fault_command(thruster: int, text: str) -> FaultCommand:
    """``thruster`` (0..8) and ``KIND[=ARGS]`` → the command; :class:`FaultError` says what is wrong."""
    if not 0 <= thruster <= 8:
        raise FaultError(f"thruster: {thruster} is not 1..8 (0 = all)")
    kind, eq, args = text.strip().lower().partition("=")
    kind = ALIASES.get(kind, kind)
    if kind == "garbage":
        raise FaultError("FAILURE_TYPE garbage has no simulator equivalent")
    canonical = kind + (eq + args if eq else _DEFAULT_ARGS.get(kind, ""))
    try:
        spec = parse_fault(f"{max(thruster, 1)}:{canonical}").spec
    except FaultError as exc:
        raise FaultError(f"fault {text!r}: {str(exc).split(': ', 1)[-1]} (kinds: {', '.join(KINDS)}; "
                         f"aliases: {', '.join(ALIASES)})") from None
    if spec is None:
        return FaultCommand(thruster, "clear", FAILURE_OK)
    if spec.kind is FaultKind.DEAD:
        return FaultCommand(thruster, "dead", FAILURE_OFF)
    if spec.kind is FaultKind.SILENT:
        return FaultCommand(thruster, "silent", FAILURE_DELAYED)
    if spec.kind is FaultKind.STUCK:
        return FaultCommand(thruster, spec.describe(), FAILURE_STUCK, spec.thrust)
    # On the wire a gain of 0 means "not given": the endpoint would use its default instead.
    if spec.kind is FaultKind.WEAK:
        if spec.gain <= 0:
            raise FaultError("fault weak=0: a gain of 0 delivers nothing; use dead")
        return FaultCommand(thruster, spec.describe(), FAILURE_SLOW, spec.gain)
    if spec.gain <= 0:
        raise FaultError("fault phantom: gain must be > 0 over MAVLink")
    return FaultCommand(thruster, spec.describe(), FAILURE_WRONG, spec.gain, spec.bias)


def send_fault(gc: GroundConnection, fault: FaultCommand) -> CommandOutcome:
    """MAV_CMD_INJECT_FAILURE to the simulator's fault endpoint ``gc``."""
    return command_long(gc, gc.d.MAV_CMD_INJECT_FAILURE, (
        FAILURE_UNIT_SYSTEM_MOTOR, fault.failure_type, fault.thruster, fault.param4, fault.param5))
