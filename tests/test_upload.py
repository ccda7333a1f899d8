"""Plan upload/download over MAVLink: bit-identical content, lossy links, cancel and bad plans."""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_mavlink_fixtures import make_plan, running_vehicle, vehicle_url

from ground_station.link import (
    GroundConnection,
    LinkError,
    PlanRejectedError,
    download_plan,
    prepare_upload,
    upload_plan,
)
from ground_station.link.lossy_relay import LossyRelay
from odin_fc.link import PlanStore
from odin_fc.plan import Plan, PlanError
from odin_fc.protocol.mavlink.plan_items import PLAN_MISSION_TYPE, wire_plan


def test_upload_200_knots_is_bit_identical_and_survives_restart(tmp_path):
    plan = make_plan(200)
    wire = prepare_upload(plan)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        result = upload_plan(gc, plan)
        assert result.plan_id == plan.plan_id == wire.plan_id
        stored = vehicle.link.plans.current()
        assert stored is not None
        assert np.array_equal(stored.knot_times, wire.times)
        assert np.array_equal(stored.knot_thrusts, wire.thrusts)
        assert stored.failed == (3,)
        assert stored.criterion == "stpp-min-consumption"
        back = download_plan(gc)
        assert back is not None and back.same_content(wire)
    # A flight-controller restart reads the same plan from disk.
    again = PlanStore(tmp_path / "plan.json").current()
    assert again is not None and again.plan_id == plan.plan_id
    assert np.array_equal(again.knot_thrusts, wire.thrusts)


def test_float32_rounding_changes_the_values_but_not_the_identity():
    plan = make_plan(50)
    wire = wire_plan(plan)
    assert not np.array_equal(wire.thrusts, plan.knot_thrusts)  # the values really were rounded
    assert wire.plan_id == plan.plan_id


@pytest.mark.timeout(120)  # the bound: 3 attempts, each ended by the 1.5 s stall timeouts
@pytest.mark.parametrize("seed", [1, 2])
def test_upload_completes_at_30_percent_loss_both_ways(tmp_path, seed):
    plan = make_plan(200, seed=seed)
    with running_vehicle(tmp_path) as vehicle:
        with LossyRelay(vehicle.link.address, loss=0.3, seed=seed) as relay, \
                GroundConnection(f"udpout:127.0.0.1:{relay.port}") as gc:
            gc.wait_heartbeat(10)
            result = upload_plan(gc, plan)
            assert result.plan_id == plan.plan_id
            back = download_plan(gc)
            assert relay.dropped["up"] > 0 and relay.dropped["down"] > 0
        stored = vehicle.link.plans.current()
        assert stored is not None and stored.plan_id == plan.plan_id
        assert back is not None and back.same_content(wire_plan(plan))
        assert np.array_equal(stored.knot_thrusts, back.thrusts)


def test_cancelled_upload_keeps_the_old_plan(tmp_path):
    old, new = make_plan(40, seed=1), make_plan(300, seed=2)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, old)
        with pytest.raises(LinkError, match="cancelled"):
            upload_plan(gc, new, progress=lambda sent, count: sent < 100)
        # The vehicle says so, and stops asking.
        assert gc.wait("STATUSTEXT", 2.0, lambda m: "cancelled" in m.text) is not None
        assert vehicle.link.plans.current().plan_id == old.plan_id
        back = download_plan(gc)
        assert back is not None and back.plan_id == old.plan_id
    # ... and on disk: a restarted flight controller finds the old plan.
    assert PlanStore(tmp_path / "plan.json").current().plan_id == old.plan_id


