"""Issue 12 item 3: signing switched on for the vehicle (odin-fc / odin-sim options, mission run)."""

from __future__ import annotations

import pytest

from ground_station.link import GroundConnection, LinkError, arm, command_long
from ground_station.mission.vehicle_process import VehicleProcess, VehicleProcessConfig
from odin_fc.app import FcConfig
from odin_fc.cli import main as fc_main
from odin_fc.link.signing import KEY_FILE, key_from_options, load_key, store_key, stored_key
from odin_fc.protocol.mavlink.signing import key_from_passphrase

KEY = key_from_passphrase("odin-vehicle-key")


def test_key_options_store_the_key_in_the_state_dir(tmp_path):
    assert key_from_options(None, None, tmp_path) is None
    assert stored_key(tmp_path) is None
    assert key_from_options(None, "odin-vehicle-key", tmp_path) == KEY
    assert stored_key(tmp_path) == KEY
    assert (tmp_path / KEY_FILE).stat().st_mode & 0o077 == 0  # owner only
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    assert load_key(raw) == KEY
    store_key(tmp_path / "other", KEY)
    assert load_key(tmp_path / "other" / KEY_FILE) == KEY


@pytest.mark.parametrize("content", [b"short", b"zz" * 32, b""])
def test_bad_key_files_are_refused(tmp_path, content):
    bad = tmp_path / "bad.key"
    bad.write_bytes(content)
    with pytest.raises(ValueError, match="expected 32 bytes"):
        load_key(bad)


def test_odin_fc_refuses_a_bad_key_file_with_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.key"
    bad.write_text("nope")
    assert fc_main(["run", "--signing-key-file", str(bad), "--state-dir", str(tmp_path / "s")]) == 2
    assert "signing key file" in capsys.readouterr().err
    assert fc_main(["run", "--signing-key-file", str(tmp_path / "missing.key")]) == 2
    with pytest.raises(ValueError):
        FcConfig(signing_key=b"x" * 31)


def test_odin_sim_key_options_need_a_state_dir(capsys):
    from sim_bridge.cli import main as sim_main

    assert sim_main(["vehicle", "--signing-passphrase", "abc", "--duration", "1", "--state-dir", "none"]) == 2
    assert "--state-dir" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_signed_sitl_vehicle_refuses_unsigned_commands(tmp_path):
    """The vehicle process `mission run --signing-key` starts: signed commands answered, unsigned not."""
    cfg = VehicleProcessConfig(out=tmp_path / "vehicle", speedup=1.0, signing_key=KEY)
    with VehicleProcess(cfg) as vehicle:
        assert "--signing-key-file" in vehicle.command()
        assert KEY.hex() not in " ".join(vehicle.command())  # the key is not on the command line
        with GroundConnection(cfg.vehicle_url, signing_key=KEY) as gc:
            gc.wait_heartbeat(60)
            outcome = arm(gc)  # answered (denied: no plan stored), so it was accepted as signed
            assert "no valid plan" in outcome.reason
            assert gc.signing_counts()["good"] > 0
        with GroundConnection(cfg.vehicle_url) as plain:
            plain.wait_heartbeat(10)  # telemetry still reaches an unsigned ground station
            with pytest.raises(LinkError, match="no COMMAND_ACK"):
                command_long(plain, plain.d.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout=0.5, attempts=2)
    assert stored_key(cfg.out / "fc_state") == KEY
    assert (cfg.out / "fc_state" / "signing.json").exists()


@pytest.mark.timeout(120)
def test_the_vehicle_process_dies_with_its_parent(tmp_path):
    """`mission run` killed with -9 must not leave its vehicle child running (armed) for good."""
    import os
    import subprocess
    import sys
    import time

    script = (
        "import sys, time\n"
        "from pathlib import Path\n"
        "from ground_station.mission.vehicle_process import VehicleProcess, VehicleProcessConfig\n"
        f"v = VehicleProcess(VehicleProcessConfig(out=Path({str(tmp_path / 'v')!r}), speedup=1.0)).start()\n"
        "print(v.proc.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    time.sleep(1.0)
    os.kill(child, 0)  # running
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 30
    alive = True
    while alive and time.monotonic() < deadline:
        try:
            os.kill(child, 0)
            time.sleep(0.2)
        except ProcessLookupError:
            alive = False
    assert not alive, "the vehicle process outlived its parent"


@pytest.mark.slow  # ~40 s here: mission run starts its replanner process and writes a report
@pytest.mark.timeout(180)
def test_mission_run_signing_key_signs_the_vehicle_too(tmp_path, monkeypatch):
    """`odin-gs mission run --signing-key`: the vehicle it starts refuses unsigned commands."""
    from pathlib import Path

    from ground_station.cli import main
    from ground_station.mission.runner import MissionRunner

    seen: dict = {}

    def fly(self, gc, fault_gc, vehicle):  # instead of the whole mission: check both sides sign
        gc.wait_heartbeat(60)
        seen["command"] = vehicle.command()
        seen["signed_answer"] = arm(gc).result_name
        # A second, unsigned ground station on the mission's (lockstep) clock.
        with GroundConnection(vehicle.config.vehicle_url, clock=gc.clock) as plain:
            plain.wait_heartbeat(10)
            try:
                command_long(plain, plain.d.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout=0.5, attempts=2)
                seen["unsigned_answered"] = True
            except LinkError:
                seen["unsigned_answered"] = False
        return "checked signing", 0

    monkeypatch.setattr(MissionRunner, "_fly", fly)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan = Path(__file__).resolve().parents[1] / "plans" / "pool-stpp2-failed23-ct1.75.json"
    main(["mission", "run", str(plan), "--signing-key", "odin-vehicle-key", "--out", str(tmp_path / "run"),
          "--speedup", "1"])
    assert "--signing-key-file" in seen["command"]
    assert seen["signed_answer"] in ("MAV_RESULT_ACCEPTED", "MAV_RESULT_DENIED")  # answered: signed works
    assert seen["unsigned_answered"] is False
    assert stored_key(tmp_path / "run" / "vehicle" / "fc_state") == KEY
