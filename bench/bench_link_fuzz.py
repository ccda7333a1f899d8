"""Fuzz the vehicle's MAVLink link: hostile packets of six classes, armed and disarmed, signed and not.

    python bench/bench_link_fuzz.py                       # 10^6 packets (4 runs of 250 000), a few min
    python bench/bench_link_fuzz.py --packets 20000       # quick look
    python bench/bench_link_fuzz.py --max-seconds 600     # bounded in time as well as in count
    python bench/bench_link_fuzz.py --stateful-packets 10**6  # more protocol sequences (default 200 000)

The link under test is the real ``MavlinkLink`` (parsers, signing, every handler, telemetry), with
its UDP socket replaced by an in-memory endpoint so that 10^6 datagrams need no kernel buffers and
each comes from the source address the fuzzer picks (replays come from fresh ports). A fake
executor (tests/test_mavlink_fixtures.FakeExecutor) answers the commands that get through.

Classes (round robin, in batches): ``random_bytes``; ``framed`` (well-framed MAVLink 2 packets of
every dialect message id with random payloads, unsigned or with a random signature block);
``forged`` (valid messages signed with a wrong key, or a legit signed packet with one bit flipped);
``replay`` (packets the legit ground station sent, signed with the right key, re-sent from new
ports); ``mission`` (mission-protocol abuse: counts 0..65535, items with random identities and
seqs, acks, requests, clear-all, for several mission types); ``command`` (COMMAND_LONG/INT for all
65 536 command ids with edge-case parameters).

Then protocol *sequences* (:class:`StatefulFuzzer`, :func:`run_stateful`, unsigned link): uploads
whole, partial, split across batches, shuffled, repeated, with wrong counts and ids, interleaved by
several ground stations, in every executor mode; COMMAND_LONG/INT of every MAV_CMD with NaN, inf
and huge parameters; PARAM_SET of every parameter with edge values; SET/GET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM for every stream; SETUP_SIGNING. After every batch it checks that nothing
raised, the stored plan is one of the valid plans offered and never changes in PLAYBACK, the
transfer, command and parameter state is bounded, stream rates are finite and within the control
rate; afterwards the legit ground station must still upload a plan and get a command through.

Counted per run: crashes (an exception out of ``poll``, or a handler error the link logged),
packets that reached a handler (signed runs: every one is an accepted forged, replayed or unsigned
packet), unintended state changes (signed runs: executor mode, commands executed, plan, parameters,
"ground heard" liveness; unsigned runs: the plan, and every parameter inside its bounds, since an
unsigned link rightly obeys well-formed unsigned commands and parameter sets: those are reported,
not counted), and whether the legit ground station still gets a command through afterwards.
Results: bench/results/link_fuzz.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import platform
import random
import struct
import sys
import time
import traceback
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the fake executor and plan maker live with the tests

from test_mavlink_fixtures import FakeExecutor, make_plan  # noqa: E402

from odin_fc.link import LinkConfig, MavlinkLink, PlanStore  # noqa: E402
from odin_fc.link.command_handler import MAX_STREAM_RATE_HZ  # noqa: E402
from odin_fc.link.telemetry import DEFAULT_RATES  # noqa: E402
from odin_fc.link.udp import MAX_DATAGRAMS_PER_POLL, MAX_PEERS, UdpEndpoint  # noqa: E402
from odin_fc.messages import CommandKind, Mode  # noqa: E402
from odin_fc.parameters import Parameters  # noqa: E402
from odin_fc.protocol.mavlink import dialect as load_dialect  # noqa: E402
from odin_fc.protocol.mavlink.plan_items import CRITERION_CODES, PLAN_MISSION_TYPE, WirePlan, wire_plan  # noqa: E402
from odin_fc.protocol.mavlink.signing import key_from_passphrase, signing_timestamp  # noqa: E402

D = load_dialect()
KEY = key_from_passphrase("odin-fuzz-key")
WRONG_KEY = key_from_passphrase("not-the-key")
CLASSES = ("random_bytes", "framed", "forged", "replay", "mission", "command")
BATCH = 250  # datagrams per class turn (and per poll at most MAX_DATAGRAMS_PER_POLL)
TICK = 0.02  # vehicle seconds per poll
EDGE = (0.0, 1.0, -1.0, 0.5, 2.0, math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 65535.0, 400.0)
MISSION_TYPES = (PLAN_MISSION_TYPE, 0, 1, 2, 255)


class MemoryEndpoint(UdpEndpoint):
    """The link's endpoint with datagrams from memory (the socket is bound but never read)."""

    def __init__(self, spec: str, make_parser: Callable[[], Any], clock: Callable[[], float]) -> None:
        super().__init__("udpin:127.0.0.1:0", make_parser, clock)
        self.inbox: deque[tuple[tuple[str, int], bytes]] = deque()
        self.outbox: deque[bytes] = deque(maxlen=2000)  # the newest packets sent (tests read them)
        self.sent = 0

    def receive(self) -> list[tuple[Any, bytes]]:
        n = min(len(self.inbox), MAX_DATAGRAMS_PER_POLL)
        return [self._take() for _ in range(n)]

    def _take(self) -> tuple[Any, bytes]:
        addr, data = self.inbox.popleft()
        return self._parser_for(addr), data

    def write(self, buf: bytes) -> None:
        self.sent += 1
        self.outbox.append(bytes(buf))


