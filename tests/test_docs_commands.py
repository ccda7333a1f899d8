"""The docs check: every command block of README.md and docs/*.md marked runnable runs and succeeds.

The marker is an HTML comment on the line right before the opening fence (invisible on GitHub):

    <!-- runnable -->
    ```sh
    odin-gs plan show plans/stpp2-ct2.json --no-plot
    ```

Only cheap commands get it (seconds, no network beyond loopback, nothing outside the run folder).
Each block runs in ``bash -euo pipefail`` with a temporary HOME and a temporary working directory
that links the repository's tracked top-level entries (so ``plans/...`` resolves and ``runs/...``
lands in the temporary directory), with this tree's packages first on PYTHONPATH, under a timeout.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- runnable -->"
SHELLS = ("sh", "bash", "shell")
TIMEOUT_S = 180


def runnable_blocks(path: Path) -> list[tuple[int, str]]:
    """(line of the opening fence, body) of each block marked runnable in ``path``."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks = []
    for i, line in enumerate(lines):
        if line.strip() != MARKER:
            continue
        fence = re.match(r"^(```+)\s*(\w*)\s*$", lines[i + 1]) if i + 1 < len(lines) else None
        if fence is None or fence[2] not in SHELLS:
            raise ValueError(f"{path.name}:{i + 1}: {MARKER} must stand right before a ```sh/```bash block")
        end = next((j for j in range(i + 2, len(lines)) if lines[j].startswith(fence[1])), None)
        if end is None:
            raise ValueError(f"{path.name}:{i + 2}: runnable block is not closed")
        blocks.append((i + 2, "\n".join(lines[i + 2 : end]) + "\n"))
    return blocks


def _doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _all_blocks() -> list[tuple[str, str]]:
    return [(f"{p.relative_to(ROOT)}:{line}", body)
            for p in _doc_files() for line, body in runnable_blocks(p)]


def run_block(body: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    """Run one block as the docs say, isolated in ``tmp``."""
    home, cwd = tmp / "home", tmp / "work"
    home.mkdir()
    cwd.mkdir()
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    for top in sorted({name.split("/")[0] for name in tracked.splitlines()}):
        (cwd / top).symlink_to(ROOT / top)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "COV_"))}
    bindir = str(Path(sys.executable).parent)  # odin-gs/odin-sim of this interpreter's environment
    env.update(HOME=str(home), PYTHONPATH=os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]),
               PATH=os.pathsep.join([bindir, env.get("PATH", "")]), MPLBACKEND="Agg")
    return subprocess.run(["bash", "-euo", "pipefail", "-c", body], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)


def test_there_are_runnable_blocks():
    """The check must check something: README and docs together mark several blocks."""
    assert len(_all_blocks()) >= 3


@pytest.mark.parametrize(("where", "body"), _all_blocks(), ids=[w for w, _ in _all_blocks()])
def test_runnable_block_succeeds(where, body, tmp_path):
    proc = run_block(body, tmp_path)
    assert proc.returncode == 0, (f"{where} failed ({proc.returncode}):\n{body}\n"
                                  f"{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")


def test_the_check_can_fail(tmp_path):
    """A marked block whose command fails (also in the middle of a pipe) fails the check."""
    doc = tmp_path / "x.md"
    doc.write_text(f"text\n\n{MARKER}\n```sh\nfalse | cat\necho never\n```\n\n```sh\nnot marked\n```\n")
    ((line, body),) = runnable_blocks(doc)
    assert line == 4 and body == "false | cat\necho never\n"
    assert run_block(body, tmp_path).returncode != 0
    bad = tmp_path / "y.md"
    bad.write_text(f"{MARKER}\n\n```sh\nls\n```\n")  # marker not right before the fence
    with pytest.raises(ValueError, match="must stand right before"):
        runnable_blocks(bad)