def test_upload_abandoned_midway_times_out_and_keeps_the_old_plan(tmp_path):
    old, new = make_plan(40, seed=1), make_plan(200, seed=2)
    wire = wire_plan(new)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, old)
        gc.mav.mission_count_send(1, 1, wire.n_knots, PLAN_MISSION_TYPE)
        req = gc.wait("MISSION_REQUEST_INT", 2.0)
        assert req is not None and req.mission_type == PLAN_MISSION_TYPE
        # The ground goes silent (crashed, out of range): the vehicle gives up after 1.5 s.
        ack = gc.wait("MISSION_ACK", 4.0, lambda m: m.mission_type == PLAN_MISSION_TYPE)
        assert ack is not None and ack.type == gc.d.MAV_MISSION_OPERATION_CANCELLED
        # The plan still in force follows the ack (our common.xml has no MISSION_ACK.opaque_id).
        after_ack = gc.d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK
        status = gc.wait("ODIN_PLAN_STATUS", 1.0, lambda m: m.trigger == after_ack)
        assert status is not None and status.plan_id == old.plan_id and status.n_knots == 40
        assert status.result == gc.d.MAV_MISSION_OPERATION_CANCELLED
        assert vehicle.link.plans.current().plan_id == old.plan_id
        assert vehicle.link.counters.uploads_failed == 1


def _send_items(gc, wire, times=None, thrusts=None, failed_mask=None, plan_id=None):
    times = wire.times if times is None else times
    thrusts = wire.thrusts if thrusts is None else thrusts
    mask = wire.failed_mask if failed_mask is None else failed_mask
    plan_id = wire.plan_id if plan_id is None else plan_id
    gc.mav.mission_count_send(1, 1, wire.n_knots, PLAN_MISSION_TYPE)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        msg = gc.wait(("MISSION_REQUEST_INT", "MISSION_ACK"), 1.0)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg
        s = msg.seq
        gc.mav.odin_plan_item_send(1, 1, s, PLAN_MISSION_TYPE, plan_id, float(times[s]),
                                   [float(x) for x in thrusts[s]], mask, 2, wire.params_hash)
    raise AssertionError("no MISSION_ACK")


def test_items_that_do_not_hash_to_the_announced_id_are_rejected(tmp_path):
    old, new = make_plan(30, seed=1), make_plan(30, seed=2)
    wire = wire_plan(new)
    corrupted = wire.thrusts.copy()
    corrupted[7, 0] = 1.0
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, old)
        ack = _send_items(gc, wire, thrusts=corrupted)
        assert ack.type == gc.d.MAV_MISSION_INVALID
        assert vehicle.link.plans.current().plan_id == old.plan_id


def test_upload_ack_is_followed_by_the_plan_status_naming_the_new_plan(tmp_path):
    wire = wire_plan(make_plan(30, seed=3))
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        ack = _send_items(gc, wire)
        assert ack.type == d.MAV_MISSION_ACCEPTED
        # The very next ODIN_PLAN_STATUS is the one sent with the ack (the 1 Hz one says PERIODIC).
        status = gc.wait("ODIN_PLAN_STATUS", 1.0)
        assert status is not None and status.trigger == d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK
        assert (status.target_system, status.target_component) == (255, 190)
        assert (status.plan_id, status.n_knots, status.result) == (wire.plan_id, 30, d.MAV_MISSION_ACCEPTED)
        assert status.mission_type == PLAN_MISSION_TYPE
        assert vehicle.link.plans.current().plan_id == wire.plan_id


def test_item_without_plan_identity_is_invalid(tmp_path):
    wire = wire_plan(make_plan(30, seed=3))
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        ack = _send_items(gc, wire, plan_id=0)
        assert ack.type == gc.d.MAV_MISSION_INVALID
        assert vehicle.link.plans.current() is None


def test_transfer_keeps_to_the_plan_id_of_its_first_item(tmp_path):
    a, b = wire_plan(make_plan(30, seed=4)), wire_plan(make_plan(30, seed=5))
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        d = gc.d
        gc.mav.mission_count_send(1, 1, 30, PLAN_MISSION_TYPE)
        first = True
        deadline = time.monotonic() + 5
        ack = None
        while ack is None and time.monotonic() < deadline:
            msg = gc.wait(("MISSION_REQUEST_INT", "MISSION_ACK"), 1.0,
                          lambda m: m.mission_type == PLAN_MISSION_TYPE)
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                ack = msg
                break
            s = int(msg.seq)
            # Item 0 of plan a comes first; plan b's items (a stale transfer) must be ignored.
            for w in ((a,) if first else (b, a)):
                gc.mav.odin_plan_item_send(1, 1, s, PLAN_MISSION_TYPE, w.plan_id, float(w.times[s]),
                                           [float(x) for x in w.thrusts[s]], w.failed_mask, 2, w.params_hash)
            first = False
        assert ack is not None and ack.type == d.MAV_MISSION_ACCEPTED
        assert vehicle.link.plans.current().plan_id == a.plan_id


