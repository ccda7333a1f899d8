"""Issue 12, security: replays from another port, the vehicle's signing clock, liveness from junk.

Packets are built with a standalone pymavlink MAVLink object and sent from raw UDP sockets, so a
test controls exactly which bytes arrive from which source port.
"""

from __future__ import annotations

import os
import socket
import time

import pytest
from test_mavlink_fixtures import FakeExecutor, free_port, make_plan, running_vehicle, vehicle_url

from ground_station.link import GroundConnection
from odin_fc.link import LinkConfig, MavlinkLink, PlanStore
from odin_fc.link.signing import LinkSigning, Verdict
from odin_fc.messages import Mode
from odin_fc.protocol.mavlink import dialect as load_dialect
from odin_fc.protocol.mavlink.signing import key_from_passphrase, signing_timestamp

KEY = key_from_passphrase("odin-test-passphrase")
D = load_dialect()


def signed_sender(key: bytes = KEY, system: int = 255, component: int = 190, link_id: int = 0,
                  timestamp: int | None = None):
    """A pymavlink MAVLink packer signing with ``key`` (``.pack(msg)`` gives the bytes)."""
    mav = D.MAVLink(None, system, component)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = signing_timestamp() if timestamp is None else timestamp
    return mav


def arm_packet(mav, arm: bool = True) -> bytes:
    return mav.command_long_encode(1, 1, D.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if arm else 0.0,
                                   0, 0, 0, 0, 0, 0).pack(mav)


def gcs_heartbeat(mav) -> bytes:
    return mav.heartbeat_encode(D.MAV_TYPE_GCS, D.MAV_AUTOPILOT_INVALID, 0, 0, D.MAV_STATE_ACTIVE).pack(mav)


def wait_for(cond, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


# --- 1. replay from another UDP port ------------------------------------------------------------


def test_captured_signed_arm_resent_from_a_fresh_port_is_rejected(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle:
        vehicle.link.plans.replace(make_plan(20))
        addr = ("127.0.0.1", vehicle.link.address[1])
        mav = signed_sender()
        hello = gcs_heartbeat(mav)  # packed in order: each packet's timestamp is 1 more
        captured = arm_packet(mav)
        disarm = arm_packet(mav, arm=False)
        with udp() as ground:
            ground.sendto(hello, addr)
            ground.sendto(captured, addr)
            assert wait_for(lambda: vehicle.executor.mode == Mode.ARMED)
            ground.sendto(disarm, addr)
            assert wait_for(lambda: vehicle.executor.mode == Mode.DISARMED)
        handled = len(vehicle.executor.handled)
        for _ in range(20):  # the attacker: the captured bytes, each time from a new source port
            with udp() as attacker:
                attacker.sendto(captured, addr)
        wait_for(lambda: getattr(vehicle.link.counters, "rejected_replay", 0) >= 20, 2.0)
        time.sleep(0.1)
        assert vehicle.executor.mode == Mode.DISARMED
        assert len(vehicle.executor.handled) == handled  # nothing reached the executor
        assert vehicle.link.counters.rejected_replay == 20
        assert vehicle.link.counters.rejected_bad_signature == 0


def test_a_new_stream_far_older_than_the_link_is_a_replay():
    now = [1.7e9]
    signing = LinkSigning(KEY, wall_clock=lambda: now[0], new_stream_window=10.0)
    old = signed_sender(timestamp=signing_timestamp(now[0] - 11.0))
    assert signing.check(gcs_heartbeat(old)) is Verdict.REPLAY
    fresh = signed_sender(timestamp=signing_timestamp(now[0] - 5.0))
    assert signing.check(gcs_heartbeat(fresh)) is Verdict.OK
    assert signing.check(gcs_heartbeat(fresh)) is Verdict.OK  # pymavlink added 1: a newer packet


def test_a_forged_packet_cannot_push_the_stream_timestamp():
    # pymavlink stores the timestamp before checking the signature: a forged packet with a huge
    # timestamp would lock the real ground station out. Here it changes nothing.
    signing = LinkSigning(KEY)
    forged = bytearray(gcs_heartbeat(signed_sender(key=key_from_passphrase("wrong"), timestamp=2**47)))
    assert signing.check(forged) is Verdict.BAD_SIGNATURE
    assert signing.streams == {}
    assert signing.check(gcs_heartbeat(signed_sender())) is Verdict.OK
    unsigned = gcs_heartbeat(signed_sender(key=None))
    assert signing.check(unsigned) is Verdict.UNSIGNED


def test_replay_after_a_restart_is_rejected(tmp_path):
    state = tmp_path / "signing.json"
    first = LinkSigning(KEY, state)
    packet = arm_packet(signed_sender())
    assert first.check(packet) is Verdict.OK
    first.save()
    second = LinkSigning(KEY, state)  # the vehicle restarted
    assert second.check(packet) is Verdict.REPLAY
    assert second.timestamp > first.timestamp  # and its own timestamp did not go backwards


# --- 2. the vehicle's signing timestamp follows the clock --------------------------------------


def test_vehicle_timestamp_follows_the_clock_and_a_new_ground_station_accepts_it(tmp_path):
    start = time.time() - 120.0  # the vehicle started 120 s (simulated) ago
    sim = [0.0]
    store = PlanStore(tmp_path / "plan.json")
    link = MavlinkLink(store, None, LinkConfig(endpoint=f"udpin:127.0.0.1:{free_port()}", signing_key=KEY,
                                               signing_state=tmp_path / "signing.json"),
                       wall_clock=lambda: start + sim[0])
    fake = FakeExecutor(store)
    try:
        for k in range(1201):  # 120 s at 10 Hz, nobody listening
            sim[0] = k * 0.1
            link.poll(sim[0])
            link.publish(fake.telemetry(sim[0]))
        expected = signing_timestamp(start + 120.0)
        sent = link._mav.signing.timestamp
        assert abs(sent - expected) < 100_000, (sent - expected) / 1e5  # within 1 s of the clock
        # A signed ground station started now must accept the vehicle's packets.
        with GroundConnection(f"udpout:127.0.0.1:{link.address[1]}", signing_key=KEY) as gc:
            t0 = time.monotonic()
            got = None
            while got is None and time.monotonic() - t0 < 3.0:
                sim[0] = 120.0 + time.monotonic() - t0
                link.poll(sim[0])
                link.publish(fake.telemetry(sim[0]))
                got = gc.wait("HEARTBEAT", 0.05, lambda m: m.type != D.MAV_TYPE_GCS, from_target=False)
            assert got is not None
            assert gc.signing_counts()["good"] > 0
    finally:
        link.close()
    assert (tmp_path / "signing.json").exists()


def test_timestamp_never_goes_backwards_when_the_clock_does(tmp_path):
    wall = [1.7e9]
    signing = LinkSigning(KEY, tmp_path / "s.json", wall_clock=lambda: wall[0])
    mav = signed_sender()
    signing.setup_sender(mav)
    signing.stamp_outgoing(mav)
    before = mav.signing.timestamp
    wall[0] -= 3600.0  # the clock was set back an hour
    signing.stamp_outgoing(mav)
    assert mav.signing.timestamp >= before
    signing.save()
    wall[0] -= 3600.0
    again = LinkSigning(KEY, tmp_path / "s.json", wall_clock=lambda: wall[0])
    assert again.timestamp > before  # restored from the state file


# --- 4. liveness only from valid GCS heartbeats ------------------------------------------------


def _flood(addr: tuple[str, int], seconds: float, rng_seed: int = 3) -> int:
    import random

    rng = random.Random(rng_seed)
    unsigned = signed_sender(key=None)
    sent = 0
    with udp() as junk:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            junk.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 60))), addr)
            junk.sendto(gcs_heartbeat(unsigned), addr)  # well formed, but not signed
            sent += 2
            time.sleep(0.005)
    return sent


