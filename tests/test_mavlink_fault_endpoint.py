"""The simulator's fault endpoint: MAV_CMD_INJECT_FAILURE → sim_bridge.faults.FaultInjector."""

from __future__ import annotations

import socket

import pytest
from test_mavlink_fixtures import free_port

from ground_station.link import GroundConnection, command_long, inject_failure
from sim_bridge.fault_endpoint import FaultEndpoint
from sim_bridge.faults import FaultInjector, FaultKind, FaultSpec


@pytest.fixture
def endpoint():
    injector = FaultInjector()
    with FaultEndpoint(injector, f"udpin:127.0.0.1:{free_port()}") as ep:
        yield ep, injector


def _gc(ep: FaultEndpoint) -> GroundConnection:
    gc = GroundConnection(f"udpout:127.0.0.1:{ep.address[1]}")
    hb = gc.wait_heartbeat(5)
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 25)
    return gc


@pytest.mark.parametrize(("name", "kind"), [
    ("off", FaultKind.DEAD), ("stuck", FaultKind.STUCK), ("wrong", FaultKind.PHANTOM),
    ("slow", FaultKind.WEAK), ("delayed", FaultKind.SILENT), ("intermittent", FaultKind.SILENT),
])
def test_failure_types_map_to_simulator_faults(endpoint, name, kind):
    ep, injector = endpoint
    with _gc(ep) as gc:
        out = inject_failure(gc, 3, name)
        assert out.accepted, out
    thruster, spec = ep.applied[-1]
    assert thruster == 3 and spec is not None and spec.kind is kind
    injector.update(0.0)  # the injector applies pending changes at the next tick
    assert injector.active(3) == spec


def test_ok_clears_and_instance_zero_means_all(endpoint):
    ep, injector = endpoint
    with _gc(ep) as gc:
        assert inject_failure(gc, 5, "off").accepted
        injector.update(0.0)
        assert injector.active(5) == FaultSpec.dead()
        assert inject_failure(gc, 5, "ok").accepted
        injector.update(0.02)
        assert injector.active(5) is None
        d = gc.d
        out = command_long(gc, d.MAV_CMD_INJECT_FAILURE, (101, 1, 0))
        assert out.accepted
        injector.update(0.04)
        assert all(injector.active(i) == FaultSpec.dead() for i in range(1, 9))


def test_magnitudes_and_refusals(endpoint):
    ep, _ = endpoint
    with _gc(ep) as gc:
        d = gc.d
        assert command_long(gc, d.MAV_CMD_INJECT_FAILURE, (101, 2, 4, 3.5)).accepted
        assert ep.applied[-1] == (4, FaultSpec.stuck(3.5))
        assert command_long(gc, d.MAV_CMD_INJECT_FAILURE, (101, 5, 2, 0.25)).accepted
        assert ep.applied[-1] == (2, FaultSpec.weak(0.25))
        garbage = command_long(gc, d.MAV_CMD_INJECT_FAILURE, (101, 3, 1))
        assert garbage.result == d.MAV_RESULT_UNSUPPORTED
        assert command_long(gc, d.MAV_CMD_INJECT_FAILURE, (101, 1, 9)).result == d.MAV_RESULT_DENIED
        assert command_long(gc, d.MAV_CMD_INJECT_FAILURE, (100, 1, 1)).result == d.MAV_RESULT_UNSUPPORTED
        assert command_long(gc, d.MAV_CMD_COMPONENT_ARM_DISARM, (1,)).result == d.MAV_RESULT_UNSUPPORTED
        n = len(ep.applied)
    assert n == 2


def test_garbage_does_not_stop_the_endpoint(endpoint):
    ep, _ = endpoint
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for i in range(200):
        s.sendto(bytes([0xFD, i % 256]) + bytes(range(i % 60)), ep.address)
    s.close()
    with _gc(ep) as gc:
        assert inject_failure(gc, 1, "off").accepted


def test_every_edge_parameter_is_answered_and_never_applied_unless_valid():
    """Found by fuzzing: NaN or inf in param1..param3 raised in int() inside the handler, so the
    ground got no COMMAND_ACK at all (and 2.5 was taken as 2). Each command now gets one ack, and
    only a finite, whole thruster and failure type with finite magnitudes is applied."""
    import itertools
    import math

    from odin_fc.protocol.mavlink import dialect

    d = dialect()
    ep = FaultEndpoint(FaultInjector(), f"udpin:127.0.0.1:{free_port()}")
    acks: list[int] = []
    ep._mav.command_ack_send = lambda command, result, *rest: acks.append(result)
    sender = d.MAVLink(None, 255, 190)
    parser = d.MAVLink(None, 1, 25)
    types = (math.nan, math.inf, 2.5, -1.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 8.0, 1e30)
    instances = (math.nan, -math.inf, 2.5, -1.0, 0.0, 3.0, 8.0, 9.0, 1e30)
    cases = list(itertools.product((101.0, math.nan, math.inf), types, instances, (math.nan, 0.5)))
    try:
        for p1, p2, p3, p45 in cases:
            buf = sender.command_long_encode(1, 25, d.MAV_CMD_INJECT_FAILURE, 0, p1, p2, p3, p45, p45, 0, 0)
            before = len(ep.applied)
            ep._on_command(parser.parse_buffer(buf.pack(sender))[0])
            whole = all(math.isfinite(v) and v == int(v) for v in (p2, p3))
            # stuck needs its thrust (param4), phantom its bias (param5); weak falls back to 0.5
            known = whole and int(p2) in (0, 1, 2, 4, 5, 6, 7) and 0 <= p3 <= 8
            valid = p1 == 101.0 and known and (math.isfinite(p45) or int(p2) not in (2, 4))
            assert (len(ep.applied) > before) == valid, (p1, p2, p3, p45)
        assert len(acks) == len(cases)  # one ack per command, whatever it held
    finally:
        ep.stop()
