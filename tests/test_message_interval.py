"""Issue 12 item 12 (rates): SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL change and report stream rates."""

from __future__ import annotations

import time

from test_mavlink_fixtures import running_vehicle, vehicle_url

from ground_station.link import GroundConnection, command_long


def count(gc: GroundConnection, kind: str, seconds: float) -> int:
    n = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = gc.recv(end - time.monotonic())
        if msg is not None and msg.get_type() == kind:
            n += 1
    return n


def test_set_and_get_message_interval(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        assert count(gc, "ATTITUDE", 1.0) >= 7  # 10 Hz by default
        out = command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL, (d.MAVLINK_MSG_ID_ATTITUDE, 500_000))
        assert out.accepted
        assert 1 <= count(gc, "ATTITUDE", 2.0) <= 6  # 2 Hz now
        assert command_long(gc, d.MAV_CMD_GET_MESSAGE_INTERVAL, (d.MAVLINK_MSG_ID_ATTITUDE,)).accepted
        reply = gc.latest.get("MESSAGE_INTERVAL") or gc.wait("MESSAGE_INTERVAL", 2)  # may precede the ack
        assert reply is not None and reply.interval_us == 500_000
        assert command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL, (d.MAVLINK_MSG_ID_ATTITUDE, -1)).accepted
        time.sleep(0.2)
        assert count(gc, "ATTITUDE", 1.0) == 0  # stopped
        assert command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL, (d.MAVLINK_MSG_ID_ATTITUDE, 0)).accepted
        assert count(gc, "ATTITUDE", 1.0) >= 7  # the default again
        # Faster than the control tick is capped at 50 Hz; nonsense is refused.
        assert command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL, (d.MAVLINK_MSG_ID_ATTITUDE, 1)).accepted
        assert vehicle.link._telemetry.rates["ATTITUDE"] == 50.0
        assert command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL,
                            (d.MAVLINK_MSG_ID_ATTITUDE, float("nan"))).result_name == "MAV_RESULT_DENIED"
        assert command_long(gc, d.MAV_CMD_SET_MESSAGE_INTERVAL, (12345, 1000)).result_name == \
            "MAV_RESULT_UNSUPPORTED"


def test_request_data_stream_and_home_position(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        gc.mav.request_data_stream_send(1, 1, d.MAV_DATA_STREAM_ALL, 4, 1)  # MAVProxy's streamrate 4
        deadline = time.monotonic() + 2
        while vehicle.link._telemetry.rates["ATTITUDE"] != 4.0 and time.monotonic() < deadline:
            time.sleep(0.02)
        rates = vehicle.link._telemetry.rates
        assert rates["ATTITUDE"] == 4.0 and rates["SYS_STATUS"] == 4.0
        gc.mav.request_data_stream_send(1, 1, d.MAV_DATA_STREAM_EXTRA1, 0, 0)  # stop ATTITUDE
        time.sleep(0.3)
        assert rates["ATTITUDE"] == 0.0 and rates["SYS_STATUS"] == 4.0
        out = command_long(gc, d.MAV_CMD_GET_HOME_POSITION)
        assert out.accepted  # was UNSUPPORTED: MAVProxy asked again every 2 s
        home = gc.latest.get("HOME_POSITION") or gc.wait("HOME_POSITION", 2)
        assert home is not None and (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