def test_reupload_of_the_plan_on_board_is_accepted_at_the_first_item(tmp_path):
    plan = make_plan(200, seed=6)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, plan)
        stored = vehicle.link.plans.current()
        mtime = (tmp_path / "plan.json").stat().st_mtime_ns
        # E.g. the ack of the first upload was lost: the ground uploads again.
        again = upload_plan(gc, plan)
        assert again.plan_id == plan.plan_id
        assert vehicle.link.plans.current() is stored  # not replaced...
        assert (tmp_path / "plan.json").stat().st_mtime_ns == mtime  # ...nor written again


def test_vehicle_validates_failed_thrusters_at_zero(tmp_path):
    """A plan claiming thruster 3 failed while commanding it is refused by the vehicle's own check."""
    old = make_plan(30, seed=1)
    bad = make_plan(30, seed=2, failed=())
    bad_with_claim = Plan(bad.knot_times, bad.knot_thrusts, bad.criterion, bad.x0, bad.xT, failed=(3,),
                          params_sha256=bad.params_sha256)  # over the link a plan must name its parameters
    wire = wire_plan(bad_with_claim)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, old)
        with pytest.raises(PlanRejectedError, match="MAV_MISSION_INVALID") as info:
            upload_plan(gc, wire)  # skip prepare_upload's local check: the vehicle must catch it
        assert "failed thruster 3" in info.value.reason
        assert vehicle.link.plans.current().plan_id == old.plan_id


def test_plan_for_other_vehicle_parameters_is_denied(tmp_path):
    plan = make_plan(20)
    other = Plan(plan.knot_times, plan.knot_thrusts, plan.criterion, plan.x0, plan.xT, plan.failed,
                 params_sha256="ab" * 32)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        with pytest.raises(PlanRejectedError, match="MAV_MISSION_DENIED"):
            upload_plan(gc, other)
        assert vehicle.link.plans.current() is None


def test_prepare_upload_reports_float32_problems_locally():
    # Valid in float64 (two knots share t = 1), but the fourth time rounds onto them in float32.
    times = np.array([0.0, 1.0, 1.0, 1.0 + 1e-12])
    plan = Plan(times, np.zeros((4, 8)), "manual", np.zeros(12), np.zeros(12))
    with pytest.raises(PlanError, match=r"float32.*at most two knots"):
        prepare_upload(plan)


def test_download_without_plan_returns_none(tmp_path):
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        assert download_plan(gc) is None


def test_upload_during_playback_is_denied(tmp_path):
    plan = make_plan(20)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        vehicle.executor.mode = vehicle.executor.mode.PLAYBACK
        time.sleep(0.05)
        with pytest.raises(PlanRejectedError, match="DENIED"):
            upload_plan(gc, plan)
        assert vehicle.link.plans.current() is None


def test_10000_knot_plan_uploads(tmp_path):
    plan = make_plan(10_000, duration=600.0)
    with running_vehicle(tmp_path, rate=200.0) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, plan)
        assert vehicle.link.plans.current().n_knots == 10_000


def test_corrupt_stored_plan_is_not_flown_and_the_ground_is_told(tmp_path):
    from odin_fc.plan import save_plan

    path = save_plan(make_plan(20), tmp_path / "plan.json")
    path.write_text(path.read_text().replace('"criterion"', '"criterion_"', 1))
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        assert vehicle.link.plans.current() is None
        gc.wait_heartbeat(5)
        text = gc.wait("STATUSTEXT", 3, lambda m: "stored plan not loaded" in m.text)
        assert text is not None
        assert download_plan(gc) is None
