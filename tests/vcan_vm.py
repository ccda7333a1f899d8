"""Run the SocketCAN (``vcan``-marked) tests where SocketCAN exists: here, or in a small Linux guest.

::

    python -m tests.vcan_vm            # vcan0 here (or creatable here): pytest -m vcan directly;
                                       # else boot a guest with virtme-ng (vng) and run them inside
    python -m tests.vcan_vm --vm       # always in the guest
    python -m tests.vcan_vm -- -k round_trip     # extra pytest arguments after --

The guest (QEMU, software emulation: KVM is not relied on) runs this machine's kernel package
(``/boot/vmlinuz-*``, ``linux-image-amd64``) on a read-only 9p snapshot of the live file system, so
it sees this Python, its installed packages and this checkout. Inside, a script creates ``vcan0``
and ``vcan1``, then runs ``pytest -m vcan`` with ``ODIN_VCAN_REQUIRED=1`` (a vcan test that would
skip fails instead, tests/conftest.py). The guest's output is streamed; the exit code is pytest's.
A guest that does not boot, or does not finish, is a failure with the reason: never a skip.

Needs (Debian): ``apt-get install -y qemu-system-x86 linux-image-amd64 can-utils busybox-static``
and ``pip install virtme-ng``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
INTERFACES = ("vcan0", "vcan1")  # the tests' bus, and a second one for tests that must not share it
BOOT_MARK = "ODIN-VCAN-VM: guest up"
PYTEST_MARK = "ODIN-VCAN-VM: pytest exit"
INSTALL_HINT = ("apt-get install -y qemu-system-x86 linux-image-amd64 can-utils busybox-static "
                "&& pip install virtme-ng")


class VmError(RuntimeError):
    """The guest cannot be started, or did not finish; the message says why."""


def say(text: str) -> None:
    """One line of this runner's own output (prefixed, so CI logs show who speaks)."""
    print(f"vcan-vm: {text}", flush=True)


def vcan_test_files() -> list[str]:
    """The test files that use the ``vcan`` marker: only these are collected (in the guest every
    import is slow, and collecting the whole suite there took minutes)."""
    return sorted(str(p.relative_to(REPO)) for p in (REPO / "tests").glob("test_*.py")
                  if "mark.vcan" in p.read_text(encoding="utf-8"))


def pytest_command(python: str, extra: Sequence[str]) -> list[str]:
    """``pytest -m vcan`` with durations: the count and wall time are pytest's closing line."""
    # PYTEST_DISABLE_PLUGIN_AUTOLOAD is set by the callers: only pytest-timeout is loaded (the
    # others, hypothesis and pytest-benchmark, cost minutes of imports in the guest)
    return [python, "-m", "pytest", "-p", "pytest_timeout", "-m", "vcan", "-v", "-p", "no:cacheprovider",
            "--durations=10",
            "-rfEsxXP", *vcan_test_files(), *extra]


