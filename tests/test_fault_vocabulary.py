"""Issue 16: one fault vocabulary. What ``odin-gs fault`` sends is, through the simulator's fault
endpoint, exactly the fault ``--fault`` names (sim_bridge.faults.parse_fault)."""

from __future__ import annotations

import pytest

from ground_station.link.faults import ALIASES, parse_fault_command
from odin_fc.protocol.faults import FaultError, parse_fault
from sim_bridge.fault_endpoint import fault_for


@pytest.mark.parametrize("kind", ["dead", "stuck=2.5", "stuck=-1", "weak=0.3", "phantom=0.7,0.2",
                                  "phantom=1.2", "silent", "clear"])
def test_every_kind_arrives_as_the_same_fault(kind):
    cmd = parse_fault_command(4, kind)
    assert fault_for(cmd.failure_type, cmd.param4, cmd.param5) == parse_fault(f"4:{kind}").spec


@pytest.mark.parametrize(("alias", "kind"), [("off", "dead"), ("ok", "clear"), ("slow", "weak=0.5"),
                                             ("wrong", "phantom=0.8"), ("delayed", "silent"),
                                             ("intermittent", "silent"), ("stuck", "stuck=0"),
                                             ("slow=0.2", "weak=0.2"), ("wrong=0.5,1", "phantom=0.5,1")])
def test_failure_type_names_are_aliases(alias, kind):
    assert parse_fault_command(2, alias) == parse_fault_command(2, kind)
    assert alias.split("=")[0] in ALIASES or alias.startswith("stuck")


@pytest.mark.parametrize(("text", "words"), [("garbage", "no simulator equivalent"),
                                            ("melted", "kinds: dead"),
                                            ("weak=1.2", "[0, 1)"), ("weak=0", "use dead"),
                                            ("dead=3", "argument")])
def test_bad_kinds_are_refused_with_the_reason(text, words):
    with pytest.raises(FaultError) as exc:
        parse_fault_command(1, text)
    assert words in str(exc.value)


def test_thruster_zero_means_all_and_nine_is_refused():
    assert parse_fault_command(0, "dead").thruster == 0
    with pytest.raises(FaultError, match=r"1\.\.8"):
        parse_fault_command(9, "dead")
