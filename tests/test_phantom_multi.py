"""Several phantoms at once (odin_fc/health/phantom.py, PHAN_MAX): after a latch the window goes on,
with the latched thruster's bias and gain error as two more nuisance columns, so a second phantom
is found on what the first leaves unexplained, and isolated to its own thruster.

Found by the Monte Carlo: two or three phantoms at once were fitted as one, moved between the
thrusters, and the vehicle missed its target by up to a metre.
"""

from __future__ import annotations

import pytest
from test_fault_identification import fly
from test_phantom import CORNERS

from odin_fc.messages import ThrusterFaultKind
from sim_bridge.faults import Anchor, FaultEvent, FaultSpec


def _latched(fc) -> dict[int, float]:
    return {f.thruster: f.bias for f in fc.phantom.leading}


@pytest.mark.parametrize(("first", "second", "seed"), [((2, 0.8), (5, -0.8), 11), ((6, -0.8), (4, 0.8), 12)])
def test_a_second_phantom_is_found_on_its_own_thruster(first, second, seed):
    (i, bi), (j, bj) = first, second
    fc, link, _, _ = fly(34.0, [FaultEvent(0.0, i, FaultSpec.phantom(1.0, bi), Anchor.PLAYBACK),
                                FaultEvent(8.0, j, FaultSpec.phantom(1.0, bj), Anchor.PLAYBACK)],
                         seed=seed, mismatch=CORNERS[seed % 4])
    latched = _latched(fc)
    assert set(latched) == {i, j}, fc.phantom.faults
    assert abs(latched[i] - bi) <= 0.3 and abs(latched[j] - bj) <= 0.3, latched
    # Nobody else accused; their torque twins (told apart by force alone) may still be candidates.
    assert {i, j} <= set(fc.reporter.published)
    assert set(fc.reporter.published) <= {i, j, *fc.phantom._ambiguous[i], *fc.phantom._ambiguous[j]}
    assert all(f.kind == ThrusterFaultKind.PHANTOM for f in fc.phantom.faults)
    assert sum(m.kind == 5 for m in link.faults if m.thruster == j) >= 1  # ODIN_THRUSTER_FAULT PHANTOM
    assert fc.phantom.leading[1].detected_at > fc.phantom.leading[0].detected_at


def test_with_phan_max_1_only_the_first_is_latched():
    """The parameter bounds the search: one latched phantom, as before it existed."""
    fc, _, _, _ = fly(34.0, [FaultEvent(0.0, 2, FaultSpec.phantom(1.0, 0.8), Anchor.PLAYBACK),
                             FaultEvent(8.0, 5, FaultSpec.phantom(1.0, -0.8), Anchor.PLAYBACK)],
                      seed=11, mismatch=CORNERS[3], params={"PHAN_MAX": 1})
    assert set(_latched(fc)) == {2}


@pytest.mark.parametrize("seed", [21, 22, 23, 24])
def test_one_phantom_with_a_gain_error_raises_no_second_one(seed):
    """A gain error shows only when the command moves, so the first latch's model is off for a while:
    that remainder must be taken by its own nuisance columns, not blamed on another thruster."""
    thruster = (3, 4, 6, 7)[seed % 4]
    fc, _, _, _ = fly(40.0, [FaultEvent(0.0, thruster, FaultSpec.phantom(0.6, 0.5), Anchor.PLAYBACK)],
                      seed=seed, mismatch=CORNERS[seed % 4])
    latched = _latched(fc)
    # On it, or still ambiguous between it and its torque twins (PHAN_AMBIG), or moved to it.
    candidates = {k for w in fc.phantom.ambiguous for k in w}
    assert thruster in latched or thruster in candidates or fc.phantom.reisolations, fc.phantom.faults
    assert len(latched) == 1, fc.phantom.faults
