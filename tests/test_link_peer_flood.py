"""A flood of junk from many UDP ports must not push the ground station out of the link's peer table.

The vehicle answers (telemetry, COMMAND_ACK) every peer heard in the last 30 s, at most MAX_PEERS of
them. Found while fuzzing: junk from 8 new ports (no key, not even MAVLink) evicted the signed
ground station, so the ack of its next command went to the junk senders and never to it.
"""

from __future__ import annotations

import random
import socket

from test_mavlink_fixtures import FakeExecutor, make_plan

from odin_fc.link import LinkConfig, MavlinkLink, PlanStore
from odin_fc.link.udp import MAX_PEERS
from odin_fc.protocol.mavlink import dialect as load_dialect
from odin_fc.protocol.mavlink.signing import key_from_passphrase, signing_timestamp

D = load_dialect()
KEY = key_from_passphrase("odin-peer-flood")


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    return s


def _received(sock: socket.socket, parser) -> list:
    out = []
    sock.settimeout(0.05)
    while True:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            return out
        out += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def test_junk_from_many_ports_does_not_evict_the_signed_ground_station():
    store = PlanStore(None)
    store.replace(make_plan(20))
    link = MavlinkLink(store, None, LinkConfig(endpoint="udpin:127.0.0.1:0", signing_key=KEY))
    executor = FakeExecutor(store)
    gcs, junk = _socket(), [_socket() for _ in range(3 * MAX_PEERS)]
    mav = D.MAVLink(None, 255, 190)
    s = mav.signing
    s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = KEY, True, 0, signing_timestamp()
    parser = D.MAVLink(None, 255, 190)
    rng = random.Random(4)
    now = 0.0
    try:
        def tick() -> list:
            nonlocal now
            now += 0.02
            commands = link.poll(now)
            for cmd in commands:
                link.reply(cmd, executor.handle(cmd))
            link.publish(executor.telemetry(now))
            return commands

        heartbeat = mav.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.sendto(heartbeat.pack(mav), link.address)
        tick()
        _received(gcs, parser)
        # The ground's ARM, then junk (random bytes, unsigned MAVLink) from many ports, in one tick.
        arm = mav.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        gcs.sendto(arm.pack(mav), link.address)
        plain = D.MAVLink(None, 255, 190)
        for i, j in enumerate(junk):
            data = rng.randbytes(40) if i % 2 else plain.heartbeat_encode(6, 8, 0, 0, 0).pack(plain)
            j.sendto(data, link.address)
        assert tick() and executor.handled[-1].name == "ARM"
        got = _received(gcs, parser)
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert [a.command for a in acks] == [D.MAV_CMD_COMPONENT_ARM_DISARM], [m.get_type() for m in got]
        # And the telemetry keeps coming while the junk goes on.
        for _ in range(10):
            for j in junk:
                j.sendto(rng.randbytes(30), link.address)
            tick()
        assert any(m.get_type() == "ATTITUDE" for m in _received(gcs, parser))
    finally:
        link.close()
        for sock in [gcs, *junk]:
            sock.close()
