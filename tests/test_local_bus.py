"""The zero-copy in-process bus (``local:``), and its registration as a python-can interface plugin."""

from __future__ import annotations

import tomllib
from pathlib import Path

import can
import pytest

from odin_fc.protocol.can.bus import LocalBus, open_bus
from odin_fc.protocol.can.codec import encode

ROOT = Path(__file__).resolve().parents[1]


def test_frames_reach_every_other_bus_in_order_and_not_the_sender():
    a, b, c = (open_bus("local:order") for _ in range(3))
    try:
        frames = [encode("SITL_SYNC", Tick=k, PeriodUs=20_000) for k in range(5)]
        for f in frames:
            a.send(f)
        for rx in (b, c):
            assert [rx.recv(0) for _ in range(5)] == frames  # the same objects: zero copy
            assert rx.recv(0) is None
        assert a.recv(0) is None  # no echo unless receive_own_messages
        assert b.recv(0.01) is None  # a timeout returns None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_filters_still_apply_on_the_fast_receive_path():
    tx = open_bus("local:filters")
    rx = open_bus("local:filters", can_filters=[{"can_id": 0x7F0, "can_mask": 0x7FF}])
    try:
        tx.send(encode("FC_SYNC", Tick=1))
        sync = encode("SITL_SYNC", Tick=1, PeriodUs=20_000)
        tx.send(sync)
        assert rx.recv(0.05) is sync  # FC_SYNC (0x7F1) filtered out
    finally:
        tx.shutdown()
        rx.shutdown()


def test_registered_as_a_python_can_interface_plugin(monkeypatch):
    entry = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["can.interface"]
    module, _, cls = entry["odin_local"].partition(":")
    # python-can fills BACKENDS from the `can.interface` entry points of installed packages; load
    # through that same path with the entry this project declares.
    monkeypatch.setitem(can.interfaces.BACKENDS, "odin_local", (module, cls))
    monkeypatch.setattr(can.util, "VALID_INTERFACES", can.util.VALID_INTERFACES | {"odin_local"})
    a = can.Bus(interface="odin_local", channel="plugin")
    b = can.Bus(interface="odin_local", channel="plugin")
    try:
        assert isinstance(a, LocalBus)
        msg = encode("FC_SYNC", Tick=3)
        a.send(msg)
        assert b.recv(0) is msg
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(can.CanOperationError):
        a.send(msg)
