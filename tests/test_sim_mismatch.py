"""The simulator's model mismatch option: scales the parameters it gives odin_fc.model, default off."""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.model import default_params
from sim_bridge.cli import build_parser
from sim_bridge.mismatch import ModelMismatch, parse_mismatch
from sim_bridge.simulator import SimConfig

P = default_params()


def test_default_is_no_mismatch_and_the_params_are_the_models():
    assert not SimConfig().model_mismatch.active
    assert ModelMismatch().apply(P) is P


def test_drag_and_added_mass_are_scaled_and_nothing_else():
    m = parse_mismatch("drag=1.1,added_mass=0.9")
    q = m.apply(P)
    np.testing.assert_allclose(q.linear_drag_linear, 1.1 * P.linear_drag_linear)
    np.testing.assert_allclose(q.angular_drag_cubic, 1.1 * P.angular_drag_cubic)
    np.testing.assert_allclose(q.mass_matrix_diag - q.mass, 0.9 * (P.mass_matrix_diag - P.mass))
    assert q.mass == P.mass and q.buoyancy_force == P.buoyancy_force
    np.testing.assert_array_equal(q.tcm, P.tcm)
    assert m.describe() == "drag=1.1,added_mass=0.9" and parse_mismatch(m.describe()) == m


@pytest.mark.parametrize("bad", ["drag", "mass=1.1", "drag=x", "drag=0", "drag=nan"])
def test_bad_specs_are_refused_with_the_syntax(bad):
    with pytest.raises(ValueError, match="model mismatch"):
        parse_mismatch(bad)


def test_cli_option_reaches_the_simulator_config():
    args = build_parser().parse_args(["vehicle", "--model-mismatch", "added_mass=1.1"])
    assert args.model_mismatch == ModelMismatch(added_mass=1.1)
