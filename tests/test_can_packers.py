"""The DBC-generated packers of ``odin_fc.protocol.can`` against cantools itself, bit for bit.

The reference for every frame is what the codec did before it had generated packers: clamp each
value to its DBC range (wrap the rolling counters), then ``cantools`` ``Message.encode(...,
strict=False)``; for decoding, ``Message.decode(decode_choices=False)``.
"""

from __future__ import annotations

import copy
import math
import random
from typing import Any

import can
import cantools
import numpy as np
import pytest
from cantools.database.can import Database

from odin_fc.protocol.can import CodecError, decode, encode, load_database
from odin_fc.protocol.can.codec import MessageCodec, encode_thruster_command, message_codec, message_names

WRAPPING = {"Counter", "Tick"}


def reference_bytes(dbc, values: dict) -> bytes:
    """Clamp/wrap like the codec's contract, then let cantools pack."""
    clamped = {}
    for sig in dbc.signals:
        v = values[sig.name]
        if sig.name in WRAPPING:
            clamped[sig.name] = int(v) % (1 << sig.length)
        else:
            clamped[sig.name] = min(max(v, float(sig.minimum)), float(sig.maximum))
    return bytes(dbc.encode(clamped, scaling=True, padding=False, strict=False))


def edge_values(sig) -> list[float]:
    """Range ends, just inside/outside them, zero, half-LSB points (rounding ties), infinities."""
    if sig.name in WRAPPING:
        top = (1 << sig.length) - 1
        return [0, 1, top, top + 1, top + 2, -1, -(top + 1), 3 * (top + 1) + 7, 5.7, -0.0]
    lo, hi = float(sig.minimum), float(sig.maximum)
    scale, offset = sig.scale, sig.offset
    vals = [lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf), math.nextafter(lo, math.inf),
            math.nextafter(hi, -math.inf), lo - 1.0, hi + 1.0, 0.0, -0.0, math.inf, -math.inf, 1e30, -1e30]
    for k in (-3, -2, -1, 0, 1, 2, 3, 7, 100):
        tie = offset + (k + 0.5) * scale  # exactly between two raw values: round() ties to even
        vals += [tie, math.nextafter(tie, math.inf), math.nextafter(tie, -math.inf), offset + k * scale]
    return [v for v in vals if not (isinstance(v, float) and math.isnan(v))]


def random_value(sig, rng: random.Random) -> float:
    if sig.name in WRAPPING:
        return rng.randrange(-3 << sig.length, 3 << sig.length)
    lo, hi = float(sig.minimum), float(sig.maximum)
    span = hi - lo
    pick = rng.random()
    if pick < 0.6:
        return rng.uniform(lo, hi)  # in range
    if pick < 0.8:
        return rng.uniform(lo - 0.2 * span, hi + 0.2 * span)  # partly out of range
    if pick < 0.9:  # on the raw grid, and half a step off it
        raw = rng.randrange(-(1 << sig.length), 1 << sig.length)
        return sig.offset + (raw + rng.choice((0.0, 0.5))) * sig.scale
    return rng.choice(edge_values(sig))


def same(a, b) -> bool:
    """Equal value *and* type (an int where cantools gives an int, a float where it gives a float)."""
    return type(a) is type(b) and repr(a) == repr(b)


@pytest.mark.parametrize("name", message_names())
def test_every_odin_message_uses_the_generated_packers(name):
    assert message_codec(name).fast, f"{name} fell back to cantools (layout not supported by packers.py)"


@pytest.mark.parametrize("name", message_names())
def test_encode_is_bit_identical_to_cantools_on_random_and_edge_values(name):
    codec = message_codec(name)
    dbc = load_database().get_message_by_name(name)
    rng = random.Random(hash(name) & 0xFFFF)
    cases = []
    for sig in dbc.signals:  # each edge value of each signal, the others random
        for v in edge_values(sig):
            values = {s.name: random_value(s, rng) for s in dbc.signals}
            values[sig.name] = v
            cases.append(values)
    cases += [{s.name: random_value(s, rng) for s in dbc.signals} for _ in range(3000)]
    for values in cases:
        expected = reference_bytes(dbc, values)
        assert bytes(encode(name, **values).data) == expected, values
        assert codec.pack([values[s] for s in codec.signal_names]) == expected, values


