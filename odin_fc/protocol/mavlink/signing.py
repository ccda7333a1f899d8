"""MAVLink 2 signing keys and timestamps, shared by the vehicle and the ground station."""

from __future__ import annotations

import hashlib
import time

#: Signing timestamps count 10 µs units since 2015-01-01 00:00 UTC (MAVLink spec).
SIGNING_EPOCH = 1420070400


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: SHA-256 of its UTF-8 bytes, as MAVProxy's ``signing key``."""
    if not passphrase:
        raise ValueError("signing passphrase: must not be empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def signing_timestamp(now: float | None = None) -> int:
    """The current MAVLink signing timestamp (10 µs units since 2015)."""
    wall = time.time() if now is None else now
    return int(max(wall - SIGNING_EPOCH, 0.0) * 100_000)
