"""Campaign and sweep journals a user hands back on resume, damaged: every sound line is kept, every
damaged one is skipped and reported with its number, nothing raises but the documented refusal.

Found here: a record appended after a line a killed campaign left cut short was glued to it, so
that finished case was lost on the next resume (the sweep journal already guarded against it); a
line that was valid JSON but not a record (``42``, ``null``, a wrong-typed field) raised
AttributeError/ValueError out of the campaign's resume; a line that was not UTF-8 raised
UnicodeDecodeError out of both; skipped lines were never reported.
"""

from __future__ import annotations

import random

import pytest

from ground_station.campaign import CampaignCase, CampaignError, CampaignSettings, CaseResult
from ground_station.jsonl import describe_skipped
from ground_station.montecarlo import Journal
from ground_station.sweep import OK, Cell, CellResult
from ground_station.sweep import Journal as SweepJournal

BAD_LINES = [
    b'{"case": {"name": "R9", "thr',  # cut short by a crash
    b"\xff\xfe not utf-8 \x80",
    b"42", b"null", b"[]", b'"text"', b"{}",
    b'{"case": {"name": "R8", "thrusters": [1], "at": "soon", "kind": "random"}, "verdict": "reached"}',
    b'{"case": {"name": 7, "thrusters": [1], "at": 0, "kind": "random"}, "verdict": "reached"}',
    b'{"case": {"name": "R7", "thrusters": "ab", "at": 0, "kind": "random"}, "verdict": "reached"}',
    b'{"case": "R6", "verdict": "reached"}',
    b'{"case": {"name": "R5", "thrusters": [1], "at": 0, "kind": "random"}, "verdict": 3}',
]


def settings(tmp_path):
    return CampaignSettings(plan_path="p.json", out=str(tmp_path))


def result(name: str) -> CaseResult:
    return CaseResult(CampaignCase(name, (6,), 0.0, "random", ("6:dead@t=20",), seed=5), "reached",
                      fault_onsets=[(20.0, 6, "dead")], final_position_error_m=0.1)


def test_a_case_recorded_after_a_torn_line_survives_the_next_resume(tmp_path):
    journal = Journal(tmp_path, settings(tmp_path), {"random": 3})
    journal.record(result("R1"))
    with open(journal.path, "ab") as fh:
        fh.write(b'{"case": {"name": "R2", "thr')  # the campaign was killed mid-write
    again = Journal(tmp_path, settings(tmp_path), {"random": 3})
    again.record(result("R3"))  # the resumed campaign finishes another case
    last = Journal(tmp_path, settings(tmp_path), {"random": 3})
    assert sorted(last.done) == ["R1", "R3"]
    assert [s.number for s in last.skipped] == [3]


def test_damaged_campaign_lines_are_skipped_and_reported_the_rest_kept(tmp_path):
    journal = Journal(tmp_path, settings(tmp_path), {"random": 3})
    journal.record(result("R1"))
    with open(journal.path, "ab") as fh:
        fh.write(b"\n".join(BAD_LINES) + b"\n")
    journal.record(result("R2"))
    again = Journal(tmp_path, settings(tmp_path), {"random": 3})
    assert sorted(again.done) == ["R1", "R2"] and again.done["R2"].case == result("R2").case
    assert [s.number for s in again.skipped] == list(range(3, 3 + len(BAD_LINES)))
    assert "not UTF-8" in str(again.skipped[1]) and "not JSON" in str(again.skipped[0])
    text = describe_skipped(again.skipped, "those cases run again")
    assert text.startswith(f"{len(BAD_LINES)} unreadable journal line(s) skipped (line 3: ")
    assert text.endswith("; ...); those cases run again")


@pytest.mark.parametrize("header", [b"[1, 2]", b"\xff\xfe", b"42", b'{"format": 1}'])
def test_a_journal_whose_header_is_damaged_is_refused_clearly(tmp_path, header):
    (tmp_path / "journal.jsonl").write_bytes(header + b"\n")
    with pytest.raises(CampaignError, match="not a campaign journal"):
        Journal(tmp_path, settings(tmp_path), {"random": 3})


def test_seeded_damage_never_raises_and_never_loses_a_sound_line(tmp_path):
    base = tmp_path / "base"
    journal = Journal(base, settings(base), {"random": 3})
    for k in range(20):
        journal.record(result(f"R{k}"))
    lines = journal.path.read_bytes().split(b"\n")[:-1]
    rng = random.Random(11)
    for variant in range(150):
        out = tmp_path / f"v{variant}"
        out.mkdir()
        damaged = [lines[0]]
        for line in lines[1:]:
            roll = rng.random()
            if roll < 0.15:
                b = bytearray(line)
                b[rng.randrange(len(b))] = rng.randrange(256)
                line = bytes(b)
            elif roll < 0.2:
                line = line[: rng.randrange(len(line))]
            elif roll < 0.25:
                damaged.append(rng.randbytes(rng.randint(0, 60)).replace(b"\n", b""))
            damaged.append(line)
        (out / "journal.jsonl").write_bytes(b"\n".join(damaged) + (b"\n" if rng.random() < 0.5 else b""))
        resumed = Journal(out, settings(base), {"random": 3})
        intact = {f"R{k}" for k in range(20) if lines[k + 1] in damaged}
        assert intact <= set(resumed.done), variant
        resumed.record(result("NEW"))
        assert "NEW" in Journal(out, settings(base), {"random": 3}).done, variant


def test_damaged_sweep_lines_are_skipped_and_reported(tmp_path):
    journal = SweepJournal(tmp_path / "cells.jsonl")
    a = CellResult(Cell((), "min-time"), OK, duration=17.4, fingerprint="f")
    b = CellResult(Cell((3,), "min-time"), OK, duration=18.0, fingerprint="f")
    journal.append(a)
    with journal.path.open("ab") as fh:
        fh.write(b"\n".join(BAD_LINES[1:]) + b"\n" + BAD_LINES[0])
    journal.append(b)
    done = journal.load("f")
    assert set(done) == {a.cell.key, b.cell.key}
    assert [s.number for s in journal.skipped] == list(range(2, 2 + len(BAD_LINES)))
