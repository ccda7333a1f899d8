"""Issue 12 items 5 and 6: mission-protocol abuse and parameters that must not change while armed."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from test_mavlink_fixtures import make_plan, running_vehicle, vehicle_url

from ground_station.link import GroundConnection, PlanRejectedError, arm, param_get, param_set, upload_plan
from ground_station.link.transfer import prepare_upload
from odin_fc.messages import Mode
from odin_fc.parameters import Parameters, locked_when_armed
from odin_fc.plan import PlanError, validate_plan
from odin_fc.protocol.mavlink.plan_items import PLAN_MISSION_TYPE, WirePlan


def rewire(wire: WirePlan, **changes) -> WirePlan:
    return dataclasses.replace(wire, **changes)


def test_a_plan_longer_than_the_limit_is_refused(tmp_path):
    wire = prepare_upload(make_plan(20))
    huge = rewire(wire, times=np.float32(wire.times * 1e37).astype(np.float64))  # ~3e38 s
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        with pytest.raises(PlanRejectedError, match="limit of 3600"):
            upload_plan(gc, huge)
        assert vehicle.link.plans.current() is None
    with pytest.raises(PlanError, match="limit"):
        validate_plan(dataclasses.replace(make_plan(20), knot_times=np.linspace(0, 4000, 20)))


def test_params_hash_zero_is_refused(tmp_path):
    wire = rewire(prepare_upload(make_plan(20)), params_hash=0)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        with pytest.raises(PlanRejectedError, match="params_hash 0"):
            upload_plan(gc, wire)
        assert vehicle.link.plans.current() is None


def test_already_on_board_needs_the_items_to_agree(tmp_path):
    plan = make_plan(20)
    wire = prepare_upload(plan)
    other_params = rewire(wire, params_hash=wire.params_hash ^ 1)  # same knots, same plan_id
    assert other_params.plan_id == wire.plan_id
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        upload_plan(gc, wire)
        upload_plan(gc, wire)  # the same again: the shortcut still works
        with pytest.raises(PlanRejectedError, match="other vehicle parameters"):
            upload_plan(gc, other_params)  # was ACCEPTED by the shortcut on 29cae85
        other_criterion = rewire(wire, criterion="manual")
        upload_plan(gc, other_criterion)
        assert vehicle.link.plans.current().criterion == "manual"  # stored, not short-cut


def test_a_second_uploader_is_told_busy_and_the_first_completes(tmp_path):
    wire_a = prepare_upload(make_plan(40, seed=1))
    wire_b = prepare_upload(make_plan(40, seed=2))
    with running_vehicle(tmp_path) as vehicle, \
            GroundConnection(vehicle_url(vehicle)) as first, \
            GroundConnection(vehicle_url(vehicle), component_id=191) as second:
        first.wait_heartbeat(5)
        second.wait_heartbeat(5)
        first.mav.mission_count_send(1, 1, wire_a.n_knots, PLAN_MISSION_TYPE)  # first starts...
        assert first.wait("MISSION_REQUEST_INT", 2) is not None
        with pytest.raises(PlanRejectedError, match="busy"):  # ...the second is refused
            upload_plan(second, wire_b, attempts=1)
        upload_plan(first, wire_a)  # the first continues where it was
        assert vehicle.link.plans.current().plan_id == wire_a.plan_id
        upload_plan(second, wire_b)  # once free, the second may upload
        assert vehicle.link.plans.current().plan_id == wire_b.plan_id


def test_geometry_and_failsafe_parameters_are_refused_while_armed(tmp_path):
    params = Parameters()
    assert locked_when_armed("THR_UNUSABLE") and locked_when_armed("FS_GCS_ENABLE")
    assert not locked_when_armed("DIVE_DEPTH")
    with running_vehicle(tmp_path, parameters=params) as vehicle, \
            GroundConnection(vehicle_url(vehicle)) as gc:
        gc.wait_heartbeat(5)
        assert arm(gc).accepted and vehicle.executor.mode == Mode.ARMED
        began = time.time()
        assert param_set(gc, "THR_UNUSABLE", 4) == 0  # the value in force comes back
        assert params.get("THR_UNUSABLE") == 0
        assert gc.wait("STATUSTEXT", 2, lambda m: "cannot change while armed" in str(m.text)) is not None \
            or "cannot change while armed" in gc.last_text(began)
        assert param_set(gc, "FS_LINK_S", 30) == 10.0
        assert param_set(gc, "DIVE_DEPTH", 2.0) == 2.0  # a tuning value may change
        assert arm(gc, False).accepted
        deadline = time.monotonic() + 2
        while vehicle.link._telemetry.latest.status.mode != Mode.DISARMED and time.monotonic() < deadline:
            time.sleep(0.02)
        assert param_set(gc, "THR_UNUSABLE", 4) == 4
        assert param_get(gc, "THR_UNUSABLE") == 4
