"""The vehicle MAVLink link: heartbeat, telemetry, commands, parameters, addressing, malformed input."""

from __future__ import annotations

import random
import socket
import time

import pytest
from test_mavlink_fixtures import P, running_vehicle, vehicle_url

from ground_station.link import (
    GroundConnection,
    LinkError,
    abort,
    arm,
    command_long,
    inject_failure,
    param_get,
    param_list,
    param_set,
    start_mission,
    upload_plan,
)
from odin_fc.messages import Mode
from odin_fc.parameters import Parameters


def collect(gc: GroundConnection, seconds: float) -> dict[str, object]:
    """The latest message of each type seen in ``seconds``."""
    seen: dict[str, object] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = gc.recv(0.1)
        if msg is not None:
            seen[msg.get_type()] = msg
    return seen


def test_heartbeat_is_a_submarine_showing_the_executor_mode(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        hb = gc.wait_heartbeat(5)
        d = gc.d
        assert hb.type == d.MAV_TYPE_SUBMARINE
        assert hb.base_mode & d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == Mode.DISARMED
        assert arm(gc).accepted
        hb = gc.wait("HEARTBEAT", 3, lambda m: m.custom_mode == Mode.ARMED)
        assert hb is not None and hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == d.MAV_STATE_ACTIVE


def test_telemetry_streams_carry_the_vehicle_state(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        seen = collect(gc, 1.5)
        d = gc.d
        for kind in ("SYS_STATUS", "ATTITUDE", "SCALED_PRESSURE", "LOCAL_POSITION_NED", "VFR_HUD",
                     "BATTERY_STATUS", "ACTUATOR_OUTPUT_STATUS", "ESC_INFO", "ESC_STATUS",
                     "MISSION_CURRENT", "ODIN_PLAN_STATUS", "NAMED_VALUE_FLOAT"):
            assert kind in seen, kind
        sys_status = seen["SYS_STATUS"]
        wanted = (d.MAV_SYS_STATUS_SENSOR_3D_GYRO | d.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                  | d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | d.MAV_SYS_STATUS_AHRS)
        assert sys_status.onboard_control_sensors_present & wanted == wanted
        assert sys_status.onboard_control_sensors_health & wanted == wanted
        assert sys_status.onboard_control_sensors_present & d.MAV_SYS_STATUS_SENSOR_GPS == 0
        att = seen["ATTITUDE"]
        assert att.roll == pytest.approx(0.01) and att.pitch == pytest.approx(-0.02)
        assert att.yaw == pytest.approx(0.3)
        assert seen["LOCAL_POSITION_NED"].z == pytest.approx(1.5)
        assert seen["VFR_HUD"].alt == pytest.approx(-1.5)
        assert seen["SCALED_PRESSURE"].press_abs == pytest.approx(P.pressure_at_depth(1.5) / 100, rel=1e-6)
        bat = seen["BATTERY_STATUS"]
        assert bat.current_battery == 400  # 4 A in cA
        assert bat.current_consumed == round(12.5 / 3.6)  # mAh
        assert seen["NAMED_VALUE_FLOAT"].name == "consumed"
        assert seen["NAMED_VALUE_FLOAT"].value == pytest.approx(12.5)
        assert list(seen["ACTUATOR_OUTPUT_STATUS"].actuator[:8]) == [0.5 * i for i in range(8)]
        assert seen["ACTUATOR_OUTPUT_STATUS"].active == 0xFF
        esc = seen["ESC_STATUS"]
        assert list(esc.current) == [0.5] * 4 and list(esc.rpm) == [600] * 4
        info = seen["ESC_INFO"]
        assert info.count == 8 and info.info == 0b1111 and list(info.failure_flags) == [0] * 4
        mc = seen["MISSION_CURRENT"]
        assert mc.mission_state == d.MISSION_STATE_NO_MISSION


def test_plan_status_streams_the_stored_plan_identity(tmp_path):
    from test_mavlink_fixtures import make_plan

    plan = make_plan(20)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        periodic = gc.wait("ODIN_PLAN_STATUS", 3, lambda m: m.trigger == d.ODIN_PLAN_STATUS_TRIGGER_PERIODIC)
        assert periodic is not None
        assert (periodic.plan_id, periodic.n_knots, periodic.result) == (0, 0, 255)  # no plan, no upload
        assert periodic.mission_state == d.MISSION_STATE_NO_MISSION
        upload_plan(gc, plan)
        ps = gc.wait("ODIN_PLAN_STATUS", 3, lambda m: m.trigger == d.ODIN_PLAN_STATUS_TRIGGER_PERIODIC)
        assert ps is not None and (ps.plan_id, ps.n_knots) == (plan.plan_id, 20)
        assert ps.result == d.MAV_MISSION_ACCEPTED and ps.mission_state == d.MISSION_STATE_NOT_STARTED
        mc = gc.wait("MISSION_CURRENT", 3)
        assert mc is not None and mc.total == 20
        from ground_station.mission.monitor import TelemetryMonitor

        monitor = TelemetryMonitor()
        for msg in (periodic, mc, ps):
            monitor.handle(msg)
        assert (monitor.plan_id, monitor.knots) == (plan.plan_id, 20)


def test_commands_are_executed_and_acknowledged(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        assert arm(gc).accepted
        denied = start_mission(gc)  # the fake executor has no plan
        assert not denied.accepted and denied.result_name == "MAV_RESULT_DENIED"
        assert "no plan stored" in denied.reason
        assert abort(gc).accepted
        assert arm(gc, False).accepted
        from odin_fc.messages import CommandKind as K

        assert vehicle.executor.handled == [K.ARM, K.START_MISSION, K.ABORT, K.DISARM]


def test_unknown_commands_and_vehicle_side_fault_injection_are_unsupported(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        assert command_long(gc, d.MAV_CMD_NAV_TAKEOFF).result == d.MAV_RESULT_UNSUPPORTED
        assert inject_failure(gc, 3, "off").result == d.MAV_RESULT_UNSUPPORTED
        assert vehicle.executor.handled == []


def test_broadcast_target_is_accepted_and_other_targets_ignored(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        gc.target_system, gc.target_component = 0, 0
        assert arm(gc).accepted
        gc.target_system, gc.target_component = 7, 1
        with pytest.raises(LinkError, match="no COMMAND_ACK"):
            command_long(gc, gc.d.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,), timeout=0.3, attempts=1)
        assert vehicle.executor.mode == Mode.ARMED
        assert vehicle.link.counters.ignored_not_for_us >= 1


def test_parameters_list_get_set(tmp_path):
    params = Parameters()
    with running_vehicle(tmp_path, parameters=params) as vehicle, \
            GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        values = param_list(gc)
        assert list(values) == params.names()
        assert values == pytest.approx({n: params.get(n) for n in params.names()})
        assert param_get(gc, "DEPTH_KP") == pytest.approx(params.get("DEPTH_KP"))
        assert params.get("DIVE_DEPTH") != 2.0
        assert param_set(gc, "DIVE_DEPTH", 2.0) == pytest.approx(2.0)
        assert params.get("DIVE_DEPTH") == pytest.approx(2.0)
        # Out of bounds: refused, the vehicle answers with the value still in force and says why.
        assert param_set(gc, "DIVE_DEPTH", 1e6) == pytest.approx(2.0)
        assert "DIVE_DEPTH" in gc.last_text() and "bounds" in gc.last_text()  # sent before PARAM_VALUE
        with pytest.raises(LinkError, match="NO_SUCH_PARAM"):
            param_get(gc, "NO_SUCH_PARAM", attempts=1)


def test_random_bytes_never_crash_the_link(tmp_path):
    rng = random.Random(1234)
    with running_vehicle(tmp_path) as vehicle:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", vehicle.link.address[1])
        for _ in range(3000):
            n = rng.randint(1, 300)
            data = bytes(rng.getrandbits(8) for _ in range(n))
            if rng.random() < 0.3:
                data = b"\xfd" + data  # looks like the start of a MAVLink 2 packet
            sock.sendto(data, target)
        # Also valid headers with random payloads (exercises the decoders, not just the framing).
        for _ in range(500):
            sock.sendto(_mutated_packet(rng), target)
        time.sleep(0.5)
        sock.close()
        with GroundConnection(vehicle_url(vehicle)) as gc:
            gc.wait_heartbeat(5)
            assert arm(gc).accepted
        assert vehicle.link.counters.malformed > 0
        assert not vehicle.errors


def _mutated_packet(rng: random.Random) -> bytes:
    from odin_fc.protocol.mavlink import dialect

    d = dialect()
    mav = d.MAVLink(None, 255, 190)
    msg = rng.choice([
        d.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        d.MAVLink_param_set_message(1, 1, b"DIVE_DEPTH", 2.0, 9),
        d.MAVLink_mission_count_message(1, 1, 5, 200),
        d.MAVLink_odin_plan_item_message(1, 1, 0, 200, 123, 0.0, [0.0] * 8, 0, 0, 0),
    ])
    buf = bytearray(msg.pack(mav))
    for _ in range(rng.randint(1, 4)):
        buf[rng.randrange(len(buf))] = rng.getrandbits(8)
    return bytes(buf)
