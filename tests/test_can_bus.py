"""Frame-level tests of the CAN transports: virtual and local always, vcan where SocketCAN has vcan0,
python-can-remote across a server subprocess on loopback."""

from __future__ import annotations

import pytest

from odin_fc.protocol.can import BusSpecError, decode, encode, open_bus
from odin_fc.protocol.can.bus import parse_spec, socketcan_available
from odin_fc.protocol.can.codec import encode_thruster_command
from sim_bridge.can_server import RemoteCanServer

VCAN_SKIP = (
    "no SocketCAN vcan0 on this machine (vcan/SocketCAN test; create with: ip link add dev vcan0 type vcan)"
)


@pytest.fixture(
    params=[
        pytest.param("virtual", id="virtual"),
        pytest.param("local", id="local"),
        pytest.param("vcan", id="vcan", marks=pytest.mark.vcan),
    ]
)
def bus_pair(request):
    """Two nodes on one bus of each kind."""
    if request.param == "vcan":
        if not socketcan_available("vcan0"):
            pytest.skip(VCAN_SKIP)
        spec = "socketcan:vcan0"
    else:
        spec = f"{request.param}:test-{request.node.name}"
    a, b = open_bus(spec), open_bus(spec)
    yield a, b
    a.shutdown()
    b.shutdown()


def _exchange(a, b, frames):
    for f in frames:
        a.send(f)
    got = []
    while (m := b.recv(timeout=1.0)) is not None:
        got.append(m)
        if len(got) == len(frames):
            break
    return got


def test_frames_arrive_decoded_and_in_order(bus_pair):
    a, b = bus_pair
    frames = [encode_thruster_command(i, 0.5 * i, True, i) for i in range(1, 9)]
    frames.append(encode("FC_SYNC", Tick=7))
    got = _exchange(a, b, frames)
    assert [decode(m)[0] for m in got] == [f"THRUSTER_CMD_{i}" for i in range(1, 9)] + ["FC_SYNC"]
    assert decode(got[2])[1]["Setpoint"] == pytest.approx(1.5)
    assert all(not m.is_extended_id for m in got)


def test_sender_does_not_receive_its_own_frames(bus_pair):
    a, b = bus_pair
    a.send(encode("FC_SYNC", Tick=1))
    assert b.recv(timeout=1.0) is not None
    assert a.recv(timeout=0.05) is None


def test_remote_server_connects_two_clients(tmp_path):
    with RemoteCanServer(log_path=tmp_path / "server.log") as server:
        assert server.spec.startswith("remote:ws://127.0.0.1:")
        a, b = open_bus(server.spec), open_bus(server.spec)
        try:
            frames = [encode("SITL_SYNC", Tick=k, PeriodUs=20000) for k in range(5)]
            got = _exchange(a, b, frames)
            assert [decode(m)[1]["Tick"] for m in got] == list(range(5))
            # and back the other way
            got = _exchange(b, a, [encode("FC_SYNC", Tick=4)])
            assert decode(got[0]) == ("FC_SYNC", {"Tick": 4})
        finally:
            a.shutdown()
            b.shutdown()


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("odin", "KIND:WHERE"),
        ("serial:/dev/ttyS0", "unknown kind 'serial'"),
        ("virtual:", "nothing after"),
        ("remote:http://127.0.0.1:5/", "websocket URL"),
        ("remote:ws://127.0.0.1/", "websocket URL"),
    ],
)
def test_bad_specs_are_explained(spec, words):
    with pytest.raises(BusSpecError, match=words):
        parse_spec(spec)


def test_missing_socketcan_interface_is_explained():
    with pytest.raises(BusSpecError, match=r"no SocketCAN interface 'odinnope0'.*ip link add"):
        open_bus("socketcan:odinnope0")


def test_refused_remote_is_explained():
    from sim_bridge.can_server import free_port

    with pytest.raises(BusSpecError, match="no python-can-remote server"):
        open_bus(f"remote:ws://127.0.0.1:{free_port()}/")


def test_local_bus_channels_are_separate_and_shutdown_leaves():
    a, b, c = open_bus("local:chan-a"), open_bus("local:chan-a"), open_bus("local:chan-b")
    try:
        a.send(encode("FC_SYNC", Tick=3))
        assert decode(b.recv(0.5)) == ("FC_SYNC", {"Tick": 3})
        assert c.recv(0.0) is None  # another channel hears nothing
        b.shutdown()
        a.send(encode("FC_SYNC", Tick=4))  # b is gone: nobody queues it, nothing breaks
        d = open_bus("local:chan-a")
        a.send(encode("FC_SYNC", Tick=5))
        assert decode(d.recv(0.5))[1]["Tick"] == 5
        d.shutdown()
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_receive_own_messages_when_asked():
    a = open_bus("local:own", receive_own_messages=True)
    try:
        a.send(encode("FC_SYNC", Tick=9))
        assert decode(a.recv(0.5))[1]["Tick"] == 9
    finally:
        a.shutdown()
