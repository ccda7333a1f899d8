"""The ODIN MAVLink dialect (``odin.xml``, includes common.xml) and how pymavlink finds it.

The mavgen output is committed in ``generated/odin.py``. It is always imported as
``pymavlink.dialects.v20.odin`` (our folder appended to that package's ``__path__``), so this
code, ``mavutil.mavlink_connection(..., dialect="odin")``, MAVProxy ``--dialect odin`` and
mavlogdump all use the same message classes. For MAVProxy and mavlogdump (separate processes)
put :data:`SITE_DIR` on ``PYTHONPATH``: its ``sitecustomize.py`` does the same registration.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import ModuleType
from typing import Any

HERE = Path(__file__).resolve().parent
XML_PATH = HERE / "odin.xml"
GENERATED_DIR = HERE / "generated"
#: Folder with a ``sitecustomize.py`` that registers the dialect in any Python process.
SITE_DIR = HERE / "site"
DIALECT_NAME = "odin"


def register() -> None:
    """Make ``pymavlink.dialects.v20.odin`` importable and select MAVLink 2 for mavutil."""
    # mavutil picks dialects/v10 unless MAVLINK20 is set when a dialect is chosen; ODIN is MAVLink 2 only.
    os.environ.setdefault("MAVLINK20", "1")
    import pymavlink.dialects.v20 as v20

    if str(GENERATED_DIR) not in v20.__path__:
        v20.__path__.append(str(GENERATED_DIR))


def dialect() -> ModuleType:
    """The generated dialect module (``pymavlink.dialects.v20.odin``)."""
    register()
    return importlib.import_module(f"pymavlink.dialects.v20.{DIALECT_NAME}")


def mavlink_connection(device: str, **kwargs: Any) -> Any:
    """``mavutil.mavlink_connection`` with the ODIN dialect and MAVLink 2."""
    register()
    from pymavlink import mavutil

    return mavutil.mavlink_connection(device, dialect=DIALECT_NAME, **kwargs)


__all__ = [
    "DIALECT_NAME", "GENERATED_DIR", "SITE_DIR", "XML_PATH", "dialect", "mavlink_connection", "register",
]