def test_unsigned_junk_does_not_reset_ground_silence(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle:
        addr = ("127.0.0.1", vehicle.link.address[1])
        with udp() as ground:
            ground.sendto(gcs_heartbeat(signed_sender()), addr)
        assert wait_for(lambda: vehicle.link.ground_silence() < 1.0)
        sent = _flood(addr, 2.0)
        assert sent > 100
        assert vehicle.link.ground_silence() >= 1.9
        assert vehicle.link.counters.rejected_unsigned > 0


def test_without_signing_only_gcs_heartbeats_count(tmp_path):
    with running_vehicle(tmp_path) as vehicle:
        addr = ("127.0.0.1", vehicle.link.address[1])
        assert vehicle.link.ground_silence() == float("inf")
        unsigned = signed_sender(key=None)
        with udp() as s:
            s.sendto(os.urandom(40), addr)
            s.sendto(unsigned.heartbeat_encode(D.MAV_TYPE_SUBMARINE, 0, 0, 0, 0).pack(unsigned), addr)
            other = signed_sender(key=None, system=42)
            s.sendto(gcs_heartbeat(other), addr)  # a GCS, but not the one configured (255)
            time.sleep(0.2)
            assert vehicle.link.ground_silence() == float("inf")
            s.sendto(gcs_heartbeat(unsigned), addr)
            assert wait_for(lambda: vehicle.link.ground_silence() < 1.0)


def test_signed_ground_station_keeps_the_link_alive(tmp_path):
    with running_vehicle(tmp_path, signing_key=KEY) as vehicle, \
            GroundConnection(vehicle_url(vehicle), signing_key=KEY) as gc:
        gc.wait_heartbeat(5)
        assert wait_for(lambda: vehicle.link.ground_silence() < 1.0)


@pytest.mark.parametrize("window", [-1.0, float("nan")])
def test_bad_window_is_refused(window):
    with pytest.raises(ValueError):
        LinkConfig(new_stream_window=window)


def test_a_junk_datagram_cannot_swallow_the_next_one(tmp_path):
    """A datagram that starts a packet and ends early is dropped with its datagram: the same peer's
    next datagram (a valid GCS heartbeat) is read on its own (once, 1 in 3 runs lost it to random junk)."""
    with running_vehicle(tmp_path) as vehicle:
        addr = ("127.0.0.1", vehicle.link.address[1])
        gcs = signed_sender(key=None)
        with udp() as s:
            s.sendto(bytes([0xFD, 250]) + bytes(20), addr)  # a v2 header promising 250 payload bytes
            s.sendto(gcs_heartbeat(gcs), addr)
            assert wait_for(lambda: vehicle.link.ground_silence() < 1.0)
