"""Import rules between the three parts (docs/architecture.md), checked on the source with ast.

- odin_fc imports neither sim_bridge nor ground_station;
- sim_bridge never imports ground_station.

Every .py file is parsed (no import is executed), including imports inside functions, relative
imports (resolved against the file's package) and importlib.import_module / __import__ calls with
a literal module name.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "odin_fc": ("sim_bridge", "ground_station"),
    "sim_bridge": ("ground_station",),
}


def _module_of(path: Path) -> list[str]:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return parts


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = _module_of(path)
    if path.name != "__init__.py":
        package = package[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            found.extend((node.lineno, f"{name}.{a.name}") for a in node.names)
        elif isinstance(node, ast.Call):
            fn = node.func
            fname = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if fname in ("import_module", "__import__") and node.args:
                arg = node.args[0]
                if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                    found.append((node.lineno, arg.value))
    return found


def _violations(part: str) -> list[str]:
    bad = []
    for path in sorted((ROOT / part).rglob("*.py")):
        for line, name in imported_modules(path):
            top = name.split(".")[0]
            if top in FORBIDDEN[part]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("part", sorted(FORBIDDEN))
def test_import_rules(part):
    assert (ROOT / part).is_dir()
    assert _violations(part) == []


def test_the_checker_sees_every_kind_of_import(tmp_path, monkeypatch):
    """The check itself must be able to fail: plant each kind of forbidden import and find it."""
    pkg = tmp_path / "odin_fc" / "sub"
    pkg.mkdir(parents=True)
    (tmp_path / "odin_fc" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(
        "import sim_bridge.physics\n"
        "def f():\n    from ground_station import planner\n"
        "import importlib\nm = importlib.import_module('sim_bridge.esc')\n"
        "from .. import ok\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    names = [n for _, n in imported_modules(pkg / "a.py")]
    assert "sim_bridge.physics" in names and "ground_station" in names and "sim_bridge.esc" in names
    assert "odin_fc.ok" in names  # relative import resolved to its package
    assert len(_violations("odin_fc")) == 4  # import, from-import and its name, import_module