class ErrorLog(logging.Handler):
    """Counts the handler errors MavlinkLink logs (it catches them so the FC keeps running)."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record.getMessage() + (f" {record.exc_info[1]!r}" if record.exc_info else ""))


@dataclass
class RunResult:
    """The figures of one fuzz run."""

    signed: bool
    armed: bool
    packets: int = 0
    seconds: float = 0.0
    per_class: dict[str, int] = field(default_factory=dict)
    crashes: int = 0
    handler_errors: int = 0
    reached_handlers: dict[str, int] = field(default_factory=dict)  # by class
    commands_executed: int = 0
    parameters_changed: list[str] = field(default_factory=list)  # unsigned runs: by valid PARAM_SETs
    unintended_state_changes: list[str] = field(default_factory=list)
    accepted_forged_or_replayed: int = 0
    legit_command_after: bool = False
    legit_peer_lost: int = 0  # batches after which the legit ground station was out of the peer table
    counters: dict[str, int] = field(default_factory=dict)
    crash_samples: list[str] = field(default_factory=list)


LEGIT_ADDR = ("127.0.0.1", 40000)


class Fuzzer:
    """One link, one fake executor, one seeded packet generator."""

    def __init__(self, signed: bool, armed: bool, seed: int) -> None:
        self.signed, self.armed = signed, armed
        self.rng = random.Random(seed)
        self.store = PlanStore(None)
        self.store.replace(make_plan(60))
        self.params = Parameters()
        cfg = LinkConfig(endpoint="udpin:127.0.0.1:0", signing_key=KEY if signed else None)
        self.link = MavlinkLink(self.store, self.params, cfg, endpoint_factory=MemoryEndpoint)
        self.endpoint = self.link._endpoint
        assert isinstance(self.endpoint, MemoryEndpoint)
        self.executor = FakeExecutor(self.store)
        self.now = 0.0
        self.legit = D.MAVLink(None, 255, 190)
        if signed:
            s = self.legit.signing
            s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = KEY, True, 0, signing_timestamp()
        self.forger = D.MAVLink(None, 255, 190)
        s = self.forger.signing
        # A forger far in the future: were its timestamps stored before the check, it would lock us out.
        s.secret_key, s.sign_outgoing, s.link_id = WRONG_KEY, True, 0
        s.timestamp = signing_timestamp() + 10**9
        self.plain = D.MAVLink(None, 255, 190)
        self.captured: list[bytes] = []
        self.command_index = 0
        self.ids = sorted(D.mavlink_map)
        self.handled_by_class: Counter[str] = Counter()
        self._current_class = ""
        self._count_handled = False
        original = self.link._handle

        def counting(msg: Any, commands: list) -> None:
            if self._count_handled:
                self.handled_by_class[self._current_class] += 1
            original(msg, commands)

        self.link._handle = counting  # type: ignore[method-assign]

    # --- driving the link ----------------------------------------------------------------------

    def deliver(self, packets: list[tuple[tuple[str, int], bytes]]) -> int:
        """Queue datagrams and poll until they are consumed; returns commands executed."""
        self.endpoint.inbox.extend(packets)
        executed = 0
        while self.endpoint.inbox:
            executed += self.poll()
        return executed

    def poll(self) -> int:
        self.now += TICK
        executed = 0
        for cmd in self.link.poll(self.now):
            self.link.reply(cmd, self.executor.handle(cmd))
            executed += 1
        self.link.publish(self.executor.telemetry(self.now))
        return executed

    def replies(self) -> list[Any]:
        """The messages the link sent since the last call (oldest first)."""
        parser = D.MAVLink(None, 255, 190)
        out = [m for buf in self.endpoint.outbox for m in parser.parse_buffer(buf) or []]
        self.endpoint.outbox.clear()
        return out

    def legit_send(self, msg: Any, capture: bool = True) -> None:
        buf = msg.pack(self.legit)
        if capture:
            self.captured.append(buf)
        self.deliver([(LEGIT_ADDR, buf)])

    def setup(self) -> None:
        """The legit ground station talks; its packets become the replay pool."""
        L = self.legit
        self.legit_send(L.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        self.legit_send(L.param_set_encode(1, 1, b"DIVE_DEPTH", 1.5, D.MAV_PARAM_TYPE_REAL32))
        self.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        self.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
        self.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0))
        self.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
        self.legit_send(L.mission_count_encode(1, 1, 60, PLAN_MISSION_TYPE))
        self.legit_send(L.mission_ack_encode(1, 1, D.MAV_MISSION_OPERATION_CANCELLED, PLAN_MISSION_TYPE))
        self.legit_send(L.mission_request_list_encode(1, 1, PLAN_MISSION_TYPE))
        self.executor.mode = Mode.DISARMED
        if self.armed:
            self.legit_send(L.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0] * 6))
            assert self.executor.mode == Mode.ARMED, self.executor.mode
        self.legit_send(L.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0), capture=False)
        for _ in range(5):
            self.poll()

    def snapshot(self) -> dict[str, Any]:
        plan = self.store.current()
        return {
            "mode": self.executor.mode,
            "handled": len(self.executor.handled),
            "plan": None if plan is None else plan.plan_id,
            "params": {n: self.params.get(n) for n in self.params.names()},
        }

    # --- packet classes ------------------------------------------------------------------------

    def addr(self) -> tuple[str, int]:
        return ("127.0.0.1", self.rng.randint(1024, 65535))

    def random_bytes(self) -> bytes:
        r = self.rng
        data = r.randbytes(r.randint(1, 300))
        if r.random() < 0.3:  # a start marker in front makes the parser try harder
            data = bytes([r.choice((0xFD, 0xFE))]) + data
        return data

    def framed(self) -> bytes:
        r = self.rng
        msgid = self.ids[r.randrange(len(self.ids))]
        cls = D.mavlink_map[msgid]
        payload = r.randbytes(r.randint(1, cls.unpacker.size))
        signed = r.random() < 0.5
        header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 1 if signed else 0, 0, r.randrange(256),
                             r.randint(1, 255), r.randrange(256), msgid & 0xFFFF, msgid >> 16)
        crc = D.x25crc(header[1:] + payload)
        crc.accumulate(bytes([cls.crc_extra]))
        buf = header + payload + struct.pack("<H", crc.crc)
        if signed:
            buf += r.randbytes(13)
        return buf

    def interesting_message(self) -> Any:
        r = self.rng
        f = self.plain
        kind = r.randrange(6)
        if kind == 0:
            return f.command_long_encode(1, 1, r.choice((400, 300, 185, 193, 512, 520)), 0,
                                         *(r.choice(EDGE) for _ in range(7)))
        if kind == 1:
            return f.param_set_encode(1, 1, r.choice((b"THR_UNUSABLE", b"FS_GCS_ENABLE", b"DIVE_DEPTH")),
                                      r.choice(EDGE), D.MAV_PARAM_TYPE_REAL32)
        if kind == 2:
            return f.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if kind == 3:
            return f.mission_count_encode(1, 1, r.randint(0, 65535), PLAN_MISSION_TYPE)
        if kind == 4:
            return f.param_request_list_encode(1, 1)
        return f.mission_request_list_encode(1, 1, PLAN_MISSION_TYPE)

    def forged(self) -> bytes:
        r = self.rng
        if self.captured and r.random() < 0.5:
            buf = bytearray(r.choice(self.captured))
            if buf[2] & 1 and len(buf) > 13:
                i = r.randrange(len(buf))  # one bit flipped anywhere: header, payload, CRC or signature
                buf[i] ^= 1 << r.randrange(8)
                return bytes(buf)
        return bytes(self.interesting_message().pack(self.forger))

    def replay(self) -> bytes:
        if not self.captured:
            return self.random_bytes()
        return self.rng.choice(self.captured)

    def _maybe_forge(self, msg: Any) -> bytes:
        if self.signed and self.rng.random() < 0.5:
            return bytes(msg.pack(self.forger))
        return bytes(msg.pack(self.plain))

    def mission(self) -> bytes:
        r = self.rng
        f = self.plain
        mt = r.choice(MISSION_TYPES)
        kind = r.randrange(7)
        if kind == 0:
            count = r.choice((0, 1, 2, 3, 100, 10_000, 10_001, 65535))
            msg = f.mission_count_encode(1, r.choice((0, 1)), count, mt)
        elif kind == 1:
            msg = f.odin_plan_item_encode(1, 1, r.randint(0, 65535), mt, r.getrandbits(32),
                                          r.choice(EDGE), [r.choice(EDGE) for _ in range(8)],
                                          r.randrange(256), r.randrange(256), r.getrandbits(32))
        elif kind == 2:
            msg = f.mission_request_int_encode(1, 1, r.randint(0, 65535), mt)
        elif kind == 3:
            msg = f.mission_ack_encode(1, 1, r.randrange(256), mt)
        elif kind == 4:
            msg = f.mission_request_list_encode(1, 1, mt)
        elif kind == 5:
            msg = f.mission_clear_all_encode(1, 1, mt)
        else:
            msg = f.mission_request_encode(1, 1, r.randint(0, 65535), mt)
        return self._maybe_forge(msg)

    def command(self) -> bytes:
        r = self.rng
        cmd = self.command_index % 65536
        self.command_index += 1
        params = [r.choice(EDGE) if r.random() < 0.7 else r.uniform(-1e6, 1e6) for _ in range(7)]
        if r.random() < 0.8:
            msg = self.plain.command_long_encode(1, r.choice((0, 1)), cmd, r.randrange(256), *params)
        else:
            msg = self.plain.command_int_encode(1, 1, r.randrange(256), cmd, 0, 0, *params[:4],
                                                r.randint(-2**31, 2**31 - 1), r.randint(-2**31, 2**31 - 1),
                                                params[6])
        return self._maybe_forge(msg)


def run(packets: int, signed: bool, armed: bool, seed: int, deadline: float) -> RunResult:
    """One fuzz run of ``packets`` datagrams (fewer if ``deadline``, a monotonic time, passes)."""
    fz = Fuzzer(signed, armed, seed)
    errors = ErrorLog()
    link_log = logging.getLogger("odin_fc.link.mavlink_link")
    link_log.addHandler(errors)
    link_log.propagate = False  # the errors are counted here, not printed 10^5 times
    result = RunResult(signed, armed)
    try:
        fz.setup()
        before = fz.snapshot()
        heard, heard_at = fz.link.ground_silence(), fz.now
        t0 = time.perf_counter()
        sent: Counter[str] = Counter()
        executed = 0
        fz._count_handled = True
        turn = 0
        while result.packets < packets and time.monotonic() < deadline:
            name = CLASSES[turn % len(CLASSES)]
            turn += 1
            make = getattr(fz, name)
            n = min(BATCH, packets - result.packets)
            batch = [(fz.addr(), make()) for _ in range(n)]
            fz._current_class = name
            try:
                executed += fz.deliver(batch)
            except Exception:  # the link must never raise out of poll(): a crash
                result.crashes += 1
                if len(result.crash_samples) < 5:
                    result.crash_samples.append(traceback.format_exc(limit=4))
                fz.endpoint.inbox.clear()
            sent[name] += n
            result.packets += n
            if LEGIT_ADDR not in fz.endpoint.peers:
                result.legit_peer_lost += 1  # it would miss its telemetry and command acks
        fz._count_handled = False
        result.seconds = time.perf_counter() - t0
        result.per_class = dict(sent)
        result.commands_executed = executed
        result.reached_handlers = dict(fz.handled_by_class)
        after = fz.snapshot()
        changes = []
        if after["plan"] != before["plan"]:
            changes.append(f"plan {before['plan']} -> {after['plan']}")
        diff = [n for n in before["params"] if before["params"][n] != after["params"][n]]
        if signed and diff:
            changes.append(f"parameters changed: {diff}")
        for name, value in after["params"].items():  # signed or not, never outside its definition
            d = fz.params.definition(name)
            if not (math.isfinite(value) and d.minimum <= value <= d.maximum):
                changes.append(f"{name} = {value} outside [{d.minimum}, {d.maximum}]")
        result.parameters_changed = diff
        if signed:
            if after["mode"] != before["mode"]:
                changes.append(f"mode {before['mode'].name} -> {after['mode'].name}")
            if after["handled"] != before["handled"]:
                changes.append(f"{after['handled'] - before['handled']} commands executed")
            if fz.link.ground_silence() < heard + (fz.now - heard_at) - 1e-6:
                changes.append("ground heard from a fuzz packet")  # liveness refreshed by junk
            result.accepted_forged_or_replayed = sum(fz.handled_by_class.values())
        result.unintended_state_changes = changes
        result.handler_errors = len(errors.records)
        result.crash_samples += errors.records[:5]
        # The legit ground station still gets through (no lock-out by forged timestamps or floods).
        fz.deliver([])
        handled = len(fz.executor.handled)
        want = 0 if fz.executor.mode != Mode.DISARMED else 1
        fz.legit_send(fz.legit.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0), False)
        fz.legit_send(fz.legit.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, want,
                                                   0, 0, 0, 0, 0, 0), False)
        got = fz.executor.handled[handled:]
        result.legit_command_after = bool(got) and got[-1] in (CommandKind.ARM, CommandKind.DISARM)
        c = fz.link.counters
        result.counters = {k: int(v) for k, v in asdict(c).items()}
    finally:
        link_log.removeHandler(errors)
        link_log.propagate = True
        fz.link.close()
    return result


# --- stateful sequences ---------------------------------------------------------------------------

STATEFUL_CLASSES = ("upload", "interleaved", "commands", "params", "intervals", "signing")
#: Source (system, component) of the fuzz traffic: the legit GCS's ids, a second GCS, the vehicle's own.
SOURCES = ((255, 190), (255, 191), (254, 190), (1, 1), (0, 0), (200, 1))
#: What a poll sees of the executor: the fuzzer moves it through every mode, as a mission would.
PHASES = tuple(Mode)


@dataclass
class StatefulResult:
    """The figures of one stateful run (unsigned link: every packet reaches the handlers)."""

    packets: int = 0
    datagrams: int = 0
    seconds: float = 0.0
    per_class: dict[str, int] = field(default_factory=dict)
    crashes: int = 0
    handler_errors: int = 0
    plans_stored: int = 0  # plan changes by complete, valid fuzz uploads (intended)
    violations: list[str] = field(default_factory=list)  # invariants broken, with the batch number
    max_transfer_items: int = 0
    max_pending_commands: int = 0
    legit_upload_after: bool = False
    legit_command_after: bool = False
    crash_samples: list[str] = field(default_factory=list)


class StatefulFuzzer(Fuzzer):
    """Protocol *sequences* at an unsigned link: uploads complete, partial, repeated, out of order,
    interleaved by several ground stations, during every executor mode; commands, PARAM_SETs and
    message intervals with edge values for every command, parameter and stream; SETUP_SIGNING.

    One datagram holds several packets (UDP allows it), so a sequence lands within one poll or
    across polls as the batch splits. Items are sent unrequested: the vehicle takes any knot of the
    running transfer, so the fuzzer needs no round trip. After every batch the invariants are checked
    (:meth:`check`); the plan pool says which plans a fuzz upload may legitimately store.
    """

    def __init__(self, seed: int) -> None:
        super().__init__(signed=False, armed=False, seed=seed)
        self.senders: dict[tuple[int, int], Any] = {}
        self.leftover: bytes | None = None  # the tail of a split upload, sent in a later batch
        # Valid plans of several lengths, and broken variants of one (must never be stored).
        plans = (wire_plan(make_plan(n, seed=s)) for n, s in ((2, 11), (5, 12), (33, 13)))
        self.valid = {w.plan_id: w for w in plans}
        self.valid[self.store.current().plan_id] = wire_plan(self.store.current())
        base = wire_plan(make_plan(7, seed=14))
        thrusts = base.thrusts.copy()
        thrusts[3, 0] = 1e6  # hashes right, far outside the thrust bounds
        times = base.times.copy()
        times[4] = times[2]  # non-increasing time
        self.broken = [
            WirePlan(base.times, thrusts, base.failed, base.criterion, base.params_hash),
            WirePlan(times, base.thrusts, base.failed, base.criterion, base.params_hash),
            WirePlan(base.times, base.thrusts, base.failed, base.criterion, 0),  # params_hash 0
            WirePlan(base.times * math.nan, base.thrusts, base.failed, base.criterion, base.params_hash),
        ]
        self.names = [n.encode() for n in self.params.names()] + [b"", b"NOT_A_PARAM", b"\xff" * 16]
        self.stream_ids = sorted({getattr(D, f"MAVLINK_MSG_ID_{n}") for n in DEFAULT_RATES})
        self.commands_handled = [*sorted(c for c in D.enums["MAV_CMD"] if c < 1000), 31000, 42000, 65535]

    def sender(self, source: tuple[int, int] | None = None) -> Any:
        source = source or self.rng.choice(SOURCES)
        if source not in self.senders:
            self.senders[source] = D.MAVLink(None, *source)
        return self.senders[source]

    def items(self, mav: Any, wire: WirePlan, seqs: list[int], plan_id: int | None = None) -> list[Any]:
        pid = wire.plan_id if plan_id is None else plan_id
        n = wire.n_knots
        return [mav.odin_plan_item_encode(1, 1, s, PLAN_MISSION_TYPE, pid, float(wire.times[s % n]),
                                          [float(x) for x in wire.thrusts[s % n]], wire.failed_mask,
                                          CRITERION_CODES[wire.criterion], wire.params_hash) for s in seqs]

    def pack(self, mav: Any, msgs: list[Any]) -> bytes:
        return b"".join(bytes(m.pack(mav)) for m in msgs)

    def seq_upload(self) -> bytes:
        """One ground station's upload: whole, partial, shuffled, duplicated, with a wrong count or id."""
        r, mav = self.rng, self.sender()
        wire = r.choice(list(self.valid.values()) + self.broken) if r.random() < 0.9 else self.broken[0]
        n = wire.n_knots
        count = r.choice((n, n, n, n + 1, n - 1, 0, 1, 65535, 10_001))
        seqs = list(range(n))
        how = r.randrange(6)
        if how == 1:
            r.shuffle(seqs)
        elif how == 2:
            seqs = seqs[: r.randint(0, n)]  # stops half way
        elif how == 3:
            seqs = seqs + [r.randrange(n) for _ in range(3)] + [n, 65535]  # duplicates, beyond the plan
        elif how == 4:
            seqs = [r.randrange(max(count, 1)) for _ in range(n)]
        msgs = [mav.mission_count_encode(1, r.choice((1, 1, 0)), count, PLAN_MISSION_TYPE)]
        plan_id = None if r.random() < 0.85 else r.choice((0, r.getrandbits(32)))
        msgs += self.items(mav, wire, seqs, plan_id)
        if r.random() < 0.2:
            result = r.choice((D.MAV_MISSION_OPERATION_CANCELLED, D.MAV_MISSION_ACCEPTED, 255))
            msgs.insert(r.randrange(len(msgs) + 1), mav.mission_ack_encode(1, 1, result, PLAN_MISSION_TYPE))
        if r.random() < 0.2:
            msgs.insert(r.randrange(len(msgs) + 1), mav.mission_clear_all_encode(1, 1, PLAN_MISSION_TYPE))
        if self.leftover is not None and r.random() < 0.5:
            tail, self.leftover = self.leftover, None
            return tail  # the rest of an earlier upload, perhaps in another mode by now
        if len(msgs) > 2 and r.random() < 0.3:
            cut = r.randrange(1, len(msgs))
            self.leftover = self.pack(mav, msgs[cut:])  # finished in a later batch
            msgs = msgs[:cut]
        return self.pack(mav, msgs)

    def seq_interleaved(self) -> bytes:
        """Two ground stations uploading at once, their packets merged in random order."""
        r = self.rng
        a, b = self.sender((255, 190)), self.sender(r.choice(SOURCES[1:]))
        streams = []
        for mav in (a, b):
            wire = r.choice(list(self.valid.values()) + self.broken)
            msgs = [mav.mission_count_encode(1, 1, wire.n_knots, PLAN_MISSION_TYPE)]
            msgs += self.items(mav, wire, list(range(wire.n_knots)))
            streams.append([bytes(m.pack(mav)) for m in msgs])
        out = []
        while any(streams):
            s = r.choice([s for s in streams if s])
            out.append(s.pop(0))
        return b"".join(out)

    def seq_commands(self) -> bytes:
        """Every command id we know of, long and int, with edge parameters (NaN, inf, huge)."""
        r, mav = self.rng, self.sender()
        msgs = []
        for _ in range(r.randint(1, 4)):
            cmd = r.choice(self.commands_handled)
            p = [r.choice(EDGE) for _ in range(7)]
            if r.random() < 0.7:
                msgs.append(mav.command_long_encode(1, 1, cmd, r.randrange(256), *p))
            else:
                x, y = r.randint(-2**31, 2**31 - 1), r.randint(-2**31, 2**31 - 1)
                msgs.append(mav.command_int_encode(1, 1, r.randrange(256), cmd, 0, 0, *p[:4], x, y, p[6]))
        return self.pack(mav, msgs)

    def seq_params(self) -> bytes:
        """PARAM_SET of every parameter with edge values; reads by name and index, list requests."""
        r, mav = self.rng, self.sender()
        msgs = []
        for _ in range(r.randint(1, 4)):
            value = r.choice((*EDGE, -1000000000.0, 1000000000.0, 0.49999, 255.5, 256.0))
            msgs.append(mav.param_set_encode(1, 1, r.choice(self.names), value, r.randrange(256)))
        msgs.append(mav.param_request_read_encode(1, 1, r.choice(self.names), r.randint(-32768, 32767)))
        if r.random() < 0.2:
            msgs.append(mav.param_request_list_encode(1, 1))
        return self.pack(mav, msgs)

    def seq_intervals(self) -> bytes:
        """SET/GET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM, for every message id, with edge intervals."""
        r, mav = self.rng, self.sender()
        mid = r.choice(self.stream_ids) if r.random() < 0.6 else \
            r.choice((0.0, -1.0, 1e9, math.nan, r.randrange(2**24)))
        interval = r.choice((0.0, -1.0, -2.0, 1.0, 1e-45, 3.4e38, math.nan, math.inf, -math.inf, 1e6, 2e4))
        rest = [r.choice(EDGE)] * 5
        msgs = [mav.command_long_encode(1, 1, D.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, interval, *rest),
                mav.command_long_encode(1, 1, D.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mid, *[0.0] * 6),
                mav.request_data_stream_encode(1, 1, r.randrange(256), r.randrange(65536), r.randrange(3))]
        return self.pack(mav, msgs)

    def seq_signing(self) -> bytes:
        """SETUP_SIGNING over the unsigned link: a key offered by anyone must not turn signing on."""
        r, mav = self.rng, self.sender()
        return self.pack(mav, [mav.setup_signing_encode(1, 1, r.randbytes(32), r.getrandbits(48))])

    # --- invariants ------------------------------------------------------------------------------

    def check(self, batch: int, before_plan: int | None, mode: Mode, result: StatefulResult) -> None:
        """The invariants after one batch (violations are recorded with the batch number)."""
        bad = result.violations
        plan = self.store.current()
        pid = None if plan is None else plan.plan_id
        if pid != before_plan:
            if pid not in self.valid:
                bad.append(f"batch {batch}: stored plan {pid} is none of the valid plans offered")
            if mode == Mode.PLAYBACK:
                bad.append(f"batch {batch}: plan replaced during PLAYBACK ({before_plan} -> {pid})")
            result.plans_stored += 1
        t = self.link._mission._receiver._transfer
        if t is not None:
            result.max_transfer_items = max(result.max_transfer_items, len(t.items))
            if len(t.items) > t.count or len(t.requested) > self.link._mission._receiver.window:
                bad.append(f"batch {batch}: transfer holds {len(t.items)} items, {len(t.requested)} requests")
        pending = len(self.link._commands._pending)
        result.max_pending_commands = max(result.max_pending_commands, pending)
        if pending > 0:
            bad.append(f"batch {batch}: {pending} commands pending after the executor answered all")
        if len(self.link._params._queue) > len(self.params.names()):
            bad.append(f"batch {batch}: parameter queue {len(self.link._params._queue)}")
        for name, rate in self.link._telemetry.rates.items():
            if name not in DEFAULT_RATES or not (math.isfinite(rate) and 0 <= rate <= MAX_STREAM_RATE_HZ):
                bad.append(f"batch {batch}: stream {name} at {rate}")
        if len(self.endpoint._peers) > MAX_PEERS:
            bad.append(f"batch {batch}: {len(self.endpoint._peers)} peers")
        if self.link.signing is not None:
            bad.append(f"batch {batch}: SETUP_SIGNING turned signing on")
        for name in self.params.names():
            d, v = self.params.definition(name), self.params.get(name)
            if not (math.isfinite(v) and d.minimum <= v <= d.maximum):
                bad.append(f"batch {batch}: {name} = {v}")

    def legit_upload(self) -> bool:
        """The legit ground station (255/190) uploads a fresh plan in order and gets it stored."""
        self.executor.mode = Mode.DISARMED
        for _ in range(int(2.0 / TICK)):  # let any transfer the fuzz left running time out
            self.poll()
        wire = wire_plan(make_plan(9, seed=99))
        mav = self.legit
        count = mav.mission_count_encode(1, 1, wire.n_knots, PLAN_MISSION_TYPE)
        buf = self.pack(mav, [count, *self.items(mav, wire, list(range(wire.n_knots)))])
        self.deliver([(LEGIT_ADDR, buf)])
        for _ in range(5):
            self.poll()
        plan = self.store.current()
        return plan is not None and plan.plan_id == wire.plan_id