@pytest.mark.parametrize("name", message_names())
def test_decode_is_identical_to_cantools_on_random_frames(name):
    dbc = load_database().get_message_by_name(name)
    rng = random.Random(7 + len(name))
    payloads = [bytes(dbc.length), b"\xff" * dbc.length, b"\x80" * dbc.length, b"\x7f" * dbc.length]
    payloads += [rng.randbytes(dbc.length) for _ in range(3000)]
    for data in payloads:
        expected = dbc.decode_simple(data, decode_choices=False, scaling=True)
        result = decode(can.Message(arbitration_id=dbc.frame_id, data=data, is_extended_id=False))
        assert result is not None
        got_name, got = result
        assert got_name == name
        assert list(got) == list(expected)  # same keys, same order
        for key, value in expected.items():
            assert same(got[key], value), (name, data.hex(), key, got[key], value)


def test_numpy_and_bool_inputs_encode_like_python_numbers():
    dbc = load_database().get_message_by_name("SENSOR_ACCEL")
    values: dict[str, Any] = dict(Ax=np.float64(0.1234), Ay=np.float64(-40.0), Az=np.float64(-9.81),
                                  Counter=np.int64(300))
    assert bytes(encode("SENSOR_ACCEL", **values).data) == reference_bytes(dbc, values)
    cmd = load_database().get_message_by_name("THRUSTER_CMD_2")
    assert bytes(encode("THRUSTER_CMD_2", Setpoint=-1.5, Arm=True, Counter=9).data) == reference_bytes(
        cmd, dict(Setpoint=-1.5, Arm=True, Counter=9))


def test_positional_encode_matches_keyword_encode_and_names_errors():
    codec = message_codec("THRUSTER_STATUS_3")
    assert codec.signal_names == ("Thrust", "Rpm", "Current", "Temperature", "FaultFlags", "Counter")
    kw = dict(Thrust=-3.2, Rpm=-1250, Current=1.42, Temperature=33.0, FaultFlags=16, Counter=257)
    a = codec.encode(*kw.values(), timestamp=2.5)
    b = encode("THRUSTER_STATUS_3", timestamp=2.5, **kw)
    assert a.equals(b) and a.arbitration_id == 0x183 and not a.is_extended_id
    with pytest.raises(CodecError, match=r"THRUSTER_STATUS_3: 2 value\(s\) given, expected 6"):
        codec.encode(1.0, 2.0)
    with pytest.raises(CodecError, match=r"THRUSTER_STATUS_3\.Current: value is NaN"):
        codec.encode(1.0, 2.0, float("nan"), 20.0, 0, 0)
    with pytest.raises(CodecError, match=r"not numbers.*Temperature"):
        codec.encode(1.0, 2.0, 0.5, "hot", 0, 0)


def test_thruster_command_helper_matches_encode():
    for i in range(1, 9):
        a = encode_thruster_command(i, -2.5, True, 300, timestamp=1.0)
        b = encode(f"THRUSTER_CMD_{i}", timestamp=1.0, Setpoint=-2.5, Arm=1, Counter=300)
        assert a.equals(b)


def _slots(msg: can.Message) -> dict:
    return {name: getattr(msg, name) for name in can.Message.__slots__ if name != "__weakref__"}


def test_frames_have_every_attribute_of_a_python_can_message():
    # Frames are built without can.Message.__init__: if python-can adds an attribute, this fails.
    msg = encode("SENSOR_GYRO", timestamp=3.25, P=0.1, Q=-0.2, R=0.3, Counter=4)
    ref = can.Message(arbitration_id=0x311, data=bytes(msg.data), is_extended_id=False, timestamp=3.25)
    assert isinstance(msg, can.Message) and isinstance(msg.data, bytearray)
    assert _slots(msg) == _slots(ref)


