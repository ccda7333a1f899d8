"""SocketCAN for real, on ``socketcan:vcan0`` (``vcan``-marked; CI runs them in a guest, tests/vcan_vm.py).

- every DBC frame (commands, ESC status, sensors, lockstep) round trips through the kernel, decoded
  alike by our codec and by cantools, and seen as sent by ``candump -L``.
"""

from __future__ import annotations

import math
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest

from odin_fc.protocol.can import decode, encode, load_database, open_bus
from odin_fc.protocol.can.bus import socketcan_available

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "odin_fc" / "protocol" / "can" / "odin.dbc"
IFACE = "vcan0"
SPEC = f"socketcan:{IFACE}"
MARK_ID = 0x7FF  # not in the DBC: a marker frame that tells a capture is listening


@pytest.fixture(scope="module")
def vcan0() -> str:
    """The SocketCAN bus spec of vcan0 (skipped where there is none; a failure in the VM step)."""
    if not socketcan_available(IFACE):
        pytest.skip(f"no SocketCAN {IFACE} here (vcan test: python -m tests.vcan_vm runs them in a guest)")
    return SPEC


class Candump:
    """``candump -L IFACE`` into a file, known to listen before ``__enter__`` returns."""

    def __init__(self, path: Path, iface: str = IFACE) -> None:
        self.path = path
        self.iface = iface
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Candump:
        self._file = open(self.path, "wb")
        # line-buffered (else the marker waits for a 4 KiB block); an 8 MiB socket buffer so a
        # flood or a slow guest does not make the kernel drop frames before candump reads them
        cmd = ["stdbuf", "-oL", "candump", "-L", "-r", str(8 << 20), self.iface]
        self.proc = subprocess.Popen(cmd, stdout=self._file,
                                     stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        bus = open_bus(f"socketcan:{self.iface}")
        try:
            deadline = time.monotonic() + 30
            while MARK_ID_TEXT not in self.path.read_text(errors="replace"):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"candump did not start: {self.proc.stderr.read()!r}"
                                       if self.proc.stderr else "candump did not start")
                bus.send(encode_marker())
                time.sleep(0.2)
        finally:
            bus.shutdown()
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGINT)  # candump flushes and exits on SIGINT
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._file.close()

    def frames(self) -> list[tuple[str, str]]:
        """The captured (ID, DATA) pairs, markers left out."""
        out = []
        for line in self.path.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3:
                ident, _, data = parts[2].partition("#")
                if int(ident, 16) != MARK_ID:
                    out.append((ident, data))
        return out


MARK_ID_TEXT = f"{MARK_ID:03X}#"


def encode_marker():  # type: ignore[no-untyped-def]
    import can

    return can.Message(arbitration_id=MARK_ID, data=b"\x00", is_extended_id=False)


def _random_values(message, rng: random.Random, k: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Signal values on the signal's grid (offset + n·scale) in its DBC range; k=0 min, 1 max."""
    values: dict[str, float] = {}
    for sig in message.signals:
        lo = sig.minimum if sig.minimum is not None else sig.offset
        hi = sig.maximum if sig.maximum is not None else sig.offset + sig.scale * (2 ** sig.length - 1)
        n_lo = math.ceil((lo - sig.offset) / sig.scale - 1e-9)
        n_hi = math.floor((hi - sig.offset) / sig.scale + 1e-9)
        n = n_lo if k == 0 else n_hi if k == 1 else rng.randint(n_lo, n_hi)
        values[sig.name] = sig.offset + n * sig.scale
    return values


def test_every_dbc_frame_round_trips_through_the_kernel(vcan0, tmp_path):
    db = load_database()
    rng = random.Random(13)
    sent = []
    with Candump(tmp_path / "candump.log") as dump:
        a, b = open_bus(vcan0), open_bus(vcan0)
        try:
            for message in db.messages:
                for k in range(12):
                    values = _random_values(message, rng, k)
                    frame = encode(message.name, **values)
                    a.send(frame)
                    got = b.recv(timeout=2.0)
                    assert got is not None, f"{message.name}: nothing received on {vcan0}"
                    assert (got.arbitration_id, got.dlc, bytes(got.data)) == (
                        message.frame_id, message.length, bytes(frame.data)), message.name
                    assert not got.is_extended_id and not got.is_error_frame
                    name, ours = decode(got)
                    theirs = db.decode_message(got.arbitration_id, got.data, decode_choices=False)
                    assert name == message.name
                    for sig in message.signals:
                        tol = sig.scale / 2
                        assert ours[sig.name] == pytest.approx(values[sig.name], abs=tol), (name, sig.name)
                        assert theirs[sig.name] == pytest.approx(values[sig.name], abs=tol), (name, sig.name)
                    sent.append((f"{message.frame_id:03X}", bytes(frame.data).hex().upper()))
        finally:
            a.shutdown()
            b.shutdown()
    assert len(sent) == 12 * len(db.messages)
    assert dump.frames() == sent  # the kernel's own tool saw exactly these frames, in order
