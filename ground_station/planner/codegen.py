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

#: Sources above this many characters are compiled with -O0: the RK4 shooting blocks (2.5 MB of C)
#: take 31 s at -O1 and 6 s at -O0 on the development machine and run 2× slower at -O0, still 6×
#: faster than CasADi's virtual machine (measured on the arc Hessian: 290 / 45 / 22 µs a call).
LARGE_SOURCE = 1_500_000

_LOADED: dict[str, list[ca.Function]] = {}
_FAILED: set[str] = set()
_BY_SIGNATURE: dict[tuple, list[ca.Function]] = {}


def cache_dir() -> Path:
    """Where compiled libraries live: $ODIN_PLANNER_CACHE or ~/.cache/odin-planner."""
    root = os.environ.get("ODIN_PLANNER_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "odin-planner"


def enabled() -> bool:
    """Compilation is on unless ODIN_PLANNER_JIT=0, and needs a C compiler."""
    if os.environ.get("ODIN_PLANNER_JIT", "1") == "0":
        return False
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def compiled(functions: list[ca.Function], signature: tuple | None = None) -> tuple[list[ca.Function], str]:
    """Compiled equivalents of ``functions`` (same names and signatures), and a note.

    Returns the originals with a note saying why when compilation is off or fails. With a
    ``signature`` that fully determines the functions, a second call in the same process skips
    generating the C source (≈0.5 s for the RK4 shooting blocks).
    """
    if not enabled():
        return functions, "interpreted (no C compiler or ODIN_PLANNER_JIT=0)"
    if signature is not None and signature in _BY_SIGNATURE:
        return _BY_SIGNATURE[signature], "compiled (cached in process)"
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("odin_blocks.c", {"with_header": False})
        for fn in functions:
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, "odin_blocks.c").read_text()
    key = hashlib.sha256(source.encode()).hexdigest()[:20]
    if key in _LOADED:
        if signature is not None:
            _BY_SIGNATURE[signature] = _LOADED[key]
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
                opt = "-O1" if len(source) <= LARGE_SOURCE else "-O0"
                subprocess.run([cc, "-shared", "-fPIC", opt, "-o", str(out), str(src)], check=True,
                               capture_output=True, timeout=300)
                os.replace(out, lib)
            note = "compiled (new library)"
        loaded = [ca.external(fn.name(), str(lib)) for fn in functions]
    except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
        _FAILED.add(key)
        return functions, f"interpreted (compilation failed: {str(exc).splitlines()[0][:120]})"
    _LOADED[key] = loaded
    if signature is not None:
        _BY_SIGNATURE[signature] = loaded
    return loaded, note
