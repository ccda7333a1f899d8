"""The replanner in a process of its own, so that a solve never stalls the ground station's link.

Why a process: IPOPT runs inside one CasADi call that keeps Python's GIL for the whole solve (up
to seconds), and building and compiling the NLP does too. In a thread of the mission runner that
froze the MAVLink pump: in SITL, which runs ~10× real time, 1 s without a ground heartbeat is
the vehicle's 10 s ``FS_LINK_S`` and the vehicle surfaced by its failsafe (seen in a campaign).

:class:`ReplanService` starts ``python -m ground_station.mission.replan_worker NAME`` when the
mission starts; the worker builds and compiles its replanner at once (while the vehicle dives)
and then answers requests. It implements the :class:`~ground_station.mission.replan.Replanner`
interface, so :func:`~ground_station.mission.replan.replan` and the recovery use it unchanged.
Requests and replies are pickles on the worker's stdin/stdout (two processes of ours on one
machine); the worker's own output and warnings go to its stderr, a log file in the run folder.
A subprocess rather than multiprocessing: it also works inside daemonic Dask workers.
"""

from __future__ import annotations

import contextlib
import json
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from ground_station.mission.replan import REPLANNERS, ReplanError, make_replanner
from odin_fc.model.params import FloatArray
from odin_fc.plan import Plan


class ReplanService:
    """A replanner (``stpp`` or ``rollout``) served by a worker process."""

    def __init__(self, name: str, log_path: Path | None = None) -> None:
        if name not in REPLANNERS:
            raise ValueError(f"replanner: '{name}' is not one of {', '.join(REPLANNERS)}")
        self.name = name
        self.last_method = name
        self._lock = threading.Lock()
        self._log: IO[bytes] | None = open(log_path, "wb") if log_path is not None else None  # noqa: SIM115
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "ground_station.mission.replan_worker", name],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=self._log)  # no log file: the worker's errors reach our stderr (a CLI user sees them)

    def prepare(self) -> None:
        """Nothing to do here: the worker prepares itself as soon as it starts."""

    def dead(self) -> bool:
        """True once the worker process has ended."""
        return self._proc.poll() is not None

    def make(self, x0: FloatArray, xT: FloatArray, failed: tuple[int, ...],
             bounds: tuple[FloatArray, FloatArray] | None = None) -> Plan:
        """Ask the worker for a plan; :class:`ReplanError` for its errors and for a dead worker."""
        with self._lock:
            reply = self._ask(("replan", x0, xT, tuple(failed), bounds))
        if reply[0] == "ok":
            self.last_method = reply[2]
            return reply[1]
        raise ReplanError(reply[1])

    def _ask(self, request: tuple) -> tuple:
        proc = self._proc
        assert proc.stdin is not None and proc.stdout is not None
        try:
            pickle.dump(request, proc.stdin)
            proc.stdin.flush()
            return pickle.load(proc.stdout)
        except (OSError, ValueError, EOFError, pickle.UnpicklingError) as exc:  # ValueError: closed pipe
            code = proc.poll()
            state = f"ended (exit {code})" if code is not None else "failed"
            raise ReplanError(f"the replanner process {state}: {exc or type(exc).__name__}") from None

    def stop(self) -> None:
        """Tell the worker to end now, without waiting for it (:meth:`close` waits).

        SIGTERM, not a "quit" request: the worker reads requests only once it has prepared (up to
        a second and a half of CPU after its start), and it keeps nothing worth a clean exit (every
        request and reply is already in its log, flushed line by line). A request still waiting
        for its reply then fails as a dead worker, which :meth:`make` reports.
        """
        if self._proc.poll() is None:
            self._proc.terminate()

    def close(self) -> None:
        """Stop the worker and wait for it to end (by force if it does not)."""
        proc = self._proc
        self.stop()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()
        if self._log is not None:
            self._log.close()


def serve(name: str, requests: IO[bytes], replies: IO[bytes]) -> int:
    """The worker's loop: prepare, then answer ``("replan", x0, xT, failed, bounds)`` until its input ends."""
    replanner = make_replanner(name)
    try:
        replanner.prepare()
    except Exception as exc:  # the first replan will say what is wrong
        print(f"replanner {name}: preparation failed: {exc!r}", file=sys.stderr, flush=True)
    while True:
        try:
            request = pickle.load(requests)
        except EOFError:
            return 0
        _, x0, xT, failed, bounds = request
        # One JSON line a request in the log, before solving (a replan that never ends is still on
        # record), one after with how long it took: a slow or failed mid-mission replan is solved
        # again from it by itself (replan.make_replanner(name).make(x0, xT, failed, bounds)).
        box = None if bounds is None else [list(map(float, b)) for b in bounds]
        print(json.dumps({"replan": {"x0": list(map(float, x0)), "xT": list(map(float, xT)),
                                     "failed": list(failed), "bounds": box}}), file=sys.stderr, flush=True)
        reply: tuple[Any, ...]
        wall, cpu = time.perf_counter(), time.process_time()
        try:
            plan = replanner.make(x0, xT, failed, bounds)
            reply = ("ok", plan, replanner.last_method)
        except ReplanError as exc:
            reply = ("error", str(exc))
        except Exception as exc:  # a bug must not leave the vehicle waiting for an answer
            reply = ("error", f"replanner {name} crashed: {exc!r}")
        print(json.dumps({"reply": reply[0], "detail": str(reply[-1]),
                          "wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu}),
              file=sys.stderr, flush=True)
        pickle.dump(reply, replies)
        replies.flush()
