"""``odin-gs connect/upload/download/arm/start/abort/fault/param/monitor`` against a running link."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_mavlink_fixtures import free_port, make_plan, running_vehicle, vehicle_url

from ground_station.cli import main
from odin_fc.messages import CommandKind, Mode
from odin_fc.parameters import Parameters
from odin_fc.plan import load_plan, save_plan
from odin_fc.protocol.mavlink.plan_items import wire_plan
from sim_bridge.fault_endpoint import FaultEndpoint
from sim_bridge.faults import FaultInjector, FaultKind


def test_step_by_step_session(tmp_path, capsys):
    plan = make_plan(120)
    plan_file = save_plan(plan, tmp_path / "plan.json")
    tlog = tmp_path / "cli.tlog"
    with running_vehicle(tmp_path / "vehicle", parameters=Parameters()) as vehicle:
        url = ["--url", vehicle_url(vehicle)]
        assert main(["connect", *url]) == 0
        out = capsys.readouterr().out
        assert "MAV_TYPE_SUBMARINE" in out and "DISARMED" in out and "no plan stored" in out

        assert main(["upload", str(plan_file), *url, "--tlog", str(tlog)]) == 0
        assert f"plan {plan.plan_id:08x} stored" in capsys.readouterr().out
        assert tlog.stat().st_size > 0

        back = tmp_path / "back.json"
        assert main(["download", *url, "--out", str(back)]) == 0
        assert "failed thrusters 3" in capsys.readouterr().out
        got = load_plan(back)
        assert got.plan_id == plan.plan_id
        assert np.array_equal(got.knot_thrusts, wire_plan(plan).thrusts)

        assert main(["arm", *url]) == 0
        assert main(["start", *url]) == 0
        assert main(["abort", *url]) == 0
        assert vehicle.executor.mode == Mode.ABORT
        assert main(["resume", *url]) == 1  # the fake executor refuses: not in FAULT_HOLD
        err = capsys.readouterr().err
        assert "MAV_RESULT_DENIED" in err and "not in FAULT_HOLD" in err
        assert vehicle.executor.handled == [CommandKind.ARM, CommandKind.START_MISSION, CommandKind.ABORT,
                                            CommandKind.RESUME_PLAYBACK]

        assert main(["param", "set", "DIVE_DEPTH", "2", *url]) == 0
        assert main(["param", "get", "DIVE_DEPTH", *url]) == 0
        assert "DIVE_DEPTH 2" in capsys.readouterr().out
        assert main(["param", "set", "DIVE_DEPTH", "1e6", *url]) == 1
        assert "outside its bounds" in capsys.readouterr().err
        assert main(["param", "list", *url]) == 0
        assert "SETTLE_TOL_Z" in capsys.readouterr().out

        assert main(["monitor", *url, "--duration", "1.2", "--period", "0.5"]) == 0
        out = capsys.readouterr().out
        assert "ABORT armed" in out and "depth 1.50 m" in out


def test_signed_session_with_a_key_file(tmp_path, capsys, monkeypatch):
    from odin_fc.protocol.mavlink.signing import key_from_passphrase

    key_file = tmp_path / "key.txt"
    key_file.write_text("lab-secret\n")
    with running_vehicle(tmp_path, signing_key=key_from_passphrase("lab-secret")) as vehicle:
        url = ["--url", vehicle_url(vehicle)]
        assert main(["arm", *url, "--key-file", str(key_file)]) == 0
        monkeypatch.setenv("ODIN_MAVLINK_KEY", "lab-secret")
        assert main(["disarm", *url]) == 0
        monkeypatch.delenv("ODIN_MAVLINK_KEY")
        assert main(["arm", *url, "--timeout", "1"]) == 1  # unsigned: ignored, no ack
        assert "no COMMAND_ACK" in capsys.readouterr().err
        assert vehicle.link.counters.rejected_unsigned > 0


def test_fault_command_reaches_the_simulator(tmp_path, capsys):
    injector = FaultInjector()
    with FaultEndpoint(injector, f"udpin:127.0.0.1:{free_port()}") as ep:
        url = ["--url", f"udpout:127.0.0.1:{ep.address[1]}"]
        assert main(["fault", "2", "weak=0.3", *url]) == 0  # the --fault vocabulary
        assert "accepted" in capsys.readouterr().out
        assert ep.applied[-1][1].kind is FaultKind.WEAK and ep.applied[-1][1].gain == pytest.approx(0.3)
        assert main(["fault", "4", "phantom=0.7,0.2", *url]) == 0
        spec = ep.applied[-1][1]
        assert spec.kind is FaultKind.PHANTOM
        assert (spec.gain, spec.bias) == (pytest.approx(0.7), pytest.approx(0.2))
        assert main(["fault", "3", "stuck=2.5", *url]) == 0
        assert ep.applied[-1][1].kind is FaultKind.STUCK and ep.applied[-1][1].thrust == pytest.approx(2.5)
        for alias, kind in (("off", FaultKind.DEAD), ("slow", FaultKind.WEAK), ("delayed", FaultKind.SILENT)):
            assert main(["fault", "5", alias, *url]) == 0  # FAILURE_TYPE names as aliases
            assert ep.applied[-1][1].kind is kind
        assert main(["fault", "5", "ok", *url]) == 0 and ep.applied[-1][1] is None
        assert main(["fault", "6", "silent", *url]) == 0 and ep.applied[-1][1].kind is FaultKind.SILENT
        assert main(["fault", "6", "clear", *url]) == 0 and ep.applied[-1][1] is None
        capsys.readouterr()
        n = len(ep.applied)
        assert main(["fault", "2", "garbage", *url]) == 2
        assert "no simulator equivalent" in capsys.readouterr().err
        assert main(["fault", "2", "melted", *url]) == 2
        assert "dead, stuck=T" in capsys.readouterr().err
        assert main(["fault", "2", "weak=1.5", *url]) == 2
        assert len(ep.applied) == n  # nothing sent


def test_user_errors_are_one_line_messages(tmp_path, capsys):
    nobody = ["--url", f"udpout:127.0.0.1:{free_port()}", "--timeout", "0.5"]
    assert main(["connect", *nobody]) == 1
    err = capsys.readouterr().err
    assert "no heartbeat" in err and "Traceback" not in err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nope"}))
    assert main(["upload", str(bad), *nobody]) == 2  # bad input: 2, as the README says
    assert "format" in capsys.readouterr().err
    assert main(["param", "set", "DIVE_DEPTH", *nobody]) == 2
    assert "give a value" in capsys.readouterr().err
    assert main(["param", "set", *nobody]) == 2
    assert "give a parameter name" in capsys.readouterr().err


def test_surface_is_asked_like_pymavlink_set_mode_and_no_other_mode_may_be_asked(tmp_path, capsys):
    """`odin-gs surface` sends MAV_CMD_DO_SET_MODE (custom mode SURFACE, as MAVProxy's `mode`);
    any other mode, a NaN or an infinite parameter is DENIED and never reaches the executor."""
    from ground_station.link import GroundConnection
    from ground_station.link.operations import command_long

    with running_vehicle(tmp_path / "vehicle", parameters=Parameters()) as vehicle:
        url = ["--url", vehicle_url(vehicle)]
        save_plan(make_plan(20), tmp_path / "plan.json")
        assert main(["upload", str(tmp_path / "plan.json"), *url]) == 0
        assert main(["arm", *url]) == 0 and main(["start", *url]) == 0
        with GroundConnection(vehicle_url(vehicle)) as gc:
            gc.wait_heartbeat(timeout=5.0)
            for p1, p2 in ((1.0, float(Mode.FAULT_HOLD)), (1.0, float("nan")), (0.0, float(Mode.SURFACE)),
                           (float("inf"), float(Mode.SURFACE)), (1.0, float("inf"))):
                outcome = command_long(gc, gc.d.MAV_CMD_DO_SET_MODE, (p1, p2))
                assert outcome.result_name == "MAV_RESULT_DENIED", (p1, p2)
        assert vehicle.executor.mode == Mode.DIVE
        assert main(["surface", *url]) == 0
        assert vehicle.executor.mode == Mode.SURFACE
        assert vehicle.executor.handled == [CommandKind.ARM, CommandKind.START_MISSION, CommandKind.SURFACE]