def test_deep_copy_of_a_frame_is_a_full_independent_copy():
    msg = encode("SENSOR_DEPTH", timestamp=1.5, Pressure=110000.0, Temperature=18.0, Counter=3)
    msg.channel = "odin"
    dup = copy.deepcopy(msg)
    ref = copy.deepcopy(can.Message(**{k: v for k, v in _slots(msg).items() if k != "dlc"}, dlc=msg.dlc))
    assert _slots(dup) == _slots(ref) == _slots(msg)
    assert dup is not msg and dup.data is not msg.data
    dup.data[0] ^= 0xFF
    assert msg.data != dup.data  # the copy owns its bytes


def test_virtual_bus_delivers_equal_frames():
    from odin_fc.protocol.can import open_bus

    a, b = open_bus("virtual:packers-test"), open_bus("virtual:packers-test")
    try:
        sent = encode_thruster_command(5, 1.25, True, 42, timestamp=0.5)
        a.send(sent)
        got = b.recv(1.0)
        assert got is not None and got is not sent and got.equals(sent, check_channel=False)
        assert decode(got) == ("THRUSTER_CMD_5", {"Setpoint": 1.25, "Arm": 1, "Counter": 42})
    finally:
        a.shutdown()
        b.shutdown()


UNSUPPORTED_DBC = """VERSION ""
BS_:
BU_: A
BO_ 100 BIG: 8 A
 SG_ Be : 7|16@0- (0.5,1) [-100|100] "" A
 SG_ Counter : 39|8@0+ (1,0) [0|255] "" A
BO_ 101 FLOATY: 8 A
 SG_ F : 0|32@1- (1,0) [-1000|1000] "" A
BO_ 102 UNBOUNDED: 8 A
 SG_ U : 0|16@1- (0.1,0) [0|0] "" A
BO_ 103 TOO_WIDE: 8 A
 SG_ W : 0|8@1+ (1,0) [0|1000] "" A
SIG_VALTYPE_ 101 F : 1;
"""


def _test_db() -> Database:
    db = cantools.database.load_string(UNSUPPORTED_DBC, database_format="dbc", strict=False)
    assert isinstance(db, Database)
    return db


@pytest.mark.parametrize(
    ("name", "values"),
    [
        ("BIG", {"Be": 12.5, "Counter": 260}),
        ("BIG", {"Be": -1e9, "Counter": 3}),
        ("FLOATY", {"F": 12.345}),
        ("TOO_WIDE", {"W": 200}),
    ],
)
def test_layouts_the_packers_cannot_express_fall_back_to_cantools(name, values):
    db = _test_db()
    dbc = db.get_message_by_name(name)
    codec = MessageCodec(dbc)
    assert not codec.fast
    clamped = {}
    for (key, lo, hi, wrap), v in zip(codec.fields, [values[s] for s in codec.signal_names], strict=True):
        clamped[key] = int(v) % wrap if wrap else min(max(v, lo), hi)
    expected = bytes(dbc.encode(clamped, scaling=True, padding=False, strict=False))
    assert codec.pack([values[s] for s in codec.signal_names]) == expected
    assert codec.unpack(expected) == dbc.decode(expected, decode_choices=False)


def test_unbounded_signal_is_not_packed_by_the_tables():
    # A DBC range [0|0] means "no range" to cantools: clamping cannot bound the raw value, so the
    # generated packer (which packs ``raw & mask``) must not be used for it.
    db = _test_db()
    dbc = db.get_message_by_name("UNBOUNDED")
    assert dbc.signals[0].minimum is None
    codec = MessageCodec(dbc)
    assert not codec.fast
    assert codec.pack([12.3]) == bytes(dbc.encode({"U": 12.3}, strict=False))


def test_generated_source_is_readable_and_derived_from_the_dbc():
    codec = message_codec("THRUSTER_CMD_1")
    assert "def pack(v0, v1, v2)" in codec.source and "0.001" in codec.source and "<< 24" in codec.source
