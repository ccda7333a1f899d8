"""MAVLink 2 signing of the vehicle link: one signing state for the whole link, not per peer.

The MAVLink 2 signing spec (mavlink.io/en/guide/message_signing.html) keys replay protection by
*stream* = (link id, system id, component id), never by the network address a packet came from:
a captured packet re-sent from another UDP port is the same stream and is rejected as a replay.

Checks, in this order (so a forged packet cannot touch any state):

1. unsigned (or MAVLink 1) -> ``UNSIGNED``;
2. signature (SHA-256 of key + packet, first 6 bytes) wrong -> ``BAD_SIGNATURE``;
3. a known stream whose timestamp does not increase, or a new stream whose first timestamp is
   more than ``new_stream_window`` seconds older than the newest timestamp of the link -> ``REPLAY``.

Only then the stream's timestamp is advanced. (pymavlink's own check advances it *before* the
signature is checked, so a forged packet with a huge timestamp would lock the real ground station
out; that is why the link verifies here and its parsers carry no key.)

Outgoing timestamps follow the wall clock (10 µs units since 2015-01-01 UTC, the spec's unit):
:meth:`LinkSigning.stamp_outgoing` raises the sender's timestamp to the clock before each batch of
sends and never lowers it. The timestamp and the stream table are saved in the FC state dir
(``signing.json``) and restored at start-up, so neither goes backwards across a restart.
"""

from __future__ import annotations

import enum
import hashlib
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from odin_fc.protocol.mavlink.signing import key_from_passphrase, signing_timestamp
from odin_fc.util.files import atomic_write_text

log = logging.getLogger(__name__)

#: A new stream's first timestamp may lag the link's newest timestamp by at most this (s).
#: (The spec allows one minute; a replay window that long is what issue 12 found exploitable.)
NEW_STREAM_WINDOW_S = 10.0
#: The signing state is saved at most this often (s of wall time) and at close.
SAVE_PERIOD_S = 10.0
UNITS_PER_S = 100_000  # signing timestamps count 10 µs
MAX_STREAMS = 256  # a table bound: signed streams need the key, but the table must not grow without end
KEY_FILE = "signing.key"
STATE_FILE = "signing.json"
_SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
_SIGNATURE_LEN = 13


class Verdict(enum.Enum):
    """What :meth:`LinkSigning.check` decided about one packet."""

    OK = "ok"
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad signature"
    REPLAY = "replay"


def load_key(path: str | Path) -> bytes:
    """A 32-byte key from a file: 32 raw bytes, or 64 hex digits (whitespace ignored)."""
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode("ascii", "replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ValueError(f"signing key file {path}: expected 32 bytes or 64 hex digits")
    return key


def store_key(state_dir: str | Path, key: bytes) -> Path:
    """Write ``key`` (hex) into ``state_dir/signing.key``, readable by the owner only."""
    if len(key) != 32:
        raise ValueError(f"signing key: expected 32 bytes, got {len(key)}")
    path = Path(state_dir) / KEY_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, key.hex() + "\n")
    os.chmod(path, 0o600)
    return path


def stored_key(state_dir: str | Path | None) -> bytes | None:
    """The key kept in ``state_dir`` (None when there is none)."""
    if state_dir is None:
        return None
    path = Path(state_dir) / KEY_FILE
    return load_key(path) if path.exists() else None


