"""Issue 16: ``odin-gs log dump RUN`` and ``odin-gs log plot RUN FIELD`` on our .tlog files."""

from __future__ import annotations

import json

import pytest

from ground_station.cli import main
from ground_station.link.tlog import TlogWriter
from ground_station.logs import series
from odin_fc.protocol.mavlink import dialect

T0 = 1_800_000_000.0


class _Sink:
    def write(self, buf: bytes) -> None:
        pass


def _write_tlog(path, n=20):
    """A .tlog with a heartbeat, n ATTITUDE (roll = i/100), a dialect message and a long STATUSTEXT."""
    d = dialect()
    mav = d.MAVLink(_Sink(), 1, 1)
    log = TlogWriter(path)

    def put(msg, stamp):
        mav.send(msg)
        log.write(msg, stamp)

    put(mav.heartbeat_encode(d.MAV_TYPE_SUBMARINE, d.MAV_AUTOPILOT_GENERIC, 0, 19, d.MAV_STATE_STANDBY), T0)
    for i in range(n):
        put(mav.attitude_encode(i * 100, i / 100, 0.0, -i / 50, 0.0, 0.0, 0.0), T0 + 0.1 * (i + 1))
    put(mav.odin_plan_status_encode(0, 0, 0, 0, 0x1234ABCD, 200, 0, 0), T0 + 3.0)
    log.close()
    return path


def test_log_dump_prints_every_message_with_the_dialect(tmp_path, capsys):
    run = tmp_path / "run"
    _write_tlog(run / "telemetry.tlog")
    assert main(["log", "dump", str(run)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 22
    assert sum(" ATTITUDE {" in line for line in lines) == 20
    assert "ODIN_PLAN_STATUS {" in lines[-1] and "305441741" in lines[-1]  # 0x1234ABCD, decoded
    assert lines[0].startswith("2027-01-15 08:00:00.000: HEARTBEAT")
    assert main(["log", "dump", str(run / "telemetry.tlog"), "--types", "ODIN_PLAN_STATUS,HEARTBEAT",
                 "--format", "json"]) == 0
    records = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [r["meta"]["type"] for r in records] == ["HEARTBEAT", "ODIN_PLAN_STATUS"]
    assert records[1]["data"]["plan_id"] == 0x1234ABCD and records[1]["data"]["n_knots"] == 200


def test_log_plot_writes_a_png_of_the_fields(tmp_path, capsys):
    tlog = _write_tlog(tmp_path / "session.tlog")
    roll, yaw = series(tlog, ["ATTITUDE.roll", "ATTITUDE.yaw"])
    assert roll.value == pytest.approx([i / 100 for i in range(20)], abs=1e-6)
    assert yaw.value == pytest.approx([-i / 50 for i in range(20)], abs=1e-6)
    assert roll.time[0] == pytest.approx(0.1) and roll.time[-1] == pytest.approx(2.0)
    out = tmp_path / "roll.png"
    assert main(["log", "plot", str(tlog), "ATTITUDE.roll", "ATTITUDE.yaw", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000
    assert main(["log", "plot", str(tlog), "ATTITUDE.roll"]) == 0  # default name next to the log
    assert (tmp_path / "plot-ATTITUDE-roll.png").exists()


@pytest.mark.parametrize(("argv", "words"), [
    (["ATTITUDE.nope"], "has no field 'nope'"),
    (["SCALED_PRESSURE.press_abs"], "no SCALED_PRESSURE.press_abs"),
    (["attitude"], "expected TYPE.field"),
])
def test_log_plot_names_what_is_wrong(tmp_path, capsys, argv, words):
    tlog = _write_tlog(tmp_path / "s.tlog")
    assert main(["log", "plot", str(tlog), *argv]) == 2
    assert words in capsys.readouterr().err


def test_log_dump_of_a_missing_run_exits_2(tmp_path, capsys):
    assert main(["log", "dump", str(tmp_path / "nothing")]) == 2
    assert "no such run folder" in capsys.readouterr().err
