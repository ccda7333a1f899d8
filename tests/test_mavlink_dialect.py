"""The ODIN MAVLink dialect: the committed mavgen output matches the XML, and pymavlink finds it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from odin_fc.protocol.mavlink import GENERATED_DIR, SITE_DIR, XML_PATH, dialect
from odin_fc.protocol.mavlink.plan_items import CRITERION_CODES, PLAN_MISSION_TYPE
from odin_fc.protocol.mavlink.regenerate import comparable_lines, generate


def test_committed_module_is_what_mavgen_makes_of_the_xml(tmp_path):
    fresh = generate(tmp_path)
    committed = GENERATED_DIR / "odin.py"
    a, b = comparable_lines(committed), comparable_lines(fresh)
    assert a == b, (
        f"{committed} is out of date with {XML_PATH}: run `python -m odin_fc.protocol.mavlink.regenerate`"
    )


def test_dialect_has_the_plan_messages_on_pymavlinks_common_xml():
    d = dialect()
    assert d.__name__ == "pymavlink.dialects.v20.odin"
    assert d.MAVLINK_MSG_ID_ODIN_PLAN_ITEM == 50200
    assert d.MAVLINK_MSG_ID_ODIN_PLAN_STATUS == 50201
    assert d.MAV_MISSION_TYPE_ODIN_THRUST_PLAN == PLAN_MISSION_TYPE
    for name, code in CRITERION_CODES.items():
        assert d.enums["ODIN_PLAN_CRITERION"][code].name.endswith(name.upper().replace("-", "_"))
    # Built on pymavlink 2.4.50's common.xml, which has no plan-identity fields: the link must not
    # rely on them (ODIN_PLAN_STATUS carries the identity instead).
    assert "opaque_id" not in d.MAVLink_mission_count_message.fieldnames
    assert "opaque_id" not in d.MAVLink_mission_ack_message.fieldnames
    assert "mission_id" not in d.MAVLink_mission_current_message.fieldnames


def test_dialect_xmls_are_pymavlinks_own_copies():
    import pymavlink

    shipped = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"
    for name in ("common.xml", "standard.xml", "minimal.xml"):
        assert (XML_PATH.parent / name).read_bytes() == (shipped / name).read_bytes(), name


# Standard MAVLink ESC messages, declared in odin.xml: id, CRC_EXTRA, payload length (no extensions).
# CRC_EXTRA and length as in the generated MAVLink C headers (MAVLINK_MSG_ID_ESC_INFO_CRC 251, _LEN 46;
# MAVLINK_MSG_ID_ESC_STATUS_CRC 10, _LEN 57).
STANDARD_ESC = {"ESC_INFO": (290, 251, 46), "ESC_STATUS": (291, 10, 57)}


def test_esc_messages_match_the_standard_definition():
    d = dialect()
    for name, (msg_id, crc_extra, length) in STANDARD_ESC.items():
        cls = d.mavlink_map[msg_id]
        assert cls.msgname == name
        assert cls.crc_extra == crc_extra, name
        assert cls.unpacker.size == length, name  # the struct pymavlink packs the payload with
    assert d.MAVLink_esc_info_message.fieldnames == [
        "index", "time_usec", "counter", "count", "connection_type", "info", "failure_flags",
        "error_count", "temperature"]
    assert d.MAVLink_esc_status_message.fieldnames == ["index", "time_usec", "rpm", "voltage", "current"]
    flags = {v.name: k for k, v in d.enums["ESC_FAILURE_FLAGS"].items()}
    assert (flags["ESC_FAILURE_OVER_CURRENT"], flags["ESC_FAILURE_OVER_TEMPERATURE"],
            flags["ESC_FAILURE_INCONSISTENT_CMD"], flags["ESC_FAILURE_MOTOR_STUCK"],
            flags["ESC_FAILURE_GENERIC"]) == (1, 4, 16, 32, 64)
    assert d.ESC_CONNECTION_TYPE_CAN == 4


def test_esc_info_packs_to_the_standard_length():
    d = dialect()
    tx, rx = d.MAVLink(None, 1, 1), d.MAVLink(None, 255, 190)
    msg = d.MAVLink_esc_info_message(4, 123456, 7, 8, d.ESC_CONNECTION_TYPE_CAN, 0b1011,
                                     [0, 1, 64, 32], [0, 0, 0, 9], [2500, 32767, -100, 0])
    buf = msg.pack(tx)
    assert buf[1] == 46  # payload length byte of the MAVLink 2 header (no trailing zeros to trim here)
    got = rx.parse_buffer(buf)[0]
    assert (got.index, got.info, list(got.failure_flags), list(got.temperature)) == \
        (4, 0b1011, [0, 1, 64, 32], [2500, 32767, -100, 0])


def test_plan_status_round_trips():
    d = dialect()
    tx, rx = d.MAVLink(None, 1, 1), d.MAVLink(None, 255, 190)
    msg = d.MAVLink_odin_plan_status_message(255, 190, d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK,
                                             PLAN_MISSION_TYPE, 0xCAFEF00D, 10000,
                                             d.MAV_MISSION_ACCEPTED, d.MISSION_STATE_NOT_STARTED)
    got = rx.parse_buffer(msg.pack(tx))[0]
    assert (got.plan_id, got.n_knots, got.trigger, got.result) == \
        (0xCAFEF00D, 10000, d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK, d.MAV_MISSION_ACCEPTED)


def test_mode_enum_is_the_executor_mode():
    from odin_fc.messages import Mode

    d = dialect()
    names = {k: v.name for k, v in d.enums["ODIN_MODE"].items() if not v.name.endswith("ENUM_END")}
    assert names == {m.value: f"ODIN_MODE_{m.name}" for m in Mode}


def test_plan_item_round_trips_through_pack_and_parse():
    d = dialect()
    tx, rx = d.MAVLink(None, 255, 190), d.MAVLink(None, 1, 1)
    msg = d.MAVLink_odin_plan_item_message(1, 1, 9999, PLAN_MISSION_TYPE, 0xDEADBEEF, 12.5,
                                           [float(i) - 4 for i in range(8)], 0b110, 2, 0x01020304)
    out = rx.parse_buffer(msg.pack(tx))
    assert out is not None and len(out) == 1
    got = out[0]
    assert (got.seq, got.plan_id, got.time, got.failed_mask, got.criterion, got.params_hash) == \
        (9999, 0xDEADBEEF, 12.5, 0b110, 2, 0x01020304)
    assert list(got.thrust) == [float(i) - 4 for i in range(8)]


def test_sitecustomize_registers_the_dialect_in_another_process():
    env = dict(os.environ, PYTHONPATH=str(SITE_DIR))
    env.pop("MAVLINK20", None)
    code = ("import os; from pymavlink import mavutil; mavutil.set_dialect('odin'); "
            "print(os.environ['MAVLINK20'], mavutil.mavlink.MAVLINK_MSG_ID_ODIN_PLAN_ITEM)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "50200"]


def test_mode_numbers_follow_ardusub_where_the_meaning_matches():
    """MAVProxy and QGroundControl name a submarine's custom modes by ArduSub's table (pymavlink's)."""
    from pymavlink import mavutil

    from odin_fc.protocol.modes import ARDUSUB_NAMES, Mode

    ardusub = mavutil.mode_mapping_bynumber(12)  # MAV_TYPE_SUBMARINE
    for mode in Mode:
        if mode in ARDUSUB_NAMES:
            assert ardusub[int(mode)] == ARDUSUB_NAMES[mode], mode
        else:  # no ArduSub counterpart: a number ArduSub does not use, never a misleading name
            assert int(mode) not in ardusub, mode
    assert len({int(m) for m in Mode}) == len(Mode)
    assert ARDUSUB_NAMES[Mode.SURFACE] == "SURFACE" and ARDUSUB_NAMES[Mode.PLAYBACK] == "AUTO"
