"""Vehicle STATUSTEXT: events stamped "[t] " with the vehicle time, long texts chunked (MAVLink 2)."""

from __future__ import annotations

from dataclasses import replace

from test_mavlink_fixtures import FakeExecutor

from ground_station.mission.monitor import TelemetryMonitor
from odin_fc.link import PlanStore
from odin_fc.link.telemetry import (
    STATUSTEXT_CHUNK,
    LinkCounters,
    TelemetryStreamer,
    stamped,
    statustext_chunks,
)
from odin_fc.messages import VehicleEvent
from odin_fc.protocol.mavlink import dialect


class _Capture:
    """A file-like sink for a pymavlink MAVLink object: keeps every packet sent."""

    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, buf: bytes) -> None:
        self.data += buf


def _send_events(tmp_path, events):
    """Publish one telemetry sample carrying ``events``; return the STATUSTEXTs and a fed monitor."""
    d = dialect()
    wire = _Capture()
    streamer = TelemetryStreamer(d.MAVLink(wire, 1, 1), d, LinkCounters(), lambda: None, rates={})
    telemetry = replace(FakeExecutor(PlanStore(tmp_path / "plan.json")).telemetry(20.0), events=tuple(events))
    streamer.publish(telemetry, 0.0)
    received = d.MAVLink(None, 255, 190).parse_buffer(bytes(wire.data)) or []
    monitor = TelemetryMonitor()
    for msg in received:
        monitor.handle(msg)
    return [m for m in received if m.get_type() == "STATUSTEXT"], monitor


def test_event_texts_start_with_the_vehicle_time(tmp_path):
    texts, monitor = _send_events(tmp_path, [VehicleEvent(12.5, 6, "mode DISARMED -> ARMED"),
                                             VehicleEvent(3.14159, 4, "fault: thruster 3")])
    assert [t.text for t in texts] == ["[12.50] mode DISARMED -> ARMED", "[3.14] fault: thruster 3"]
    assert all(t.id == 0 for t in texts)  # short texts are not chunked
    assert monitor.events == [(12.5, "mode DISARMED -> ARMED"), (3.14, "fault: thruster 3")]


def test_long_event_texts_are_chunked_with_the_stamp_on_the_first_chunk_only(tmp_path):
    long_text = "replan needed: " + "thruster 3 lost, " * 7  # 134 characters
    exact = "x" * (2 * STATUSTEXT_CHUNK - len("[7.00] "))  # stamped: exactly two full chunks
    texts, monitor = _send_events(tmp_path, [VehicleEvent(45.678, 4, long_text), VehicleEvent(7.0, 6, exact)])
    first = [t for t in texts if t.id == texts[0].id]
    assert [t.chunk_seq for t in first] == [0, 1, 2]
    assert first[0].text.startswith("[45.68] replan needed: ")
    assert not first[1].text.startswith("[") and not first[2].text.startswith("[")
    assert [len(t.text) for t in first] == [50, 50, len(stamped(45.678, long_text)) - 100]
    second = [t for t in texts if t.id == texts[-1].id]
    assert second[0].id != first[0].id
    assert [len(t.text) for t in second] == [50, 50, 0]  # an empty chunk closes a text of full chunks
    assert monitor.events == [(45.68, long_text), (7.0, exact)]


def test_chunks_are_full_50_bytes_and_never_split_a_character():
    text = "a" + "é" * 60  # 121 bytes in UTF-8: a 2-byte character would straddle the chunk boundary
    chunks = statustext_chunks(text)
    assert [len(c) for c in chunks] == [50, 11]  # sent as ASCII: 61 bytes
    assert all(c.isascii() for c in chunks)
    assert b"".join(chunks).decode("ascii") == "a" + "e" * 60
    assert statustext_chunks("") == [b""]


def test_symbols_are_spelled_out_in_ascii():
    from odin_fc.link.telemetry import ascii_text

    assert ascii_text("roll 1.5°, 3 µs, ≤ 2 σ, 5 m²") == "roll 1.5 deg, 3 us, <= 2 sigma, 5 m2"
    assert ascii_text("水") == "?"
    for text in ("°" * 60, "é" * 49 + "°", "ab→" * 30):
        chunks = statustext_chunks(text)
        assert all(len(c) == STATUSTEXT_CHUNK for c in chunks[:-1]) and len(chunks[-1]) < STATUSTEXT_CHUNK
        assert all(c.decode("ascii") for c in chunks if c)
