"""No dead code in odin_fc, ground_station and sim_bridge: vulture (pinned in the dev extras), as
configured in pyproject.toml [tool.vulture], with tests/vulture_whitelist.py for its false positives.

Tests and benchmarks are read as users of the packages; their own findings are not checked.
"""

from __future__ import annotations

import functools
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("odin_fc", "ground_station", "sim_bridge")
WHITELIST = ROOT / "tests" / "vulture_whitelist.py"
#: Known dead code in files another engineer is rewriting now (issue 11): (file, name). Each must
#: still be reported (test_pending_dead_code_is_still_there), so an entry goes with its code.
PENDING: set[tuple[str, str]] = set()
_FINDING = re.compile(
    r"^(?P<path>[^:]+):(?P<line>\d+): (?P<what>.+?) '(?P<name>[^']+)' \((?P<conf>\d+)% confidence")


def vulture(*args: str, cwd: Path = ROOT) -> list[tuple[str, str, str]]:
    """(path, name, what) of every finding of ``python -m vulture ARGS`` run in ``cwd``."""
    proc = subprocess.run([sys.executable, "-m", "vulture", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode in (0, 3), proc.stderr  # 3: dead code found; anything else: vulture failed
    found = []
    for line in proc.stdout.splitlines():
        m = _FINDING.match(line)
        assert m, f"unexpected vulture output: {line!r}"
        found.append((m["path"], m["name"], m["what"]))
    return found


@functools.cache
def _package_findings() -> frozenset[tuple[str, str]]:
    """One vulture run over the tree, shared by the tests below."""
    return frozenset((path, name) for path, name, _ in vulture() if path.split("/")[0] in PACKAGES)


def test_no_dead_code_in_the_packages():
    assert _package_findings() - PENDING == set()


def test_pending_dead_code_is_still_there():
    """A PENDING entry whose code is gone must be deleted, so the list cannot hide new dead code."""
    assert _package_findings() >= PENDING


def test_the_check_finds_planted_dead_code(tmp_path):
    pkg = tmp_path / "odin_fc"
    pkg.mkdir()
    (pkg / "mod.py").write_text(
        "def used():\n    return 1\n\n\ndef never_called():\n    return 2\n\n\nprint(used())\n")
    found = vulture("odin_fc", cwd=tmp_path)  # no pyproject there: vulture's defaults
    assert [(p, n) for p, n, _ in found] == [("odin_fc/mod.py", "never_called")]


def test_whitelist_names_still_exist():
    """Every whitelisted name is still defined in the packages (a stale entry would hide a new one)."""
    names = re.findall(r"^_\.(\w+)$", WHITELIST.read_text(encoding="utf-8"), flags=re.M)
    assert len(names) > 20
    source = "\n".join(p.read_text(encoding="utf-8") for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                       if "generated" not in p.parts)
    missing = [n for n in names if not re.search(rf"\b{re.escape(n)}\b\s*(=|\(|:|,)", source)]
    assert missing == []
