"""The ODIN CAN database and its cantools codec."""

from __future__ import annotations

import can
import pytest

from odin_fc.model import default_params
from odin_fc.protocol.can import (
    CodecError,
    EscFault,
    decode,
    decode_strict,
    encode,
    load_database,
    thruster_command_name,
    thruster_of,
    thruster_status_name,
)
from odin_fc.protocol.can.codec import encode_thruster_command, frame_id

P = default_params()


def test_database_has_the_agreed_frames():
    db = load_database()
    for i in range(1, 9):
        cmd = db.get_message_by_name(f"THRUSTER_CMD_{i}")
        assert cmd.frame_id == 0x100 + i and cmd.length == 4
        assert {s.name for s in cmd.signals} == {"Setpoint", "Arm", "Counter"}
        st = db.get_message_by_name(f"THRUSTER_STATUS_{i}")
        assert st.frame_id == 0x180 + i and st.length == 8
        assert {s.name for s in st.signals} == {
            "Thrust", "Rpm", "Current", "Temperature", "FaultFlags", "Counter"
        }
    expected = {"SENSOR_DEPTH": 0x301, "SENSOR_GYRO": 0x311, "SENSOR_ACCEL": 0x312,
                "SENSOR_ATTITUDE": 0x321, "SITL_SYNC": 0x7F0, "FC_SYNC": 0x7F1}
    for name, fid in expected.items():
        assert frame_id(name) == fid
    assert all(not m.is_extended_frame and m.length <= 8 for m in db.messages)


def test_thruster_bounds_fit_the_setpoint_signal_with_millinewton_resolution():
    sig = load_database().get_message_by_name("THRUSTER_CMD_1").get_signal_by_name("Setpoint")
    assert sig.scale == pytest.approx(0.001)
    assert sig.minimum <= P.thrust_min.min() and sig.maximum >= P.thrust_max.max()
    # The largest current the law allows must fit the status Current signal.
    cur = load_database().get_message_by_name("THRUSTER_STATUS_1").get_signal_by_name("Current")
    assert cur.maximum >= float(P.current(P.thrust_min).max())


def test_command_round_trip_is_standard_id():
    msg = encode_thruster_command(3, -12.3456, True, 42, timestamp=1.5)
    assert isinstance(msg, can.Message)
    assert msg.arbitration_id == 0x103 and not msg.is_extended_id and msg.timestamp == 1.5
    name, sig = decode(msg)
    assert name == "THRUSTER_CMD_3"
    assert sig["Setpoint"] == pytest.approx(-12.346, abs=5e-4)
    assert sig["Arm"] == 1 and sig["Counter"] == 42


def test_every_message_round_trips():
    samples = {
        "THRUSTER_STATUS_8": dict(Thrust=-3.25, Rpm=-1500, Current=1.4425, Temperature=31.5,
                                  FaultFlags=int(EscFault.MISMATCH | EscFault.OVERTEMP), Counter=255),
        "SENSOR_DEPTH": dict(Pressure=P.pressure_at_depth(1.5), Temperature=18.25, Counter=7),
        "SENSOR_GYRO": dict(P=0.0123, Q=-0.5, R=3.1, Counter=1),
        "SENSOR_ACCEL": dict(Ax=0.1, Ay=-0.2, Az=-9.8, Counter=2),
        "SENSOR_ATTITUDE": dict(Roll=0.01, Pitch=-0.02, Yaw=-3.1415, Counter=3),
        "SITL_SYNC": dict(Tick=123456, PeriodUs=20000),
        "FC_SYNC": dict(Tick=4294967295),
    }
    for name, values in samples.items():
        got_name, got = decode(encode(name, **values))
        assert got_name == name
        for key, value in values.items():
            assert got[key] == pytest.approx(value, abs=0.06 if key == "Pressure" else 1e-3), (name, key)


def test_depth_resolution_is_submillimetre():
    p = P.pressure_at_depth(1.5)
    _, sig = decode(encode("SENSOR_DEPTH", Pressure=p, Temperature=20.0, Counter=0))
    assert abs(P.depth_from_pressure(sig["Pressure"]) - 1.5) < 1e-4


def test_out_of_range_values_are_clamped_and_counters_wrap():
    _, sig = decode(encode("THRUSTER_CMD_1", Setpoint=100.0, Arm=1, Counter=256 + 5))
    assert sig["Setpoint"] == pytest.approx(32.767) and sig["Counter"] == 5
    _, sig = decode(encode("THRUSTER_STATUS_1", Thrust=-99, Rpm=99999, Current=-1, Temperature=500,
                           FaultFlags=0, Counter=-1))
    assert sig["Thrust"] == pytest.approx(-32.768)
    assert sig["Rpm"] == 4094 and sig["Current"] == 0 and sig["Temperature"] == pytest.approx(107.5)
    assert sig["Counter"] == 255


@pytest.mark.parametrize(
    ("signals", "words"),
    [
        (dict(Setpoint=1.0, Arm=1), ["missing", "Counter"]),
        (dict(Setpoint=1.0, Arm=1, Counter=0, Bogus=1), ["unknown", "Bogus"]),
        (dict(Setpoint="fast", Arm=1, Counter=0), ["Setpoint", "not number"]),
        (dict(Setpoint=float("nan"), Arm=1, Counter=0), ["Setpoint", "NaN"]),
    ],
)
def test_bad_signals_are_named(signals, words):
    with pytest.raises(CodecError) as err:
        encode("THRUSTER_CMD_1", **signals)
    for word in words:
        assert word in str(err.value)


def test_unknown_and_malformed_frames():
    with pytest.raises(CodecError, match="NOPE"):
        encode("NOPE")
    assert decode(can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False)) is None
    short = can.Message(arbitration_id=0x181, data=b"\x00\x01", is_extended_id=False)
    assert decode(short) is None
    with pytest.raises(CodecError, match="2 data bytes, expected 8"):
        decode_strict(short)
    ext = can.Message(arbitration_id=0x101, data=bytes(4), is_extended_id=True)
    assert decode(ext) is None


def test_thruster_names():
    assert thruster_command_name(1) == "THRUSTER_CMD_1"
    assert thruster_status_name(8) == "THRUSTER_STATUS_8"
    assert thruster_of("THRUSTER_STATUS_5") == 5 and thruster_of("SENSOR_GYRO") is None
    for bad in (0, 9, True, 1.0):
        with pytest.raises(CodecError, match=r"1\.\.8"):
            thruster_command_name(bad)
