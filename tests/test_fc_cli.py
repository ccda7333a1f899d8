"""The odin-fc command line: errors without tracebacks, and a real lockstep run as a separate process."""

from __future__ import annotations

import subprocess
import sys

import pytest

from odin_fc.cli import main


def test_bad_bus_spec_is_a_clear_error(capsys):
    assert main(["run", "--can", "bogus"]) == 2
    err = capsys.readouterr().err
    assert "odin-fc: bad CAN bus spec 'bogus'" in err and "Traceback" not in err


def test_missing_plan_file_is_a_clear_error(capsys, tmp_path):
    assert main(["run", "--can", "virtual:cli-test", "--plan", str(tmp_path / "nope.json")]) == 2
    err = capsys.readouterr().err
    assert "nope.json: cannot read" in err


def test_module_entry_point_runs():
    out = subprocess.run([sys.executable, "-m", "odin_fc.cli", "run", "--help"], capture_output=True,
                         text=True, timeout=120, check=True)
    assert "--lockstep" in out.stdout and "--free" in out.stdout


@pytest.mark.timeout(180)
def test_fc_process_serves_the_simulator_in_lockstep(tmp_path, monkeypatch):
    """sim_bridge's launcher starts `python -m odin_fc.cli run --can remote:...` and drives it."""
    monkeypatch.setenv("HOME", str(tmp_path))
    from sim_bridge.launcher import LaunchConfig, run_sitl
    from sim_bridge.simulator import SimConfig

    summary = run_sitl(LaunchConfig(sim=SimConfig(duration=1.0), can="virtual:cli-sitl", fc="process",
                                    out=tmp_path / "run", fc_args=["--state-dir", str(tmp_path / "state")]))
    assert summary["ticks"] == 50
    assert summary["commands_received"] == 50 * 8  # eight THRUSTER_CMD frames per tick
    assert summary["stale_commands"] == 0
    assert summary["max_depth_m"] < 0.01  # never armed (no operator): the vehicle stays afloat