def add_key_options(parser: Any) -> None:
    """``--signing-key-file`` / ``--signing-passphrase`` (for ``odin-fc run`` and ``odin-sim vehicle``)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--signing-key-file", type=Path, default=None, metavar="FILE",
                       help="MAVLink 2 signing key: 32 raw bytes or 64 hex digits; stored in the state dir")
    group.add_argument("--signing-passphrase", default=None, metavar="PASS",
                       help="MAVLink 2 signing key = SHA-256 of PASS (as MAVProxy's 'signing key PASS'); "
                            "stored in the state dir")


def key_from_options(key_file: Path | None, passphrase: str | None, state_dir: Path | None) -> bytes | None:
    """The key the options name (ValueError if unusable), stored into ``state_dir`` when there is one.

    Without options: None (the FC then uses the key already stored in its state dir, if any).
    """
    if key_file is not None:
        try:
            key = load_key(key_file)
        except OSError as exc:
            raise ValueError(f"signing key file {key_file}: {exc.strerror}") from exc
    elif passphrase is not None:
        key = key_from_passphrase(passphrase)
    else:
        return None
    if state_dir is not None:
        store_key(state_dir, key)
    return key


class LinkSigning:
    """The signing state of one vehicle link (incoming checks, outgoing timestamps, persistence)."""

    def __init__(
        self,
        key: bytes,
        state_file: str | Path | None = None,
        wall_clock: Callable[[], float] = time.time,
        new_stream_window: float = NEW_STREAM_WINDOW_S,
    ) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key: expected 32 bytes, got {len(key)}")
        self.key = key
        self.state_file = Path(state_file) if state_file is not None else None
        self._wall = wall_clock
        self.window_units = int(new_stream_window * UNITS_PER_S)
        #: (link id, system, component) -> last accepted timestamp
        self.streams: dict[tuple[int, int, int], int] = {}
        #: Newest timestamp of the link: the larger of what we sent and what we accepted.
        self.timestamp = self.clock_timestamp()
        self._saved_at = -float("inf")
        self._writer: threading.Thread | None = None
        self._load()

    def clock_timestamp(self) -> int:
        """The wall clock as a signing timestamp."""
        return signing_timestamp(self._wall())

    # --- incoming ----------------------------------------------------------------------------

    def check(self, msgbuf: bytes | bytearray) -> Verdict:
        """Decide on one complete packet (as parsed: header .. CRC .. signature)."""
        if len(msgbuf) < 12 + _SIGNATURE_LEN or msgbuf[0] != 0xFD or not msgbuf[2] & _SIGNED_FLAG:
            return Verdict.UNSIGNED
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if digest != bytes(msgbuf[-6:]):
            return Verdict.BAD_SIGNATURE
        link_id = msgbuf[-13]
        stamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (link_id, msgbuf[5], msgbuf[6])
        last = self.streams.get(stream)
        if last is not None:
            if stamp <= last:
                return Verdict.REPLAY
        elif stamp + self.window_units < max(self.timestamp, self.clock_timestamp()):
            return Verdict.REPLAY
        if last is None and len(self.streams) >= MAX_STREAMS:
            del self.streams[min(self.streams, key=self.streams.__getitem__)]
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return Verdict.OK

    # --- outgoing ----------------------------------------------------------------------------

    def setup_sender(self, mav: Any, link_id: int = 0) -> None:
        """Make pymavlink's sender sign with our key and timestamp."""
        s = mav.signing
        s.secret_key = self.key
        s.sign_outgoing = True
        s.link_id = link_id
        s.timestamp = self.timestamp

    def stamp_outgoing(self, mav: Any) -> None:
        """Before sending: the sender's timestamp to max(its own, the link's newest, the clock).

        pymavlink adds 1 per packet sent; between two calls (one control tick) that is far less
        than the clock advances, so the timestamp stays on the clock and never goes backwards.
        """
        s = mav.signing
        self.timestamp = max(s.timestamp, self.timestamp, self.clock_timestamp())
        s.timestamp = self.timestamp
        if self._wall() - self._saved_at >= SAVE_PERIOD_S:
            self.save(background=True)

    # --- persistence -------------------------------------------------------------------------

    def save(self, background: bool = False) -> None:
        """Write the timestamp and the stream table to the state file (atomically).

        ``background``: in a thread (the periodic save from the control loop: an fsync can take
        tens of ms on a loaded disk); skipped while the previous background write still runs.
        """
        self._saved_at = self._wall()
        if self.state_file is None:
            return
        text = json.dumps({"timestamp": self.timestamp,
                           "streams": [[*k, v] for k, v in sorted(self.streams.items())]}) + "\n"
        if not background:
            if self._writer is not None:
                self._writer.join()
            self._write(text)
            return
        if self._writer is not None and self._writer.is_alive():
            return
        self._writer = threading.Thread(target=self._write, args=(text,), name="signing-save", daemon=True)
        self._writer.start()

    def _write(self, text: str) -> None:
        assert self.state_file is not None
        try:
            atomic_write_text(self.state_file, text)
        except OSError as exc:  # a full disk must not stop the link
            log.error("signing state not saved: %s", exc)

    def _load(self) -> None:
        if self.state_file is None or not self.state_file.exists():
            return
        try:
            state = json.loads(self.state_file.read_text())
            saved = int(state["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in state["streams"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("signing state %s not loaded (%s): starting from the clock", self.state_file, exc)
            return
        self.streams = dict(list(streams.items())[-MAX_STREAMS:])
        # Saved up to SAVE_PERIOD_S ago: skip past anything sent since, even if the clock is behind.
        self.timestamp = max(self.timestamp, saved + int(SAVE_PERIOD_S * UNITS_PER_S))
