"""Issue 12 item 13: hostile plan files and out-of-range options give a clear error and exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_mavlink_fixtures import free_port

from ground_station.cli import main
from odin_fc.plan import PlanError, load_plan

POOL_PLAN = Path(__file__).resolve().parents[1] / "plans" / "pool-stpp2-failed23-ct1.75.json"


def deep_file(tmp_path: Path) -> Path:
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    return path


def huge_int_file(tmp_path: Path) -> Path:
    doc = json.loads(POOL_PLAN.read_text())
    doc.pop("checksum", None)
    doc["knots"]["t"][1] = "HUGE"
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(doc).replace('"HUGE"', "9" * 5000))
    return path


def big_int_file(tmp_path: Path) -> Path:  # parses (400 digits < 4300) but is too large for a float
    doc = json.loads(POOL_PLAN.read_text())
    doc.pop("checksum", None)
    doc["c_t"] = "BIG"
    path = tmp_path / "big.json"
    path.write_text(json.dumps(doc).replace('"BIG"', "9" * 400))
    return path


def nested_value_file(tmp_path: Path) -> Path:  # valid JSON, a field nested deeper than the checksum walk
    doc = json.loads(POOL_PLAN.read_text())
    doc["note"] = "X"
    path = tmp_path / "nested.json"
    path.write_text(json.dumps(doc).replace('"X"', "[" * 900 + "]" * 900))
    return path


@pytest.mark.parametrize("make", [deep_file, huge_int_file, big_int_file, nested_value_file])
def test_hostile_plan_files_are_a_plan_error(tmp_path, make):
    with pytest.raises(PlanError):
        load_plan(make(tmp_path))


@pytest.mark.parametrize("make", [deep_file, huge_int_file, big_int_file])
@pytest.mark.parametrize("command", [["plan", "show"], ["upload"], ["mission", "run"]])
def test_hostile_plan_files_exit_2_without_a_traceback(tmp_path, capsys, monkeypatch, make, command):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    extra = ["--url", f"udpout:127.0.0.1:{free_port()}", "--timeout", "0.3"] if command == ["upload"] else []
    if command == ["mission", "run"]:
        extra = ["--out", str(tmp_path / "run")]
    assert main([*command, str(make(tmp_path)), *extra]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and ("plan" in err or "nested" in err)


@pytest.mark.parametrize("argv", [
    ["mission", "run", str(POOL_PLAN), "--seed", "-1"],
    ["mission", "run", str(POOL_PLAN), "--end-hold", "-1"],
    ["mission", "run", str(POOL_PLAN), "--end-hold", "nan"],
    ["connect", "--timeout", "-1"],
    ["monitor", "--period", "0"],
])
def test_negative_or_nonsense_options_are_refused(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "must be" in capsys.readouterr().err
