"""Regenerate the committed pymavlink module of the ODIN dialect from ``odin.xml``.

Run ``python -m odin_fc.protocol.mavlink.regenerate`` after editing the XML and commit the result;
``tests/test_mavlink_dialect.py`` regenerates into a temporary folder and fails on any difference
(except mavgen's ``DIALECT = ...`` line, which holds the output path).
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

from pymavlink.generator import mavgen, mavparse

HERE = Path(__file__).resolve().parent
XML_PATH = HERE / "odin.xml"
GENERATED_DIR = HERE / "generated"
DIALECT_NAME = "odin"


def generate(output_dir: Path = GENERATED_DIR) -> Path:
    """Run mavgen (MAVLink 2, Python 3, schema validation) into ``output_dir``; return the module path."""
    output_dir.mkdir(parents=True, exist_ok=True)
    opts = mavgen.Opts(
        output=str(output_dir / DIALECT_NAME),
        wire_protocol=mavparse.PROTOCOL_2_0,
        language="Python3",
        validate=True,
    )
    # mavgen prints progress lines; keep them out of the caller's output unless it fails.
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        ok = mavgen.mavgen(opts, [str(XML_PATH)])
    if not ok:
        raise RuntimeError(f"mavgen failed on {XML_PATH}:\n{log.getvalue()}")
    return output_dir / f"{DIALECT_NAME}.py"


def comparable_lines(path: Path) -> list[str]:
    """The module's lines without mavgen's ``DIALECT = ...`` line (it differs by output path)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    return [line for line in lines if not line.startswith("DIALECT = ")]


def main() -> int:
    """Regenerate in place and say where."""
    path = generate()
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
