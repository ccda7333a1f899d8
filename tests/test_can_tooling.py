"""CAN tooling reads what we write: the DBC's cycle times and value tables as ``cantools dump`` shows
them, and a process-mode SITL run's two candump logs (the simulator's and the FC's own) through
``cantools decode`` and can-utils' ``log2asc`` (one header, real dates, Tx/Rx per node)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from itertools import count

import pytest
from can_logs import cantools_decode, log2asc, match_per_id, read_log
from test_can_busload import default_rates

from odin_fc.protocol.can import DBC_PATH, load_database
from odin_fc.protocol.can.codec import EscFault
from odin_fc.protocol.modes import Mode

_n = count()
COMMAND_IDS = {0x100 + i for i in range(1, 9)} | {0x500, 0x7F1}  # sent by the FC
STATUS_IDS = {0x180 + i for i in range(1, 9)} | {0x301, 0x311, 0x312, 0x321, 0x7F0}  # by the simulator


def _cycle_ms(message) -> int | None:  # type: ignore[no-untyped-def]
    return message.cycle_time


def test_dbc_cycle_times_are_the_rates_the_simulator_and_fc_use():
    db = load_database()
    rates = default_rates(sitl=True)
    assert {m.name for m in db.messages} == set(rates)
    for m in db.messages:
        assert _cycle_ms(m) is not None, f"{m.name}: no GenMsgCycleTime"
        assert 1000.0 / _cycle_ms(m) == pytest.approx(rates[m.name]), m.name


def test_dbc_value_tables_are_the_fault_bits_the_modes_and_arm():
    db = load_database()
    for i in range(1, 9):
        flags = db.get_message_by_name(f"THRUSTER_STATUS_{i}").get_signal_by_name("FaultFlags").choices
        assert flags is not None and {int(k) for k in flags} == {0} | {int(b) for b in EscFault}
        arm = db.get_message_by_name(f"THRUSTER_CMD_{i}").get_signal_by_name("Arm").choices
        assert {int(k): str(v) for k, v in arm.items()} == {0: "disarmed", 1: "armed"}
    status = db.get_message_by_name("FC_STATUS")
    modes = status.get_signal_by_name("Mode").choices
    assert {int(k): str(v) for k, v in modes.items()} == {int(m): m.name for m in Mode}
    assert {int(k) for k in status.get_signal_by_name("Armed").choices} == {0, 1}


def test_cantools_dump_shows_cycle_times_and_value_tables(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)], capture_output=True,
                         text=True, check=True, timeout=120,
                         env={"HOME": str(tmp_path), "MPLBACKEND": "Agg", "PATH": "/usr/bin:/bin"}).stdout
    blocks = {m.group(1): m.group(0) for m in re.finditer(r"Name:\s+(\w+).*?(?=\n\s+Name:|\Z)", out, re.S)}
    assert re.search(r"Cycle time:\s+20 ms", blocks["THRUSTER_CMD_3"])
    assert re.search(r"Cycle time:\s+10 ms", blocks["SENSOR_GYRO"])
    assert re.search(r"Cycle time:\s+1000 ms", blocks["FC_STATUS"])
    assert "4 command timeout" in blocks["THRUSTER_STATUS_2"] and "1 armed" in blocks["THRUSTER_CMD_1"]
    assert "31 FAULT_HOLD" in blocks["FC_STATUS"]


@pytest.fixture(scope="module")
def process_run(tmp_path_factory):
    """A 2 s SITL run with the FC as its own process: both candump logs, stamped on one epoch."""
    from sim_bridge.launcher import LaunchConfig, SitlVehicle
    from sim_bridge.simulator import SimConfig

    out = tmp_path_factory.mktemp("tooling-run")
    before = time.time()
    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=2.0), can=f"virtual:tooling-{next(_n)}",
                                       fc="process", out=out))
    summary = vehicle.run()
    return out, summary, before


def test_both_logs_carry_the_run_epoch_and_the_right_directions(process_run):
    out, summary, before = process_run
    assert summary["files"]["fc_can_log"] == "fc/can.log"
    epoch = summary["can_log_epoch"]
    assert before <= epoch <= time.time()
    sim, fc = read_log(out / "can.log"), read_log(out / "fc" / "can.log")
    for frames in (sim, fc):
        assert frames and all(epoch - 1e-6 <= f.time <= epoch + 2.0 + 0.1 for f in frames)
    # each node marks what it sent T, what it received R: the simulator sends the status frames
    assert {f.ident for f in sim if f.direction == "T"} == STATUS_IDS
    assert {f.ident for f in sim if f.direction == "R"} == COMMAND_IDS
    assert {f.ident for f in fc if f.direction == "T"} == COMMAND_IDS
    assert {f.ident for f in fc if f.direction == "R"} == STATUS_IDS


def test_the_fc_log_is_the_simulator_log_frame_for_frame(process_run, tmp_path):
    out, _, _ = process_run
    sim = cantools_decode(out / "can.log", tmp_path)
    fc = cantools_decode(out / "fc" / "can.log", tmp_path)
    assert all(f.decoded and not f.decoded.startswith("Unknown") for f in sim + fc)
    # the FC process joins while tick 0 is being repeated (the repeats before it listens are only in
    # the simulator's log: at most one frame per repeat and id) and leaves with one zero-thrust
    # frame per thruster the simulator, done, no longer reads
    repeats = sum(1 for f in sim if f.decoded.startswith("SITL_SYNC(Tick: 0,"))
    match = match_per_id(sim, fc, key="decoded", max_missing=repeats, max_extra=1)
    assert not match.problems, match.problems
    assert set(match.extra) <= {0x100 + i for i in range(1, 9)}


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils' log2asc not installed "
                    "(apt-get install can-utils)")
def test_log2asc_writes_one_header_with_the_run_date_and_tx_rx(process_run):
    out, summary, _ = process_run
    year = time.strftime("%Y", time.localtime(summary["can_log_epoch"]))
    for name, sent in (("can.log", STATUS_IDS), ("fc/can.log", COMMAND_IDS)):
        asc = log2asc(out / name)
        dates = [line for line in asc.splitlines() if line.startswith("date ")]
        assert len(dates) == 1 and dates[0].endswith(year), (name, dates[:3])
        rows = [line.split() for line in asc.splitlines() if re.match(r"\s+\d+\.\d+ 1 ", line)]
        assert len(rows) == len(read_log(out / name))
        assert float(rows[-1][0]) == pytest.approx(2.0, abs=0.1)  # relative to the first frame
        for row in rows:
            assert row[3] == ("Tx" if int(row[2], 16) in sent else "Rx"), (name, row)
