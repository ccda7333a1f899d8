"""Issue 12 item 10: the vehicle link on udpout, tcpin, tcp, serial (a pty pair) and several at once."""

from __future__ import annotations

import contextlib
import os
import socket
import time
from contextlib import contextmanager

import pytest
from test_mavlink_fixtures import FakeExecutor, VehicleLoop, free_port

from ground_station.link import GroundConnection, arm
from odin_fc.link import LinkConfig, MavlinkLink, PlanStore
from odin_fc.link.endpoints import MultiEndpoint, open_endpoint
from odin_fc.messages import Mode
from odin_fc.protocol.mavlink import dialect as load_dialect

D = load_dialect()


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def vehicle_on(tmp_path, endpoint: str):
    store = PlanStore(tmp_path / "plan.json")
    link = MavlinkLink(store, None, LinkConfig(endpoint=endpoint))
    loop = VehicleLoop(link, FakeExecutor(store)).start()
    try:
        yield loop
    finally:
        loop.stop()
        assert not loop.errors, loop.errors


def fly(gc: GroundConnection, loop: VehicleLoop) -> None:
    hb = gc.wait_heartbeat(10)
    assert hb.type == D.MAV_TYPE_SUBMARINE
    assert arm(gc).accepted and loop.executor.mode == Mode.ARMED


def test_udpout_sends_to_a_listening_ground_station(tmp_path):
    port = free_port()
    with GroundConnection(f"udpin:127.0.0.1:{port}") as gc, \
            vehicle_on(tmp_path, f"udpout:127.0.0.1:{port}") as v:
        fly(gc, v)  # the vehicle spoke first: QGroundControl/MAVProxy on 14550 connect by themselves


def test_tcpin_serves_ground_stations(tmp_path):
    port = free_tcp_port()
    with vehicle_on(tmp_path, f"tcpin:127.0.0.1:{port}") as v:
        with GroundConnection(f"tcp:127.0.0.1:{port}") as gc:
            fly(gc, v)
        with GroundConnection(f"tcp:127.0.0.1:{port}") as again:  # a second client after the first left
            assert again.wait_heartbeat(10) is not None


def test_tcp_client_reaches_a_listening_ground_station(tmp_path):
    port = free_tcp_port()
    with GroundConnection(f"tcpin:127.0.0.1:{port}") as gc, \
            vehicle_on(tmp_path, f"tcp:127.0.0.1:{port}") as v:
        fly(gc, v)


def test_serial_on_a_pty_pair(tmp_path):
    master, slave = os.openpty()
    device = os.ttyname(slave)
    os.set_blocking(master, False)
    gcs = D.MAVLink(None, 255, 190)
    parser = D.MAVLink(None)
    try:
        with vehicle_on(tmp_path, f"serial:{device}:115200") as v:
            got: list = []
            deadline = time.monotonic() + 10
            sent_arm = False
            while time.monotonic() < deadline and v.executor.mode != Mode.ARMED:
                hello = gcs.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                os.write(master, hello.pack(gcs))
                with contextlib.suppress(BlockingIOError):
                    got += parser.parse_buffer(os.read(master, 65536)) or []
                vehicle_seen = any(m.get_type() == "HEARTBEAT" and m.type == D.MAV_TYPE_SUBMARINE
                                   for m in got)
                if vehicle_seen and not sent_arm:
                    os.write(master, gcs.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                             0, 0, 0, 0, 0, 0).pack(gcs))
                    sent_arm = True
                time.sleep(0.05)
            assert v.executor.mode == Mode.ARMED
            assert v.link.ground_silence() < 1.0  # our heartbeats over the line count
    finally:
        os.close(master)
        os.close(slave)


def test_several_endpoints_at_once(tmp_path):
    udp_port, tcp_port = free_port(), free_tcp_port()
    spec = f"udpout:127.0.0.1:{udp_port},tcpin:127.0.0.1:{tcp_port}"
    with GroundConnection(f"udpin:127.0.0.1:{udp_port}") as a, vehicle_on(tmp_path, spec) as v:
        assert isinstance(v.link._endpoint, MultiEndpoint)
        a.wait_heartbeat(10)
        with GroundConnection(f"tcp:127.0.0.1:{tcp_port}") as b:
            fly(b, v)
            assert a.wait("HEARTBEAT", 3, lambda m: m.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED) is not None


@pytest.mark.parametrize("spec", ["serial:", "serial:/dev/null:12345", "tcpin:127.0.0.1:x", "nonsense",
                                  "udpout:127.0.0.1:70000"])
def test_bad_endpoints_are_refused(spec):
    with pytest.raises((ValueError, OSError)):
        open_endpoint(spec, lambda: None, time.monotonic).close()
