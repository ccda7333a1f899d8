"""The ground station facing a broken or hostile vehicle: a clear LinkError within its timeout, never a
traceback of another kind, never a hang, never unbounded memory.

Scripted vehicles (tests/hostile_vehicle.py) answer the ground's uploads, downloads, commands and
parameter requests with out-of-range sequence numbers, acknowledgements of another plan, endless
re-requests, STATUSTEXT floods and seeded random garbage (every message type the ground waits for,
with random fields). Each operation must return or raise :class:`LinkError` within a bound computed
from its documented timeouts.
"""

from __future__ import annotations

import random
import time
from typing import Any

import pytest
from hostile_vehicle import Behaviour, D, HostileVehicle, Reply
from test_mavlink_fixtures import make_plan

from ground_station.link import (
    GroundConnection,
    LinkError,
    command_long,
    download_plan,
    param_list,
    param_set,
    transfer,
)
from ground_station.link.statustext import MAX_PENDING_TEXT_CHUNKS, MAX_TEXT_CHUNKS
from ground_station.mission.monitor import TelemetryMonitor
from odin_fc.protocol.mavlink.plan_items import PLAN_MISSION_TYPE, wire_plan

WIRE = wire_plan(make_plan(3))
SLACK = 1.5  # s: scheduling on a shared 2-core machine


def upload_bound(retries: int) -> float:
    """The longest an upload attempt may take (transfer.attempt_deadline) plus slack."""
    return transfer.attempt_deadline(WIRE.n_knots, retries) + SLACK


class OutOfRangeRequests(Behaviour):
    """Asks for knots the plan does not have (count, count + 1, 65535), every tick, never acks."""

    def __init__(self) -> None:
        self.count: int | None = None

    def on_message(self, msg: Any, out: Reply) -> None:
        if msg.get_type() == "MISSION_COUNT":
            self.count = int(msg.count)

    def tick(self, out: Reply, now: float) -> None:
        if self.count is not None:
            for seq in (self.count, self.count + 1, 65535):
                out.mav.mission_request_int_send(255, 190, seq, PLAN_MISSION_TYPE)


class EndlessRequests(Behaviour):
    """Asks for knot 0 again and again (a legal-looking request), never acks."""

    def __init__(self) -> None:
        self.started = False

    def on_message(self, msg: Any, out: Reply) -> None:
        self.started = self.started or msg.get_type() == "MISSION_COUNT"

    def tick(self, out: Reply, now: float) -> None:
        if self.started:
            out.mav.mission_request_int_send(255, 190, 0, PLAN_MISSION_TYPE)


class AcksAnotherPlan(Behaviour):
    """Takes every knot, then says ACCEPTED naming a plan that is not ours, every tick."""

    def __init__(self) -> None:
        self.count: int | None = None
        self.asked = False

    def on_message(self, msg: Any, out: Reply) -> None:
        if msg.get_type() == "MISSION_COUNT":
            self.count = int(msg.count)
            for seq in range(self.count):
                out.mav.mission_request_int_send(255, 190, seq, PLAN_MISSION_TYPE)
            self.asked = True

    def tick(self, out: Reply, now: float) -> None:
        if self.asked:
            out.mav.mission_ack_send(255, 190, D.MAV_MISSION_ACCEPTED, PLAN_MISSION_TYPE)
            out.mav.odin_plan_status_send(255, 190, D.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK, PLAN_MISSION_TYPE,
                                          0x0BAD0BAD, 3, D.MAV_MISSION_ACCEPTED, 0)


class TextFlood(Behaviour):
    """Chunked STATUSTEXT that never ends (50-character chunks), under many ids."""

    def tick(self, out: Reply, now: float) -> None:
        for ident in range(1, 40):
            out.mav.statustext_send(D.MAV_SEVERITY_INFO, b"x" * 50, ident, 0)


