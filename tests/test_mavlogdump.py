"""Our ground-station .tlog files are readable by pymavlink's mavlogdump.py, dialect messages included."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time

import pytest
from test_mavlink_fixtures import make_plan, running_vehicle, vehicle_url

from ground_station.link import GroundConnection, arm, download_plan, upload_plan
from odin_fc.protocol.mavlink import SITE_DIR

pytestmark = pytest.mark.skipif(shutil.which("mavlogdump.py") is None, reason="pymavlink tools not installed")


def _dump(tlog, *args: str) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SITE_DIR), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run(["mavlogdump.py", "--dialect", "odin", "--format", "json", *args, str(tlog)],
                         env=env, capture_output=True, text=True, timeout=120, check=True)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def test_tlog_holds_both_directions_and_decodes_with_mavlogdump(tmp_path):
    tlog = tmp_path / "session.tlog"
    plan = make_plan(25)
    with running_vehicle(tmp_path) as vehicle, GroundConnection(vehicle_url(vehicle), tlog=tlog) as gc:
        gc.wait_heartbeat(5)
        arm(gc)
        upload_plan(gc, plan)
        download_plan(gc)
        deadline = time.monotonic() + 1.5  # some telemetry too (ESC_INFO is 1 Hz)
        while time.monotonic() < deadline:
            gc.recv(0.1)
    records = _dump(tlog)
    kinds = {r["meta"]["type"] for r in records}
    for kind in ("HEARTBEAT", "ATTITUDE", "COMMAND_LONG", "COMMAND_ACK", "MISSION_COUNT",
                 "MISSION_REQUEST_INT", "MISSION_ACK", "ODIN_PLAN_ITEM", "ESC_STATUS", "ESC_INFO"):
        assert kind in kinds, kind
    items = [r["data"] for r in records if r["meta"]["type"] == "ODIN_PLAN_ITEM"]
    # Sent on upload, received on download: each knot at least twice, with the plan identity.
    assert {i["seq"] for i in items} == set(range(25))
    assert all(i["plan_id"] == plan.plan_id for i in items)
    by_seq = {i["seq"]: i for i in items}
    assert by_seq[3]["thrust"][0] == pytest.approx(plan.knot_thrusts[3][0], rel=1e-6)
    # Both directions: our GCS heartbeats (MAV_TYPE_GCS = 6) and the vehicle's (SUBMARINE = 12).
    types = {r["data"]["type"] for r in records if r["meta"]["type"] == "HEARTBEAT"}
    assert types == {6, 12}
