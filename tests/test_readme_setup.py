"""Issue 16: the README's first screen is the ArduSub-style start, its examples write under runs/,
and MAVProxy is an extra of its own (the lean set-up), installed by CI for the interop tests."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _commands() -> list[str]:
    blocks = re.findall(r"```bash\n(.*?)```", README, re.S)
    return [line.split("#")[0].strip() for block in blocks for line in block.splitlines() if line.strip()]


def test_first_screen_starts_a_vehicle_and_connects_with_no_options():
    first = "\n".join(README.splitlines()[:40])
    assert "odin-sim vehicle " in first or "odin-sim vehicle\n" in first
    for words in ("odin-gs console", "mavproxy.py", "QGroundControl"):
        assert words in first, words
    console_lines = [c for c in _commands() if c.startswith(("odin-gs console", "mavproxy.py"))]
    assert "odin-gs console" in console_lines and "mavproxy.py" in console_lines  # no options needed


def test_examples_write_under_runs():
    outputs = []
    for command in _commands():
        for match in re.finditer(r"--out(?:-dir)?\s+(\S+)", command):
            outputs.append(match.group(1))
    assert outputs, "no example writes anything?"
    assert all(p.startswith("runs/") for p in outputs), outputs
    ignored = (ROOT / ".gitignore").read_text().splitlines()
    assert "runs/" in ignored


def test_mavproxy_is_its_own_extra_and_ci_installs_it():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert not any(d.lower().startswith("mavproxy") for name in ("test", "dev") for d in extras[name])
    assert any(d.startswith("MAVProxy") for d in extras["mavproxy"])
    assert "python3 -m pip install -e \".[test,dev]\"" in README  # the lean set-up, as the README says
    ci = (ROOT / ".ci" / "run").read_text()
    install = next(line for line in ci.splitlines() if "pip install -e" in line)
    assert "mavproxy" in install and "test" in install