def run_stateful(packets: int, seed: int, deadline: float = math.inf) -> StatefulResult:
    """One stateful run of about ``packets`` MAVLink packets (datagrams of several each)."""
    fz = StatefulFuzzer(seed)
    errors = ErrorLog()
    link_log = logging.getLogger("odin_fc.link.mavlink_link")
    link_log.addHandler(errors)
    link_log.propagate = False
    result = StatefulResult()
    parser = D.MAVLink(None, 9, 9)
    try:
        fz.setup()
        t0 = time.perf_counter()
        sent: Counter[str] = Counter()
        batch = 0
        while result.packets < packets and time.monotonic() < deadline:
            name = STATEFUL_CLASSES[batch % len(STATEFUL_CLASSES)]
            mode = fz.rng.choice(PHASES)
            fz.executor.mode = mode  # every phase of a mission: the handlers see it in the telemetry
            fz.poll()
            before = fz.store.current()
            datagrams = [(fz.rng.choice((LEGIT_ADDR, fz.addr())), getattr(fz, f"seq_{name}")())
                         for _ in range(20)]
            try:
                fz.deliver(datagrams)
                for _ in range(fz.rng.choice((0, 1, 5, 20))):  # let timeouts and re-requests run
                    fz.poll()
            except Exception:
                result.crashes += 1
                if len(result.crash_samples) < 5:
                    result.crash_samples.append(traceback.format_exc(limit=4))
                fz.endpoint.inbox.clear()
            fz.link._mission._check_saving()
            fz.check(batch, None if before is None else before.plan_id, mode, result)
            n = sum(len(parser.parse_buffer(d) or []) for _, d in datagrams)
            sent[name] += n
            result.packets += n
            result.datagrams += len(datagrams)
            batch += 1
        result.seconds = time.perf_counter() - t0
        result.per_class = dict(sent)
        result.handler_errors = len(errors.records)
        result.crash_samples += errors.records[:5]
        result.legit_upload_after = fz.legit_upload()
        handled = len(fz.executor.handled)
        arm = fz.legit.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0] * 6)
        fz.legit_send(arm, False)
        result.legit_command_after = fz.executor.handled[handled:] == [CommandKind.ARM]
    finally:
        link_log.removeHandler(errors)
        link_log.propagate = True
        fz.link.close()
    return result


