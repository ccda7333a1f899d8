"""The flight controller's tunables store (ParameterSource)."""

from __future__ import annotations

import json

import pytest

from odin_fc.parameters import DEFINITIONS, MAX_NAME_LENGTH, Parameters, ParameterValueError


def test_names_fit_mavlink_and_defaults_are_in_bounds():
    p = Parameters()
    assert p.names() == [d.name for d in DEFINITIONS]
    assert len(set(p.names())) == len(p.names())
    for d in DEFINITIONS:
        assert len(d.name) <= MAX_NAME_LENGTH
        assert d.minimum <= p.get(d.name) <= d.maximum
        assert d.description
    assert p.get("DIVE_DEPTH") == 1.5
    assert p.get("SETTLE_TOL_Z") == 0.05
    assert p.get("SETTLE_TOL_ANG") == 2.0
    assert p.get("PLAN_END_ACTION") == 0


def test_set_checks_bounds_and_names_the_parameter():
    p = Parameters()
    assert p.set("DIVE_DEPTH", 2.0) == 2.0
    assert p.get("DIVE_DEPTH") == 2.0
    with pytest.raises(ParameterValueError, match=r"DIVE_DEPTH: 99 is outside its bounds \[0.2, 5\]"):
        p.set("DIVE_DEPTH", 99)
    assert p.get("DIVE_DEPTH") == 2.0  # unchanged by the refused value
    with pytest.raises(ParameterValueError, match="not finite"):
        p.set("DEPTH_KP", float("nan"))
    with pytest.raises(KeyError, match="NO_SUCH"):
        p.get("NO_SUCH")
    with pytest.raises(KeyError, match="NO_SUCH"):
        p.set("NO_SUCH", 1.0)


def test_integer_parameters_are_rounded_and_masks_decoded():
    p = Parameters()
    assert p.set("PLAN_END_ACTION", 0.9) == 1.0
    p.set("THR_UNUSABLE", 0b00000110)
    assert p.unusable_mask() == frozenset({2, 3})


def test_listeners_hear_accepted_changes_only():
    p = Parameters()
    heard: list[tuple[str, float]] = []
    p.subscribe(lambda n, v: heard.append((n, v)))
    p.set("YAW_KP", 12.0)
    with pytest.raises(ParameterValueError):
        p.set("YAW_KP", -1.0)
    assert heard == [("YAW_KP", 12.0)]


def test_values_persist_in_the_file(tmp_path):
    path = tmp_path / "params.json"
    p = Parameters(path)
    p.set("DEPTH_KP", 55.0)
    doc = json.loads(path.read_text())
    assert doc["values"] == {"DEPTH_KP": 55.0}
    assert Parameters(path).get("DEPTH_KP") == 55.0


def test_bad_file_is_reported_with_its_path(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"format": "odin-fc-params", "version": 1, "values": {"DIVE_DEPTH": 50}}))
    with pytest.raises(ParameterValueError, match=r"params\.json: DIVE_DEPTH: 50"):
        Parameters(path)
    path.write_text("{not json")
    with pytest.raises(ParameterValueError, match="cannot read"):
        Parameters(path)


def test_every_parameter_is_documented_with_its_default():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "flight-controller.md").read_text(encoding="utf-8")
    for d in DEFINITIONS:
        assert f"| `{d.name}` | {d.default:g} |" in doc, d.name
