"""MAVLink 2 signing: with a key set, the vehicle acts only on packets signed with that key."""

from __future__ import annotations

import time

import pytest
from test_mavlink_fixtures import make_plan, running_vehicle, vehicle_url

from ground_station.link import GroundConnection, LinkError, arm, command_long, param_list, upload_plan
from odin_fc.messages import Mode
from odin_fc.protocol.mavlink.signing import key_from_passphrase

KEY = key_from_passphrase("odin-test-passphrase")


def test_key_is_sha256_of_the_passphrase_like_mavproxy():
    import hashlib

    assert hashlib.sha256(b"odin-test-passphrase").digest() == KEY
    with pytest.raises(ValueError):
        key_from_passphrase("")


def test_signed_ground_station_works(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, \
            GroundConnection(vehicle_url(vehicle), signing_key=KEY) as gc:
        gc.wait_heartbeat(5)
        assert arm(gc).accepted
        upload_plan(gc, make_plan(50))
        assert vehicle.link.plans.current() is not None
        assert gc.signing_counts()["good"] > 0  # the vehicle's telemetry is signed too
        assert vehicle.link.counters.rejected_unsigned == 0
        assert vehicle.link.counters.rejected_bad_signature == 0


def test_unsigned_arm_is_rejected_and_counted(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)  # telemetry still reaches an unsigned ground station
        with pytest.raises(LinkError, match="no COMMAND_ACK"):
            command_long(gc, gc.d.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout=0.3, attempts=2)
        assert vehicle.executor.mode == Mode.DISARMED
        assert vehicle.executor.handled == []
        assert vehicle.link.counters.rejected_unsigned >= 2  # the two arm attempts, plus heartbeats
        assert vehicle.link.counters.rejected_bad_signature == 0


def test_forged_arm_with_the_wrong_key_is_rejected_and_counted(tmp_path):
    forged = key_from_passphrase("not-the-key")
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, \
            GroundConnection(vehicle_url(vehicle), signing_key=forged) as gc:
        # Our wrong key also makes *us* reject the vehicle's telemetry: wait on the vehicle instead.
        gc.send_heartbeat()
        gc.mav.command_long_send(1, 1, gc.d.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        deadline = time.monotonic() + 3
        while vehicle.link.counters.rejected_bad_signature < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert vehicle.link.counters.rejected_bad_signature >= 2  # heartbeat + arm
        assert vehicle.link.counters.rejected_unsigned == 0
        assert vehicle.executor.handled == []
        assert vehicle.executor.mode == Mode.DISARMED


def test_unsigned_plan_items_are_ignored(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        with pytest.raises(LinkError):
            upload_plan(gc, make_plan(20), attempts=1, retries=1)
        assert vehicle.link.plans.current() is None


def test_sys_status_reports_the_reject_counts(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        gc.mav.command_long_send(1, 1, gc.d.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        msg = gc.wait("SYS_STATUS", 3, lambda m: m.errors_count1 >= 1)
        assert msg is not None
        assert vehicle.link.counters.rejected_unsigned >= 1


def test_param_list_needs_the_key_too(tmp_path):
    from odin_fc.parameters import Parameters

    with running_vehicle(tmp_path, signing_key=KEY, parameters=Parameters()) as vehicle, \
            GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        with pytest.raises(LinkError, match="incomplete"):
            param_list(gc, timeout=1.0)
