"""Telemetry logs a user hands in, corrupt or truncated: `odin-gs log dump/plot` read what still
parses and say clearly what they cannot, never a traceback.

Found by this fuzzer (seeded mutations of a real .tlog): pymavlink's indexed reader raised
AttributeError from its index on a corrupt log (nothing was read); a corrupt stamp made the text
dump raise "year 285667 is out of range"; the JSON dump raised on a uint8_t[] field; `log plot` of
a text field or of an element of a scalar raised ValueError/TypeError instead of saying so.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from ground_station import logs
from ground_station.link.tlog import TlogWriter
from ground_station.logs import LogError, describe, messages, series
from odin_fc.protocol.mavlink import dialect as load_dialect

D = load_dialect()
N = 150  # packets of each of three kinds


@pytest.fixture(scope="module")
def good_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("tlog") / "telemetry.tlog"
    mav = D.MAVLink(None, 1, 1)
    writer = TlogWriter(path)
    for k in range(N):
        for msg in (mav.attitude_encode(k * 20, 0.1, float("nan") if k % 7 == 0 else 0.2, 0.3, 0, 0, 0),
                    mav.statustext_encode(6, b"hello %d" % k, 0, 0),
                    mav.esc_info_encode(0, k, 0, 4, 1, 15, [0] * 4, [0] * 4, [2000 + k] * 4)):
            msg.pack(mav)
            writer.write(msg, 1.7e9 + k * 0.02)
    writer.close()
    return path


def mutate(raw: bytes, rng: random.Random, how: int) -> bytes:
    b = bytearray(raw)
    if how == 0:
        return bytes(b[: rng.randrange(len(b))])  # truncated (a run killed mid-write)
    if how == 1:
        for _ in range(rng.randint(1, 50)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    if how == 2:
        return rng.randbytes(rng.randint(0, 3000))  # not a log at all
    j = rng.randrange(len(b))
    b[j:j] = rng.randbytes(rng.randint(1, 40))  # junk inserted
    return bytes(b)


READERS = {
    "dump text": lambda p: [describe(m, "text") for m in messages(p)],
    "dump json": lambda p: [describe(m, "json") for m in messages(p)],
    "series": lambda p: series(p, ["ATTITUDE.pitch", "ESC_INFO.temperature[2]"]),
}


def fuzz_logs(good: Path, tmp: Path, variants: int, seed: int) -> list[str]:
    """Errors other than LogError over ``variants`` mutated copies of ``good``."""
    rng = random.Random(seed)
    raw = good.read_bytes()
    found = []
    for i in range(variants):
        path = tmp / f"v{i}.tlog"
        path.write_bytes(mutate(raw, rng, i % 4))
        for name, read in READERS.items():
            try:
                read(path)
            except LogError:
                pass
            except Exception as exc:
                found.append(f"variant {i} ({name}): {exc!r}")
    return found


def test_corrupt_and_truncated_logs_never_raise_anything_but_log_error(good_log, tmp_path):
    assert fuzz_logs(good_log, tmp_path, 120, seed=1) == []


def test_the_log_harness_notices_the_readers_own_errors(good_log, tmp_path, monkeypatch):
    """The harness can fail: with pymavlink's indexed reader alone, corrupt logs raise out of it."""
    monkeypatch.setattr(logs, "_open_log", lambda path: logs.mavlink_connection(str(path)))
    assert fuzz_logs(good_log, tmp_path, 120, seed=1)


def test_one_corrupt_byte_loses_only_what_it_hit(good_log, tmp_path):
    """The reader skips the damaged packet and keeps the rest (not all-or-nothing)."""
    raw = bytearray(good_log.read_bytes())
    whole = len(list(messages(good_log)))
    assert whole == 3 * N
    rng = random.Random(3)
    for k in range(10):
        bad = bytearray(raw)
        bad[rng.randrange(len(bad) // 4, 3 * len(bad) // 4)] ^= 0xFF
        path = tmp_path / f"one{k}.tlog"
        path.write_bytes(bytes(bad))
        assert len(list(messages(path))) >= whole - 5


def test_a_corrupt_stamp_is_printed_as_a_number(good_log, tmp_path):
    msg = next(iter(messages(good_log)))
    msg._timestamp = 1e16  # no calendar has it
    assert describe(msg).startswith("10000000000000000.000: ATTITUDE")


@pytest.mark.parametrize(("field", "says"), [
    ("STATUSTEXT.text", "not a number"),
    ("ESC_INFO.temperature", "pick an element"),
    ("ATTITUDE.roll[3]", "not an array"),
    ("ESC_INFO.temperature[9]", "outside the field's 4 elements"),
])
def test_plotting_a_field_that_is_not_a_number_says_so(good_log, field, says):
    with pytest.raises(LogError, match=says):
        series(good_log, [field])
