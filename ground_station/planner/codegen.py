"""Compile small CasADi functions to C once and cache the shared library on disk.

The planner's per-interval functions (RK2 residual, its Jacobian and Hessian) are evaluated
thousands of times per IPOPT iteration; compiled, they run ~8x faster than in CasADi's virtual
machine. The C source is generated on every run (fast) and its SHA-256 names the library, so a
cached library is never stale. If no compiler works, the caller keeps the interpreted functions.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

_LOADED: dict[str, list[ca.Function]] = {}
_FAILED: set[str] = set()


def cache_dir() -> Path:
    """Where compiled libraries live: $ODIN_PLANNER_CACHE or ~/.cache/odin-planner."""
    root = os.environ.get("ODIN_PLANNER_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "odin-planner"


def enabled() -> bool:
    """Compilation is on unless ODIN_PLANNER_JIT=0, and needs a C compiler."""
    if os.environ.get("ODIN_PLANNER_JIT", "1") == "0":
        return False
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def compiled(functions: list[ca.Function]) -> tuple[list[ca.Function], str]:
    """Compiled equivalents of ``functions`` (same names and signatures), and a note.

    Returns the originals with a note saying why when compilation is off or fails.
    """
    if not enabled():
        return functions, "interpreted (no C compiler or ODIN_PLANNER_JIT=0)"
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("odin_blocks.c", {"with_header": False})
        for fn in functions:
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, "odin_blocks.c").read_text()
    key = hashlib.sha256(source.encode()).hexdigest()[:20]
    if key in _LOADED:
        return _LOADED[key], "compiled (cached in process)"
    if key in _FAILED:
        return functions, "interpreted (compilation failed earlier)"
    lib = cache_dir() / f"blocks_{key}.so"
    note = "compiled (cached library)"
    try:
        if not lib.exists():
            lib.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
                src = Path(tmp, "blocks.c")
                src.write_text(source)
                out = Path(tmp, "blocks.so")
                cc = os.environ.get("CC", "gcc")
                subprocess.run([cc, "-shared", "-fPIC", "-O1", "-o", str(out), str(src)], check=True,
                               capture_output=True, timeout=300)
                os.replace(out, lib)
            note = "compiled (new library)"
        loaded = [ca.external(fn.name(), str(lib)) for fn in functions]
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        _FAILED.add(key)
        return functions, f"interpreted (compilation failed: {str(exc).splitlines()[0][:120]})"
    _LOADED[key] = loaded
    return loaded, note
