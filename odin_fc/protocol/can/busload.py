"""Bus load of a set of periodic frames on classical CAN (docs/can-protocol.md, "Bus load").

A classical CAN 2.0A data frame with an 11-bit id and ``n`` data bytes has 47 + 8n bits on the wire:
SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC delimiter 1, ACK 2, EOF 7 and the
3-bit interframe space. Bit stuffing (a complement bit after five equal ones) covers SOF..CRC,
34 + 8n bits, and adds at most ⌊(34 + 8n − 1) / 4⌋ bits (worst case); a typical payload adds a few.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from odin_fc.protocol.can.codec import load_database


def frame_bits(dlc: int, *, worst_case_stuffing: bool = False) -> int:
    """Bits one standard-id data frame of ``dlc`` bytes takes on the bus, interframe space included."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classical CAN carries 0..8 data bytes, not {dlc}")
    bits = 47 + 8 * dlc
    if worst_case_stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoad:
    """Frames and bits per second of a frame set, and the fraction of the bitrate they use."""

    frames_per_s: float
    bits_per_s: float  # without stuffing
    bits_per_s_worst: float  # with worst-case stuffing
    bitrate: float

    @property
    def load(self) -> float:
        """Fraction of the bus used, without stuffing."""
        return self.bits_per_s / self.bitrate

    @property
    def load_worst(self) -> float:
        """Fraction of the bus used with worst-case stuffing (the bound to plan with)."""
        return self.bits_per_s_worst / self.bitrate


def bus_load(rates_hz: Mapping[str, float], bitrate: float = 1_000_000.0) -> BusLoad:
    """The load of DBC messages sent at ``rates_hz`` (message name -> frames per second)."""
    db = load_database()
    frames = bits = worst = 0.0
    for name, rate in rates_hz.items():
        dlc = int(db.get_message_by_name(name).length)
        frames += rate
        bits += rate * frame_bits(dlc)
        worst += rate * frame_bits(dlc, worst_case_stuffing=True)
    return BusLoad(frames, bits, worst, bitrate)
