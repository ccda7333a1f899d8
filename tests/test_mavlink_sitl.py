"""End to end over MAVLink: the real flight controller in SITL (simulator + FC on CAN), a ground
station on the vehicle port and the simulator's fault endpoint on its own port."""

from __future__ import annotations

import time
import uuid

import pytest
from test_mavlink_fixtures import P, free_port, make_plan

from ground_station.link import GroundConnection, arm, download_plan, inject_failure, param_get, upload_plan
from odin_fc.messages import Mode
from sim_bridge.fault_endpoint import FaultEndpoint
from sim_bridge.faults import FaultSpec
from sim_bridge.launcher import LaunchConfig, SitlVehicle
from sim_bridge.simulator import SimConfig


@pytest.fixture
def sitl(tmp_path):
    port = free_port()
    cfg = LaunchConfig(sim=SimConfig(duration=None, speedup=1.0), can=f"virtual:h5-{uuid.uuid4().hex[:8]}",
                       fc="thread", out=tmp_path / "run", mavlink=f"udpin:127.0.0.1:{port}")
    vehicle = SitlVehicle(cfg).start()
    endpoint = FaultEndpoint(vehicle.faults, f"udpin:127.0.0.1:{free_port()}").start()
    try:
        yield vehicle, port, endpoint
    finally:
        endpoint.stop()
        vehicle.stop()
        vehicle.wait(20)


def test_ground_station_flies_the_sitl_vehicle_over_mavlink(sitl):
    vehicle, port, endpoint = sitl
    plan = make_plan(200)
    with GroundConnection(f"udpout:127.0.0.1:{port}") as gc:
        hb = gc.wait_heartbeat(30)
        assert hb.type == gc.d.MAV_TYPE_SUBMARINE and hb.custom_mode == Mode.DISARMED
        att = gc.wait("ATTITUDE", 5)
        depth = gc.wait("LOCAL_POSITION_NED", 5)
        pressure = gc.wait("SCALED_PRESSURE", 5)
        assert att is not None and depth is not None and pressure is not None
        assert abs(depth.z) < 0.5  # floating at the surface
        assert pressure.press_abs == pytest.approx(P.surface_pressure / 100, abs=20)
        d = gc.d
        sensors = (d.MAV_SYS_STATUS_SENSOR_3D_GYRO | d.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | d.MAV_SYS_STATUS_AHRS)
        sys_status = gc.wait("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health & sensors == sensors)
        assert sys_status is not None, "gyro, accel, pressure and attitude should all report healthy"

        result = upload_plan(gc, plan)
        assert result.plan_id == plan.plan_id
        back = download_plan(gc)
        assert back is not None and back.plan_id == plan.plan_id
        from odin_fc.parameters import Parameters

        assert param_get(gc, "DIVE_DEPTH") == pytest.approx(Parameters().get("DIVE_DEPTH"))

        out = arm(gc)
        assert out.accepted, out
        hb = gc.wait("HEARTBEAT", 3, lambda m: m.base_mode & gc.d.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and hb.custom_mode == Mode.ARMED
        assert arm(gc, False).accepted

    with GroundConnection(f"udpout:127.0.0.1:{endpoint.address[1]}") as sim:
        sim.wait_heartbeat(5)
        assert inject_failure(sim, 3, "off").accepted
    deadline = time.monotonic() + 3
    while vehicle.faults.active(3) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert vehicle.faults.active(3) == FaultSpec.dead()


def test_link_loss_failsafe_on_the_real_flight_controller(sitl):
    """Armed, then the ground station goes silent: after FS_LINK_S the FC takes FS_GCS_ENABLE."""
    from ground_station.link import param_set

    vehicle, port, _endpoint = sitl
    with GroundConnection(f"udpout:127.0.0.1:{port}") as gc:
        gc.wait_heartbeat(30)
        upload_plan(gc, make_plan(50))
        assert param_set(gc, "FS_LINK_S", 1.0) == 1.0
        assert param_set(gc, "FS_GCS_ENABLE", 2) == 2
        assert arm(gc).accepted
        fc = vehicle.fc
        assert fc is not None and fc.executor.mode == Mode.ARMED
        # While we keep talking, nothing happens.
        gc.wait("ODIN_PLAN_STATUS", 1.5)
        assert fc.executor.mode == Mode.ARMED
    # The ground station is gone (no more heartbeats): at the surface the vehicle disarms.
    deadline = time.monotonic() + 10
    while fc.executor.mode != Mode.DISARMED and time.monotonic() < deadline:
        time.sleep(0.05)
    assert fc.executor.mode == Mode.DISARMED
    assert "FAILSAFE link lost" in fc.executor.reason