class RandomVehicle(Behaviour):
    """Seeded garbage: random bytes and every message type the ground waits for with random fields."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def tick(self, out: Reply, now: float) -> None:
        for _ in range(8):
            self.one(out)

    def one(self, out: Reply) -> None:
        r, m = self.rng, out.mav
        kind = r.randrange(11)
        f = [r.choice((0.0, 1.0, -1.0, float("nan"), float("inf"), 3.4e38)) for _ in range(4)]
        if kind == 0:
            out.raw(r.randbytes(r.randint(1, 280)))
        elif kind == 1:
            m.mission_request_int_send(r.choice((0, 255)), r.choice((0, 190)), r.randrange(65536),
                                       r.choice((PLAN_MISSION_TYPE, 0, 255)))
        elif kind == 2:
            m.mission_ack_send(255, 190, r.randrange(256), r.choice((PLAN_MISSION_TYPE, 0)))
        elif kind == 3:
            m.odin_plan_status_send(r.choice((0, 255)), 190, r.randrange(256), PLAN_MISSION_TYPE,
                                    r.getrandbits(32), r.randrange(65536), r.randrange(256), r.randrange(256))
        elif kind == 4:
            m.command_ack_send(r.randrange(65536), r.randrange(256), 0, 0, 255, 190)
        elif kind == 5:
            name = r.choice((b"DIVE_DEPTH", b"\xff\xfe", b"", r.randbytes(16)))
            m.param_value_send(name, f[0], r.randrange(256), r.randrange(65536), r.randrange(65536))
        elif kind == 6:
            m.statustext_send(r.randrange(256), r.randbytes(50), r.randrange(65536), r.randrange(256))
        elif kind == 7:
            m.mission_count_send(255, 190, r.randrange(65536), PLAN_MISSION_TYPE)
        elif kind == 8:
            m.odin_plan_item_send(255, 190, r.randrange(65536), PLAN_MISSION_TYPE, r.getrandbits(32), f[0],
                                  [r.choice(f) for _ in range(8)], r.randrange(256), r.randrange(256),
                                  r.getrandbits(32))
        elif kind == 9:
            m.attitude_send(r.getrandbits(32), *f[:3], *f[:3])
        else:
            m.heartbeat_send(r.randrange(256), r.randrange(256), r.randrange(256), r.getrandbits(32),
                             r.randrange(256))


def run_bounded(fn, bound: float) -> tuple[Any, float]:
    """``fn()``'s result (or its LinkError) and the seconds it took; anything else fails the test."""
    t0 = time.monotonic()
    try:
        result: Any = fn()
    except LinkError as exc:
        result = exc
    elapsed = time.monotonic() - t0
    assert elapsed <= bound, f"took {elapsed:.1f} s > {bound:.1f} s"
    return result, elapsed


@pytest.mark.parametrize("behaviour", [OutOfRangeRequests, EndlessRequests, AcksAnotherPlan])
def test_an_upload_to_a_vehicle_that_never_finishes_fails_within_its_deadline(behaviour):
    with HostileVehicle(behaviour()) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        result, _ = run_bounded(lambda: OPERATIONS["upload"](gc), upload_bound(1))
        assert isinstance(result, LinkError), result
        assert not vehicle.errors


def test_an_upload_acknowledged_for_another_plan_says_so():
    with HostileVehicle(AcksAnotherPlan()) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        result, _ = run_bounded(lambda: OPERATIONS["upload"](gc), upload_bound(1))
        assert isinstance(result, LinkError) and "0x0bad0bad" in str(result), result


def test_an_endless_chunked_statustext_keeps_bounded_memory():
    with HostileVehicle(TextFlood()) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            gc.recv(0.05)
        assert vehicle.out.sent > 1000
        pending = gc._texts.pending
        assert len(pending) <= MAX_PENDING_TEXT_CHUNKS
        assert all(len(t) <= MAX_TEXT_CHUNKS * 50 for t in pending.values())
        assert gc.text_count > 0  # over-long texts are cut and kept, not dropped in silence
        assert not vehicle.errors


def test_the_mission_monitor_joins_texts_in_bounded_memory_too():
    mon = TelemetryMonitor()
    mav = D.MAVLink(None, 1, 1)
    parser = D.MAVLink(None, 255, 190)
    for k in range(20_000):
        buf = mav.statustext_encode(D.MAV_SEVERITY_INFO, b"y" * 50, 1 + k % 40, 0).pack(mav)
        mon.handle(parser.parse_buffer(buf)[0])
    assert len(mon._texts.pending) <= MAX_PENDING_TEXT_CHUNKS
    assert sum(len(t) for t in mon._texts.pending.values()) <= MAX_PENDING_TEXT_CHUNKS * MAX_TEXT_CHUNKS * 50
    assert mon.events  # the cut and evicted texts are events, not lost
    for chunk in (b"z" * 50, b"end"):  # a normal chunked text still works after the flood
        buf = mav.statustext_encode(D.MAV_SEVERITY_INFO, chunk, 999, 0).pack(mav)
        mon.handle(parser.parse_buffer(buf)[0])
    assert mon.events[-1][1] == "z" * 50 + "end"


