"""The candump log: written with python-can's writer, read back by `python -m cantools decode`."""

from __future__ import annotations

import subprocess
import sys

from odin_fc.protocol.can import DBC_PATH, CandumpLogger, encode
from odin_fc.protocol.can.codec import encode_thruster_command


def test_cantools_decode_reads_the_log(tmp_path, monkeypatch):
    log = tmp_path / "can.log"
    with CandumpLogger(log) as logger:
        depth = encode("SENSOR_DEPTH", Pressure=116025.0, Temperature=20.0, Counter=1)
        logger.log(depth, 0.02, received=False)
        logger.log(encode_thruster_command(6, -2.5, True, 9), 0.02, received=True)
        logger.log(encode("FC_SYNC", Tick=1), 0.021, received=True)
    lines = log.read_text().splitlines()
    assert lines[0].startswith("(0.020000) can0 301#") and lines[0].endswith(" T")
    assert lines[1].endswith(" R")
    monkeypatch.setenv("HOME", str(tmp_path))  # the cantools CLI imports matplotlib
    monkeypatch.setenv("MPLBACKEND", "Agg")
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
        input=log.read_text(), capture_output=True, text=True, timeout=120, check=True,
    ).stdout
    assert "SENSOR_DEPTH(" in out and "Pressure: 116025.0 Pa" in out
    assert "THRUSTER_CMD_6(" in out and "Setpoint: -2.5 N" in out
    assert "FC_SYNC(" in out and "Tick: 1" in out


def test_lines_match_python_can_writer_and_reader(tmp_path):
    """Our fast writer produces what can.Logger writes, and python-can reads it back."""
    import can

    frames = [encode_thruster_command(i, -1.25 * i, i % 2 == 0, i) for i in range(1, 9)]
    ours = tmp_path / "ours.log"
    with CandumpLogger(ours, channel="vcan0") as logger:
        for k, f in enumerate(frames):
            logger.log(f, 0.5 + k, received=k % 2 == 1)
    ref = tmp_path / "ref.log"
    writer = can.Logger(str(ref))
    for k, f in enumerate(frames):
        writer.on_message_received(
            can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False,
                        timestamp=0.5 + k, channel="vcan0", is_rx=k % 2 == 1)
        )
    writer.stop()
    assert ours.read_text() == ref.read_text()
    back = list(can.LogReader(str(ours)))
    assert [m.arbitration_id for m in back] == [0x100 + i for i in range(1, 9)]
    assert [bytes(m.data) for m in back] == [bytes(f.data) for f in frames]


def test_hostile_frames_are_logged_as_what_they_are(tmp_path):
    """Error, remote, extended and 64-byte CAN FD frames (a foreign node's) are written as
    python-can writes them and read back as the same kind of frame. Before, an error frame on
    0x101 was logged as a THRUSTER_CMD_1 data frame, and an FD frame as an unreadable classic one."""
    import can

    frames = [
        can.Message(arbitration_id=0x101, data=b"\x01\x02\x03\x04", is_extended_id=False,
                    is_error_frame=True),
        can.Message(arbitration_id=0x301, data=bytes(range(64)), is_extended_id=False, is_fd=True,
                    bitrate_switch=True),
        can.Message(arbitration_id=0x101, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(arbitration_id=0x1FFFFFFF, data=b"\xff" * 8, is_extended_id=True),
        can.Message(arbitration_id=0x102, data=b"", is_extended_id=False, is_fd=True),
    ]
    ours = tmp_path / "ours.log"
    with CandumpLogger(ours, channel="vcan0") as logger:
        for k, f in enumerate(frames):
            logger.log(f, 1.0 + k, received=True)
    ref = tmp_path / "ref.log"
    writer = can.Logger(str(ref))
    for k, f in enumerate(frames):
        f.timestamp, f.channel, f.is_rx = 1.0 + k, "vcan0", True
        writer.on_message_received(f)
    writer.stop()
    assert ours.read_text() == ref.read_text()
    back = list(can.LogReader(str(ours)))
    kinds = [(m.is_error_frame, m.is_fd, m.is_remote_frame, m.is_extended_id) for m in back]
    assert kinds[0][0] and not any(k[0] for k in kinds[1:])  # the error frame (its id is the flag)
    assert kinds[1:] == [(False, f.is_fd, f.is_remote_frame, f.is_extended_id) for f in frames[1:]]
    assert bytes(back[1].data) == bytes(range(64)) and back[1].bitrate_switch
