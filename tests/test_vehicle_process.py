"""The ground station's SITL vehicle process (ground_station.mission.vehicle_process)."""

from __future__ import annotations

import socket

from ground_station.mission.vehicle_process import READY_LINE, VehicleProcess, VehicleProcessConfig


def test_the_ready_line_is_the_vehicles_banner():
    from sim_bridge.cli import banner
    from sim_bridge.launcher import LaunchConfig

    assert banner(LaunchConfig(), None).startswith(READY_LINE)


def test_a_port_taken_before_the_vehicle_binds_it_is_no_failure_new_ports_are_tried(tmp_path):
    """Seen in a 1 000-mission campaign next to a test run: the free port picked for the vehicle
    was taken by another program before the vehicle bound it, and the mission failed after 60 s."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        cfg = VehicleProcessConfig(out=tmp_path / "vehicle", mavlink_port=port)
        vehicle = VehicleProcess(cfg).start_ready(timeout=60.0)
        try:
            assert vehicle.alive(), vehicle.log_tail()
            assert vehicle.config.mavlink_port != port
            assert READY_LINE in vehicle.log_tail(40)
        finally:
            vehicle.stop()
