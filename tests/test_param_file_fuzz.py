"""Parameter files a user hands in (the vehicle model's ``--params`` JSON, the FC's tuning file),
mangled at random: a ParameterError / ParameterValueError naming the problem, never another
exception, and never a non-finite value in force.

Found here: a file whose JSON was not an object (``[1]``, ``null``, ``42``) raised AttributeError
from both readers; a TCM section of the wrong shape raised TypeError/AttributeError/KeyError; a file
that was not UTF-8 raised UnicodeDecodeError out of the FC's tuning-file reader.
"""

from __future__ import annotations

import copy
import json
import math
import random
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from odin_fc.model import params as model_params
from odin_fc.model.params import ParameterError, load_params, parse_params
from odin_fc.parameters import Parameters, ParameterValueError

VEHICLE = json.loads((Path(model_params.__file__).parent / "vehicle.json").read_text())
TUNING = {"format": "odin-fc-params", "version": 1, "values": {"DIVE_DEPTH": 2.0, "THR_UNUSABLE": 4}}
ODD = (None, True, 0, -1.5, 1e308, "x", "e1", [], {}, [[1, 2]], {"a": [None]})


def _paths(o: Any, p: tuple = ()) -> Iterator[tuple]:
    yield p
    items = o.items() if isinstance(o, dict) else enumerate(o) if isinstance(o, list) else ()
    for k, v in items:
        yield from _paths(v, (*p, k))


def mangle(doc: Any, rng: random.Random) -> Any:
    """``doc`` with 1..3 of its values (any depth, or the whole) replaced by odd ones or deleted."""
    doc = copy.deepcopy(doc)
    spots = list(_paths(doc))
    for _ in range(rng.randint(1, 3)):
        spot = rng.choice(spots)
        if not spot:
            return rng.choice(ODD)
        parent = doc
        try:
            for k in spot[:-1]:
                parent = parent[k]
            if isinstance(parent, dict) and rng.random() < 0.2:
                del parent[spot[-1]]
            else:
                parent[spot[-1]] = copy.deepcopy(rng.choice(ODD))
        except (KeyError, IndexError, TypeError):
            pass  # an earlier change removed this spot
    return doc


def fuzz(read: Callable[[bytes], Any], doc: Any, expected: Any, variants: int, seed: int) -> list[str]:
    """Exceptions other than ``expected`` over ``variants`` mangled, truncated or non-UTF-8 files."""
    rng = random.Random(seed)
    found = []
    for i in range(variants):
        raw = json.dumps(mangle(doc, rng)).encode()
        if i % 10 == 1:
            raw = raw[: rng.randrange(len(raw) + 1)]
        elif i % 10 == 2:
            raw = raw[:5] + b"\xff\xfe" + raw[5:]
        try:
            read(raw)
        except expected:
            pass
        except Exception as exc:
            found.append(f"variant {i}: {exc!r}")
    return found


def read_vehicle(tmp: Path) -> Callable[[bytes], Any]:
    def read(raw: bytes) -> Any:
        (tmp / "vehicle.json").write_bytes(raw)
        p = load_params(tmp / "vehicle.json")
        assert all(math.isfinite(v) for v in (p.mass, p.gravity, p.water_density))
        return p
    return read


def read_tuning(tmp: Path) -> Callable[[bytes], Any]:
    def read(raw: bytes) -> Any:
        (tmp / "params.json").write_bytes(raw)
        ps = Parameters(tmp / "params.json")
        for name in ps.names():
            d, v = ps.definition(name), ps.get(name)
            assert math.isfinite(v) and d.minimum <= v <= d.maximum, (name, v)
        return ps
    return read


def test_mangled_vehicle_parameter_files_raise_only_parameter_error(tmp_path):
    assert fuzz(read_vehicle(tmp_path), VEHICLE, ParameterError, 1500, seed=1) == []


def test_mangled_tuning_files_raise_only_parameter_value_error(tmp_path):
    assert fuzz(read_tuning(tmp_path), TUNING, ParameterValueError, 1500, seed=2) == []


def test_the_parameter_harness_notices_a_reader_without_its_checks():
    """The harness can fail: the vehicle-file parser without its boundary check raises TypeError etc."""
    def careless(raw: bytes) -> Any:
        return model_params._parse(json.loads(raw), raw.decode())

    assert fuzz(careless, VEHICLE, (ParameterError, json.JSONDecodeError, UnicodeDecodeError), 500, seed=1)


@pytest.mark.parametrize("text", ["[1]", "null", "42", '"x"'])
def test_json_that_is_not_an_object_is_refused_clearly(tmp_path, text):
    with pytest.raises(ParameterError, match="expected format"):
        parse_params(text)
    (tmp_path / "p.json").write_text(text)
    with pytest.raises(ParameterValueError, match="not an odin-fc-params file"):
        Parameters(tmp_path / "p.json")


def test_a_tcm_of_the_wrong_shape_is_refused_clearly():
    doc = copy.deepcopy(VEHICLE)
    doc["thrusters"]["tcm_constants"] = [1, 2]
    with pytest.raises(ParameterError, match="malformed"):
        parse_params(json.dumps(doc))


def test_a_file_that_is_not_utf8_is_refused_clearly(tmp_path):
    (tmp_path / "p.json").write_bytes(b'{"format": "\xff"}')
    with pytest.raises(ParameterValueError, match="cannot read the parameter file"):
        Parameters(tmp_path / "p.json")
    with pytest.raises(ParameterError, match="not UTF-8"):
        load_params(tmp_path / "p.json")
