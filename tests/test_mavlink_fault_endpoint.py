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