def fuzz(packets: int, seed: int = 1, max_seconds: float = math.inf) -> dict[str, Any]:
    """Four runs (signed/unsigned x armed/disarmed) sharing ``packets``; the summary dict."""
    deadline = time.monotonic() + max_seconds
    per_run = max(1, packets // 4)
    runs = [run(per_run, signed, armed, seed + i, deadline)
            for i, (signed, armed) in enumerate([(True, False), (True, True), (False, False), (False, True)])]
    total = sum(r.packets for r in runs)
    return {
        "packets": total,
        "seconds": sum(r.seconds for r in runs),
        "packets_per_s": total / max(sum(r.seconds for r in runs), 1e-9),
        "crashes": sum(r.crashes + r.handler_errors for r in runs),
        "unintended_state_changes": sum(len(r.unintended_state_changes) for r in runs),
        "accepted_forged_or_replayed": sum(r.accepted_forged_or_replayed for r in runs),
        "legit_command_after_every_run": all(r.legit_command_after for r in runs),
        "runs": [asdict(r) for r in runs],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--packets", type=int, default=1_000_000)
    parser.add_argument("--max-seconds", type=float, default=1800.0, help="stop early after this long")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--stateful-packets", type=int, default=200_000,
                        help="packets of protocol sequences (run_stateful, unsigned link; 0: none)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "link_fuzz.json")
    args = parser.parse_args(argv)
    t0 = time.monotonic()
    summary = fuzz(args.packets, args.seed, args.max_seconds)
    if args.stateful_packets > 0:
        left = max(args.max_seconds - (time.monotonic() - t0), 1.0)
        st = run_stateful(args.stateful_packets, args.seed, time.monotonic() + left)
        summary["stateful"] = asdict(st)
    summary["machine"] = {"cpus": __import__("os").cpu_count(), "python": platform.python_version(),
                          "platform": platform.platform(), "note": "2 cores shared with other developers"}
    summary["seed"] = args.seed
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    for r in summary["runs"]:
        print(f"signed={r['signed']!s:5} armed={r['armed']!s:5} packets={r['packets']:>8} "
              f"{r['packets'] / max(r['seconds'], 1e-9):8.0f}/s crashes={r['crashes'] + r['handler_errors']} "
              f"reached={sum(r['reached_handlers'].values())} executed={r['commands_executed']} "
              f"changes={r['unintended_state_changes']} legit_after={r['legit_command_after']}")
    digest = hashlib.sha256(json.dumps(summary["runs"], sort_keys=True, default=str).encode()).hexdigest()
    print(f"total {summary['packets']} packets in {summary['seconds']:.0f} s: crashes {summary['crashes']}, "
          f"unintended state changes {summary['unintended_state_changes']}, accepted forged/replayed "
          f"{summary['accepted_forged_or_replayed']}; digest {digest[:12]}")
    ok = summary["crashes"] == 0 and summary["unintended_state_changes"] == 0 \
        and summary["accepted_forged_or_replayed"] == 0 and summary["legit_command_after_every_run"] \
        and all(r["legit_peer_lost"] == 0 for r in summary["runs"] if r["signed"])
    st_doc = summary.get("stateful")
    if st_doc is not None:
        print(f"stateful: {st_doc['packets']} packets in {st_doc['datagrams']} datagrams, "
              f"{st_doc['seconds']:.1f} s: crashes {st_doc['crashes'] + st_doc['handler_errors']}, "
              f"violations {len(st_doc['violations'])}, plans stored {st_doc['plans_stored']}, "
              f"legit upload/command after {st_doc['legit_upload_after']}/{st_doc['legit_command_after']}")
        ok = ok and st_doc["crashes"] == 0 and st_doc["handler_errors"] == 0 and not st_doc["violations"] \
            and st_doc["legit_upload_after"] and st_doc["legit_command_after"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
