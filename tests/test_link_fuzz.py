"""Short form of bench/bench_link_fuzz.py (>= 10^4 packets): no crash, nothing forged gets through."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import bench_link_fuzz

from odin_fc.link.signing import LinkSigning, Verdict


@pytest.mark.timeout(300)
def test_short_fuzz_run_finds_nothing():
    summary = bench_link_fuzz.fuzz(12_000, seed=7)
    assert summary["packets"] >= 10_000
    runs = summary["runs"]
    assert sorted((r["signed"], r["armed"]) for r in runs) == [(False, False), (False, True),
                                                               (True, False), (True, True)]
    for r in runs:
        assert set(r["per_class"]) == set(bench_link_fuzz.CLASSES), r["per_class"]
        assert r["crashes"] == 0 and r["handler_errors"] == 0, r["crash_samples"]
        assert r["unintended_state_changes"] == [], r
        assert r["legit_command_after"], r
    signed = [r for r in runs if r["signed"]]
    assert all(r["accepted_forged_or_replayed"] == 0 for r in signed)
    for r in signed:
        assert r["counters"]["rejected_replay"] > 0 and r["counters"]["rejected_bad_signature"] > 0
        assert r["legit_peer_lost"] == 0  # junk from many ports never evicts the signed ground station
    # The unsigned link really was exercised: its handlers saw the packets of every class.
    assert all(sum(r["reached_handlers"].values()) > 1000 for r in runs if not r["signed"])


def test_the_harness_notices_a_link_that_accepts_replays(monkeypatch):
    """The bench can fail: with a signing check that lets replays through, it counts them."""
    real = LinkSigning.check

    def lax(self, msgbuf):
        verdict = real(self, msgbuf)
        return Verdict.OK if verdict is Verdict.REPLAY else verdict

    monkeypatch.setattr(LinkSigning, "check", lax)
    result = bench_link_fuzz.run(1_500, signed=True, armed=False, seed=3, deadline=float("inf"))
    assert result.accepted_forged_or_replayed > 0
    assert result.reached_handlers.get("replay", 0) > 0
    assert result.unintended_state_changes  # the replayed ARM/PARAM_SET changed the vehicle