OPERATIONS = {
    "upload": lambda gc: transfer.upload_plan(gc, WIRE, attempts=1, retries=1),
    "download": lambda gc: download_plan(gc),
    "command": lambda gc: command_long(gc, D.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), timeout=0.3, attempts=2),
    "param_list": lambda gc: param_list(gc, timeout=2.0),
    "param_set": lambda gc: param_set(gc, "DIVE_DEPTH", 1.0, attempts=2),
}
BOUNDS = {
    "upload": upload_bound(1),
    "download": (transfer.MAX_RETRIES + 1) * transfer.OVERALL_TIMEOUT
    + transfer.DOWNLOAD_STALL_RETRIES * transfer.ITEM_TIMEOUT + SLACK,
    "command": 2 * 0.3 + SLACK,
    "param_list": 2.0 + SLACK,
    "param_set": 2 * 1.0 + SLACK,
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("seed", [1, 2])
def test_every_operation_against_a_random_vehicle_ends_with_a_result_or_a_link_error(seed):
    with HostileVehicle(RandomVehicle(seed)) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        for name, op in OPERATIONS.items():
            run_bounded(lambda op=op: op(gc), BOUNDS[name])
        assert vehicle.out.sent > 500, vehicle.out.sent
        assert not vehicle.errors


def test_the_harness_notices_a_ground_station_that_raises_on_garbage(monkeypatch):
    """The harness can fail: a parameter reader that assumes param_id is ASCII (pymavlink puts a
    replacement character for each byte that is not) raises out of param_list, and the run says so."""
    from ground_station.link import operations

    monkeypatch.setattr(operations, "_name", lambda msg: msg.param_id.encode("ascii").decode().rstrip("\x00"))
    with HostileVehicle(RandomVehicle(5)) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        with pytest.raises(UnicodeEncodeError):
            for _ in range(5):
                run_bounded(lambda: param_list(gc, timeout=2.0), BOUNDS["param_list"])


class FrozenSimulator(Behaviour):
    """A simulator that answers every ODIN_SIM_STEP at once, but its clock never moves."""

    def on_message(self, msg: Any, out: Reply) -> None:
        if msg.get_type() == "ODIN_SIM_STEP":
            out.mav.odin_sim_clock_send(msg.seq, 20_000, 1, D.ODIN_SIM_CLOCK_STATE_PAUSED, 0)


def test_a_lockstep_clock_that_never_advances_is_an_error_not_a_hang():
    """Found here: with a simulator that answers grants without running, every wait on the
    lockstep clock (a command's ack, a pump) lasted for ever: its deadline is vehicle time."""
    from ground_station.link.clock import MAX_STALLED_GRANTS, ClockError, LockstepClock

    with HostileVehicle(FrozenSimulator()) as sim, GroundConnection(sim.url) as sim_gc:
        sim_gc.wait_heartbeat(3)
        clock = LockstepClock(sim_gc, answer_timeout=2.0)
        clock.start(timeout=3.0)
        t0 = time.monotonic()
        with pytest.raises(ClockError, match="without any time passing"):
            clock.pump(sim_gc, 1.0)
        with pytest.raises(ClockError, match="without any time passing"):
            for _ in range(MAX_STALLED_GRANTS + 1):
                clock.idle(sim_gc.conn, 0.05)
        assert time.monotonic() - t0 < 30
        assert not sim.errors


class ServesAPlan(Behaviour):
    """Serves a download of WIRE's knots, with ``tamper(seq, fields)`` applied to each item."""

    def __init__(self, tamper) -> None:
        self.tamper = tamper

    def on_message(self, msg: Any, out: Reply) -> None:
        kind = msg.get_type()
        if kind == "MISSION_REQUEST_LIST":
            out.mav.mission_count_send(255, 190, WIRE.n_knots, PLAN_MISSION_TYPE)
        elif kind == "MISSION_REQUEST_INT" and 0 <= msg.seq < WIRE.n_knots:
            s = msg.seq
            fields = {"mask": WIRE.failed_mask, "criterion": 2, "params_hash": WIRE.params_hash}
            self.tamper(s, fields)
            out.mav.odin_plan_item_send(255, 190, s, PLAN_MISSION_TYPE, WIRE.plan_id, float(WIRE.times[s]),
                                        [float(x) for x in WIRE.thrusts[s]], fields["mask"],
                                        fields["criterion"], fields["params_hash"])


@pytest.mark.parametrize(("tamper", "says"), [
    (lambda s, f: f.update(params_hash=f["params_hash"] ^ (s == 2)), "item 2: failed_mask/criterion"),
    (lambda s, f: f.update(criterion=1 if s == 1 else 2), "item 1: failed_mask/criterion"),
])
def test_a_downloaded_plan_whose_items_disagree_is_refused(tamper, says):
    """Found here: the download took item 0's criterion and parameter tag for all knots (they are
    not in the identity hash), so a plan whose items disagree was returned as if intact."""
    with HostileVehicle(ServesAPlan(tamper)) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        with pytest.raises(LinkError, match=says):
            download_plan(gc)
        assert not vehicle.errors


def test_an_intact_download_from_the_scripted_vehicle_succeeds():
    """The scripted vehicle itself is sound: untampered, the download returns WIRE."""
    with HostileVehicle(ServesAPlan(lambda s, f: None)) as vehicle, GroundConnection(vehicle.url) as gc:
        gc.wait_heartbeat(3)
        got = download_plan(gc)
        assert got is not None and got.same_content(WIRE)
