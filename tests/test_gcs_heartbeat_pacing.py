"""The ground station's heartbeat keeps pace with a vehicle clock that runs faster than real time."""

from __future__ import annotations

import socket
import time

from ground_station.link import GroundConnection
from odin_fc.protocol.mavlink import dialect as load_dialect

D = load_dialect()


def test_one_heartbeat_per_vehicle_second_in_fast_sitl():
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(0.01)
    mav = D.MAVLink(None, 1, 1)
    with GroundConnection(f"udpout:127.0.0.1:{vehicle.getsockname()[1]}") as gc:
        _, ground = vehicle.recvfrom(1000)  # its first heartbeat tells us where it is
        parser = D.MAVLink(None)
        heartbeats = 0
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 1.0:  # 1 s wall = 10 s vehicle (a SITL at 10x)
            k += 1
            vehicle.sendto(mav.attitude_encode(k * 100, 0, 0, 0, 0, 0, 0).pack(mav), ground)
            gc.recv(0.01)
            try:
                data, _ = vehicle.recvfrom(1000)
                heartbeats += sum(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or [])
            except TimeoutError:
                pass
        vehicle_seconds = k * 0.1
    vehicle.close()
    assert vehicle_seconds >= 5
    assert heartbeats >= vehicle_seconds * 0.8 - 1, (heartbeats, vehicle_seconds)
