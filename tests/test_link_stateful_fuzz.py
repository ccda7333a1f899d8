"""Stateful fuzzing of the vehicle link (bench_link_fuzz.run_stateful) and the defects it found.

Uploads whole, partial, split across batches, out of order, interleaved by several ground stations,
in every executor mode; commands, PARAM_SETs and message intervals with NaN/inf/huge values for
every command, parameter and stream; SETUP_SIGNING over the unsigned link. After every batch:
nothing raised, the stored plan is one of the valid plans offered and never changes in PLAYBACK,
the transfer, command and parameter state is bounded, stream rates are finite; afterwards the
legit ground station still uploads a plan and gets a command through.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import bench_link_fuzz as fuzz

from odin_fc.link import command_handler
from odin_fc.link.mission_handler import MissionHandler
from odin_fc.messages import Mode

D = fuzz.D


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_short_stateful_run_finds_nothing(seed):
    r = fuzz.run_stateful(15_000, seed)
    assert r.packets >= 15_000
    assert set(r.per_class) == set(fuzz.STATEFUL_CLASSES)
    assert r.crashes == 0 and r.handler_errors == 0, r.crash_samples
    assert r.violations == []
    assert r.plans_stored > 0 and r.max_transfer_items > 0  # uploads really ran through the link
    assert r.legit_upload_after and r.legit_command_after


def test_the_stateful_harness_notices_uploads_during_playback(monkeypatch):
    """The harness can fail: with the playback rule removed it sees plans replaced in PLAYBACK."""
    monkeypatch.setattr(MissionHandler, "_playback_running", lambda self: False)
    r = fuzz.run_stateful(15_000, 2)
    assert any("during PLAYBACK" in v for v in r.violations), r.violations


def test_the_stateful_harness_notices_a_handler_error(monkeypatch):
    """The harness can fail: with no upper bound on the interval, GET_MESSAGE_INTERVAL cannot pack."""
    monkeypatch.setattr(command_handler, "MAX_INTERVAL_US", math.inf)
    r = fuzz.run_stateful(15_000, 1)
    assert r.handler_errors > 0


def _acks(fz, kind):
    return [m for m in fz.replies() if m.get_type() == kind]


def test_a_message_interval_too_long_to_report_is_denied_and_get_still_answers():
    """Found by run_stateful (seed 1): SET_MESSAGE_INTERVAL of 3.4e38 µs was accepted, then
    GET_MESSAGE_INTERVAL raised struct.error packing interval_us (an int32): no COMMAND_ACK."""
    fz = fuzz.StatefulFuzzer(1)
    fz.setup()
    L = fz.legit
    fz.replies()
    for interval in (3.4e38, 2.0**31, math.inf):
        fz.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                            D.MAVLINK_MSG_ID_ATTITUDE, interval, 0, 0, 0, 0, 0), False)
        fz.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                            D.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), False)
        acks = _acks(fz, "COMMAND_ACK")
        assert [a.command for a in acks] == [D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAV_CMD_GET_MESSAGE_INTERVAL]
        assert acks[0].result == D.MAV_RESULT_DENIED and acks[1].result == D.MAV_RESULT_ACCEPTED
    assert fz.link._telemetry.rates["ATTITUDE"] == fuzz.DEFAULT_RATES["ATTITUDE"]
    fz.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                        D.MAVLINK_MSG_ID_ATTITUDE, 2e9, 0, 0, 0, 0, 0), False)
    fz.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                        D.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0), False)
    replies = fz.replies()
    assert [m.interval_us for m in replies if m.get_type() == "MESSAGE_INTERVAL"] == [2_000_000_000]  # 33 min


def test_an_upload_begun_before_playback_cannot_complete_during_it():
    """Found by run_stateful (seed 2): MISSION_COUNT is refused in PLAYBACK, but a transfer begun
    in DIVE took its remaining knots in PLAYBACK and replaced the stored plan mid-playback."""
    fz = fuzz.StatefulFuzzer(1)
    fz.setup()
    before = fz.store.current().plan_id
    wire = next(w for w in fz.valid.values() if w.n_knots == 33)
    mav = fz.legit
    count = mav.mission_count_encode(1, 1, 33, fuzz.PLAN_MISSION_TYPE)
    fz.executor.mode = Mode.DIVE
    fz.poll()
    fz.replies()
    fz.deliver([(fuzz.LEGIT_ADDR, fz.pack(mav, [count, *fz.items(mav, wire, list(range(10)))]))])
    assert fz.link._mission._receiver.active
    fz.executor.mode = Mode.PLAYBACK
    fz.poll()
    fz.deliver([(fuzz.LEGIT_ADDR, fz.pack(mav, fz.items(mav, wire, list(range(10, 33)))))])
    for _ in range(3):
        fz.poll()
    assert fz.store.current().plan_id == before
    assert not fz.link._mission._receiver.active
    acks = [m for m in fz.replies() if m.get_type() == "MISSION_ACK"]
    assert [a.type for a in acks] == [D.MAV_MISSION_DENIED]
    # After playback the same upload goes through.
    fz.executor.mode = Mode.PLAN_END_HOLD
    fz.poll()
    fz.deliver([(fuzz.LEGIT_ADDR, fz.pack(mav, [count, *fz.items(mav, wire, list(range(33)))]))])
    fz.poll()
    assert fz.store.current().plan_id == wire.plan_id