def has_vcan_here() -> bool:
    """True when this machine has vcan0, or can create it (root, vcan module)."""
    if Path("/sys/class/net/vcan0").exists():
        return True
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    made = subprocess.run(["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True)
    if made.returncode != 0:
        return False
    return subprocess.run(["ip", "link", "set", "up", "vcan0"]).returncode == 0


def setup_interfaces_here() -> None:
    """Create and bring up every interface the tests use (vcan0 exists already)."""
    for iface in INTERFACES:
        if not Path(f"/sys/class/net/{iface}").exists():
            subprocess.run(["ip", "link", "add", "dev", iface, "type", "vcan"], check=True)
        subprocess.run(["ip", "link", "set", "up", iface], check=True)


def run_direct(extra: Sequence[str]) -> int:
    """Run the vcan tests on this machine's own SocketCAN."""
    if os.geteuid() == 0:
        setup_interfaces_here()
    say("this machine has SocketCAN vcan0: running the vcan tests directly")
    env = dict(os.environ, ODIN_VCAN_REQUIRED="1", PYTHONPATH=_pythonpath(),
               PYTEST_DISABLE_PLUGIN_AUTOLOAD="1")
    start = time.monotonic()
    rc = subprocess.run(pytest_command(sys.executable, extra), cwd=REPO, env=env).returncode
    say(f"vcan tests: pytest exit {rc}, {time.monotonic() - start:.1f} s wall")
    return rc


def _pythonpath() -> str:
    parts = [str(REPO), *[p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]]
    return os.pathsep.join(dict.fromkeys(parts))


def find_kernel() -> tuple[Path, str]:
    """The newest ``/boot/vmlinuz-*`` whose modules include vcan; raises :class:`VmError`."""
    found = []
    for image in Path("/boot").glob("vmlinuz-*"):
        version = image.name.removeprefix("vmlinuz-")
        mods = Path("/lib/modules") / version
        if any(mods.glob("kernel/drivers/net/can/vcan.ko*")):
            found.append((image.stat().st_mtime, image, version))
    if not found:
        raise VmError(f"no kernel with the vcan module in /boot and /lib/modules (install: {INSTALL_HINT})")
    _, image, version = max(found)
    return image, version


def find_vng() -> str:
    """The ``vng`` program (on PATH, or beside this Python); raises :class:`VmError`."""
    for candidate in (shutil.which("vng"), str(Path(sys.executable).with_name("vng"))):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    raise VmError(f"virtme-ng's vng not found (install: {INSTALL_HINT})")


def check_tools() -> None:
    """What the guest needs from this machine; raises :class:`VmError` naming what is missing."""
    missing = [tool for tool in ("qemu-system-x86_64", "candump", "cangen", "ip", "busybox")
               if shutil.which(tool) is None]
    if missing:
        raise VmError(f"missing {', '.join(missing)} (install: {INSTALL_HINT})")


#: 9p mount options of the read-only trees the guest's Python reads (interpreter, packages, this
#: checkout): ``cache=loose`` keeps what was read in the guest's page and dentry caches. vng mounts
#: its root without a cache, so every import re-reads every file and re-stats every sys.path entry
#: through 9p, which in software emulation cost minutes per Python start (odin_fc: 180 s).
CACHE_OPTIONS = "trans=virtio,version=9p2000.L,cache=loose,msize=524288,ro"
#: The guest's socket receive buffers: an emulated CPU is ~20x slower than the real one, so at a
#: flood's rate a reader falls behind for seconds; the default 208 KiB (~300 frames) would drop.
RMEM_BYTES = 32 << 20


def cached_trees() -> list[Path]:
    """Directories to export with a cache: the Python prefix(es) and this checkout (nested ones once)."""
    trees: list[Path] = []
    for path in sorted({Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve(), REPO}):
        if not any(path.is_relative_to(t) for t in trees):
            trees.append(path)
    return trees


def cache_qemu_options(trees: Sequence[Path]) -> str:
    """QEMU ``-virtfs`` exports of ``trees`` (tags odin0, odin1, ...), read-only."""
    return " ".join(f"-virtfs local,path={t},mount_tag=odin{k},security_model=none,readonly=on,"
                    "multidevs=remap" for k, t in enumerate(trees))


def guest_script(results: Path, extra: Sequence[str], cached: Sequence[Path] = ()) -> str:
    """The shell script the guest runs: interfaces up, then pytest, its exit code into ``results``."""
    env = {
        "PYTHONPATH": _pythonpath(),
        "ODIN_VCAN_REQUIRED": "1",
        "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1",
        "MPLBACKEND": "Agg",
        "HOME": "/tmp/odin-vcan-home",  # the guest's / is read-only; /tmp is a writable overlay
        "PATH": f"{Path(sys.executable).parent}:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        "PYTHONUNBUFFERED": "1",
    }
    for name in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE"):
        if name in os.environ:
            env[name] = os.environ[name]
    exports = "\n".join(f"export {k}={shlex.quote(v)}" for k, v in env.items())
    mounts = "\n".join(f"mount -t 9p -o {CACHE_OPTIONS} odin{k} {shlex.quote(str(t))} "
                       f"|| echo 'ODIN-VCAN-VM: no cached mount of {t} (uncached 9p: slower)'"
                       for k, t in enumerate(cached))
    links = "\n".join(f"ip link add dev {i} type vcan && ip link set up {i} || fail 'cannot create {i}'"
                      for i in INTERFACES)
    return f"""#!/bin/sh
fail() {{ echo "ODIN-VCAN-VM: guest set-up failed: $1"; echo 3 > {results}/rc; exit 3; }}
echo
echo "{BOOT_MARK} after $(cut -d' ' -f1 /proc/uptime) s guest uptime, kernel $(uname -r), $(nproc) CPUs"
{exports}
mkdir -p "$HOME"
{mounts}
sysctl -q -w net.core.rmem_max={2 * RMEM_BYTES} net.core.rmem_default={RMEM_BYTES} || echo 'no rmem sysctl'
{links}
ip -brief link show type vcan
cd {shlex.quote(str(REPO))} || fail 'no checkout at {REPO}'
{shlex.join(pytest_command(sys.executable, extra))}
rc=$?
echo $rc > {results}/rc
echo "{PYTEST_MARK} $rc after $(cut -d' ' -f1 /proc/uptime) s guest uptime"
exit $rc
"""


def run_vm(extra: Sequence[str], *, memory: str, cpus: int, timeout: float, cache: bool = True) -> int:
    """Boot the guest, run the vcan tests inside, stream its output; returns pytest's exit code."""
    check_tools()
    image, version = find_kernel()
    vng = find_vng()
    with tempfile.TemporaryDirectory(prefix="odin-vcan-vm-") as tmp:
        results = Path(tmp)
        script = results / "guest.sh"
        cached = cached_trees() if cache else []
        script.write_text(guest_script(results, extra, cached), encoding="utf-8")
        script.chmod(0o755)
        cmd = [vng, "--run", str(image), "--disable-kvm", "--force-9p", "--memory", memory,
               "--cpus", str(cpus), "--rwdir", str(results), "--exec", str(script)]
        if cached:  # "=": the value starts with a dash
            cmd.append(f"--qemu-opts={cache_qemu_options(cached)}")
        say(f"no SocketCAN here: booting a guest (kernel {version}, software emulation, {cpus} CPUs, "
            f"{memory}) to run the vcan tests")
        say("  " + shlex.join(cmd))
        start = time.monotonic()
        booted: float | None = None
        tail: list[str] = []
        proc = subprocess.Popen(cmd, cwd=tmp, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, errors="replace", bufsize=1,
                                start_new_session=True)  # its own group: vng and QEMU end together
        assert proc.stdout is not None

        def kill() -> None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)

        expired = threading.Event()

        def expire() -> None:  # a silent, hung guest: the read below ends when vng is killed
            expired.set()
            kill()

        watchdog = threading.Timer(timeout, expire)
        watchdog.start()
        try:
            for line in proc.stdout:
                sys.stdout.write(line)
                sys.stdout.flush()
                tail = [*tail[-30:], line.rstrip()]
                if booted is None and BOOT_MARK in line:
                    booted = time.monotonic() - start
                    say(f"guest booted in {booted:.1f} s wall")
            proc.wait()
        finally:
            watchdog.cancel()
            if proc.poll() is None:  # interrupted (Ctrl-C): do not leave QEMU behind
                kill()
                proc.wait()
        timed_out = expired.is_set()
        total = time.monotonic() - start
        rc_file = results / "rc"
        if timed_out:
            raise VmError(f"the guest did not finish within {timeout:.0f} s (booted: "
                          f"{'yes' if booted is not None else 'no'}); last output:\n" + "\n".join(tail))
        if booted is None:
            raise VmError(f"the guest did not boot (vng exit {proc.returncode} after {total:.1f} s); "
                          "last output:\n" + "\n".join(tail))
        if not rc_file.exists():
            raise VmError(f"the guest booted but did not finish pytest (vng exit {proc.returncode}); "
                          "last output:\n" + "\n".join(tail))
        rc = int(rc_file.read_text().strip() or "1")
        say(f"guest boot {booted:.1f} s, tests {total - booted:.1f} s, whole VM step {total:.1f} s wall; "
            f"pytest exit {rc}")
        return rc


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: returns pytest's exit code (5, no test, is turned into 1), 1 when the VM fails."""
    parser = argparse.ArgumentParser(prog="python -m tests.vcan_vm", description=__doc__.split("\n")[0])
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--vm", action="store_true", help="always run in the guest")
    where.add_argument("--direct", action="store_true", help="never boot a guest (fail without vcan0)")
    parser.add_argument("--memory", default="2G", help="guest memory (default 2G)")
    parser.add_argument("--cpus", type=int, default=2, help="guest CPUs (default 2)")
    parser.add_argument("--timeout", type=float, default=2400.0,
                        help="wall s for the whole guest run (default 2400)")
    parser.add_argument("--no-cache", action="store_true",
                        help="read Python and the checkout through vng's uncached 9p root (slower)")
    parser.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = parser.parse_args(argv)
    # SIGTERM (a CI time limit) unwinds like Ctrl-C, so the guest is killed on the way out
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        if args.direct or (not args.vm and has_vcan_here()):
            rc = run_direct(args.pytest_args)
        else:
            rc = run_vm(args.pytest_args, memory=args.memory, cpus=args.cpus, timeout=args.timeout,
                        cache=not args.no_cache)
    except VmError as exc:
        say(f"FAILED: {exc}")
        return 1
    if rc == 5:
        say("FAILED: pytest collected no vcan test")
        return 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
