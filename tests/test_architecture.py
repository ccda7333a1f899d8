"""Import rules between the three parts (docs/architecture.md), checked on the source with ast.

- odin_fc imports neither sim_bridge nor ground_station;
- sim_bridge never imports ground_station;
- ground_station imports of odin_fc only what the real vehicle also publishes (odin_fc.model,
  odin_fc.plan, odin_fc.protocol) and the helpers with no vehicle knowledge (odin_fc.util), and
  nothing of sim_bridge: it reaches the simulator through its CLI, its fault endpoint (MAVLink) and
  its run files, never through an import.

Every .py file is parsed (no import is executed), including imports inside functions, relative
imports (resolved against the file's package) and importlib.import_module / __import__ calls with
a literal module name.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Set
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "odin_fc": ("sim_bridge", "ground_station"),
    "sim_bridge": ("ground_station",),
    "ground_station": ("sim_bridge",),
}
#: Of another part, only these subpackages (an allow-list: a new odin_fc package is refused until
#: the rule in docs/architecture.md says the ground station may use it).
ALLOWED = {
    "ground_station": {"odin_fc": ("odin_fc.model", "odin_fc.plan", "odin_fc.protocol", "odin_fc.util")},
}
#: Known breaks of the rule that are being moved (issue 15): (file, imported module). Each one must
#: still exist (test_pending_breaks_still_exist), so the entry goes when the import does.
PENDING: set[tuple[str, str]] = set()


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


def _breaks_rule(part: str, name: str) -> bool:
    top = name.split(".")[0]
    if top in FORBIDDEN[part]:
        return True
    allowed = ALLOWED.get(part, {}).get(top)
    if allowed is None or name == top:  # not restricted, or the bare package (its __init__ docstring)
        return False
    return not any(name == a or name.startswith(a + ".") for a in allowed)


def _violations(part: str, pending: Set[tuple[str, str]] = frozenset()) -> list[str]:
    bad = []
    for path in sorted((ROOT / part).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for line, name in imported_modules(path):
            if _breaks_rule(part, name) and (rel, name) not in pending:
                bad.append(f"{rel}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("part", sorted(FORBIDDEN))
def test_import_rules(part):
    assert (ROOT / part).is_dir()
    assert _violations(part, PENDING) == []


def test_pending_breaks_still_exist():
    """A PENDING entry whose import is gone must be deleted, so the list cannot hide a new break."""
    found = {(path, name) for path, name in PENDING
             if any(n == name for _, n in imported_modules(ROOT / path))} if PENDING else set()
    assert found == PENDING


def _plant(root: Path, part: str, files: dict[str, str]) -> Path:
    """A package ``part``/sub under ``root`` with ``files`` (name -> source); returns the sub folder."""
    pkg = root / part / "sub"
    pkg.mkdir(parents=True)
    (root / part / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    for name, text in files.items():
        (pkg / name).write_text(text)
    return pkg


def test_ground_station_rule_refuses_internals(tmp_path, monkeypatch):
    """Plant ground-station imports of FC internals and of the simulator: each found, allowed ones not."""
    _plant(tmp_path, "ground_station", {"bad.py": (
        "from odin_fc.executor.playback import relative_state\n"
        "import odin_fc.messages\n"
        "def f():\n    from sim_bridge.truth import load_truth\n"
        "from odin_fc import app\n"
        "from odin_fc.modelling import x\n"  # a prefix of an allowed name is not allowed
    ), "good.py": (
        "from odin_fc.model.params import N_THRUSTERS\nfrom odin_fc.plan import Plan\n"
        "from odin_fc.protocol.faults import parse_fault\nimport odin_fc.protocol.mavlink\n"
        "from odin_fc.util.files import atomic_write_text\nfrom odin_fc import plan\n"
    )})
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    bad = _violations("ground_station")
    assert all(b.startswith("ground_station/sub/bad.py:") for b in bad), bad
    assert sorted(b.split(" imports ")[1] for b in bad) == sorted([
        "odin_fc.executor.playback", "odin_fc.executor.playback.relative_state", "odin_fc.messages",
        "sim_bridge.truth", "sim_bridge.truth.load_truth", "odin_fc.app",
        "odin_fc.modelling", "odin_fc.modelling.x",
    ])


def test_the_checker_sees_every_kind_of_import(tmp_path, monkeypatch):
    """The check itself must be able to fail: plant each kind of forbidden import and find it."""
    pkg = _plant(tmp_path, "odin_fc", {"a.py": (
        "import sim_bridge.physics\n"
        "def f():\n    from ground_station import planner\n"
        "import importlib\nm = importlib.import_module('sim_bridge.esc')\n"
        "from .. import ok\n"
    )})
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    names = [n for _, n in imported_modules(pkg / "a.py")]
    assert "sim_bridge.physics" in names and "ground_station" in names and "sim_bridge.esc" in names
    assert "odin_fc.ok" in names  # relative import resolved to its package
    assert len(_violations("odin_fc")) == 4  # import, from-import and its name, import_module


def test_the_flight_controller_loads_its_lp_solver_at_start_not_at_its_first_fault():
    """odin_fc.model imports scipy.optimize on first use (the ground station rarely needs it); the
    FC must still have it once started, so the LPs of a fault reaction never wait for an import."""
    import subprocess
    import sys

    probe = ("import sys; import odin_fc.model.thrusters; before = 'scipy.optimize' in sys.modules; "
             "import odin_fc.app; print(before, 'scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"], out.stdout + out.stderr
