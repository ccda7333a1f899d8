"""Sweeps over failure sets and time factors: the paper's Tables III/IV, computed in parallel.

A sweep is a list of independent *cells* (failure set, criterion, cT). Each cell is one planner
solve, run through any executor with the ``concurrent.futures`` interface: a local
:class:`~concurrent.futures.ProcessPoolExecutor` by default, or a Dask cluster through
``distributed.Client(address).get_executor()`` — one code path (:func:`run_sweep`) for both.

Results are appended to a journal (``cells.jsonl``, one JSON line per finished cell, flushed and
fsynced) by the parent process as each cell completes, so a crash loses at most the cells that
were still running; a rerun with the same settings skips every journalled cell. A cell that did
not solve is reported by its status (``infeasible``: the planner refused it with a certificate or
found no converged start; ``failed``; ``error``) and never carries a number. The §2.5 test does not
decide anything here: every failure set is solved (``uncontrollable`` is only read from old journals).

``--failed-sets all-tables`` is every row of the paper's Tables III and IV (:data:`TABLE_SETS`);
:func:`markdown_table` puts the paper's values that ``shared/docs/odin-model.md`` gives
(:data:`PAPER_VALUES`, no others) beside ours, with how many starts agreed and the wall time.
"""

from __future__ import annotations

import csv
import hashlib
import importlib
import io
import itertools
import json
import math
import re
import resource
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from ground_station.jsonl import SkippedLine, append_record, read_records
from ground_station.planner_io import finite_or_none, parse_thruster_sets
from odin_fc.model.params import N_STATES, N_THRUSTERS, VehicleParams, default_params
from odin_fc.util.files import atomic_write_text

SWEEP_FORMAT = "odin-sweep"
SWEEP_VERSION = 1
JOURNAL_NAME = "cells.jsonl"
DEFAULT_PLANNER = "ground_station.planner"

#: Statuses of a finished cell. Only "ok" carries numbers.
OK, INFEASIBLE, FAILED, UNCONTROLLABLE, ERROR = "ok", "infeasible", "failed", "uncontrollable", "error"
#: Statuses a rerun keeps (deterministic outcomes); "error" (a crash, a bug) is always retried.
FINAL_STATUSES = (OK, INFEASIBLE, FAILED, UNCONTROLLABLE)

SWEEP_CRITERIA = ("min-time", "min-consumption", "stpp-min-consumption", "stpp-min-time")

#: The failure sets of the paper's Tables III and IV (the fully actuated row first).
TABLE_SETS: tuple[tuple[int, ...], ...] = (
    (), (1,), (2,), (3,), (4,), (5,), (6,), (7,), (8,), (2, 5), (5, 6), (6, 7),
    (1, 2, 6), (2, 5, 6), (4, 5, 8), (6, 7, 8))

#: The paper's values given in shared/docs/odin-model.md (and only those): (failed, criterion, cT).
PAPER_VALUES: dict[tuple[tuple[int, ...], str, float | None], float] = {
    ((), "min-time", None): 17.3083,
    ((), "min-consumption", 1.5): 211.9413,
    ((), "min-consumption", 2.0): 160.6891,
    ((), "min-consumption", 2.5): 151.5259,
    ((3,), "min-time", None): 18.4164,
    ((), "stpp-min-consumption", 2.0): 173.8771,
    ((), "stpp-min-consumption", 2.5): 163.0436,
}


class SweepError(ValueError):
    """Bad sweep settings (the message names the option)."""


# --- cells ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Cell:
    """One solve of the sweep: a failure set, a criterion and (for consumption) the time factor."""

    failed: tuple[int, ...]
    criterion: str
    c_t: float | None = None

    @property
    def key(self) -> str:
        """Stable text key, e.g. ``failed=2,3|min-consumption|ct=2``."""
        ct = "-" if self.c_t is None else f"{self.c_t:g}"
        return f"failed={','.join(map(str, self.failed)) or 'none'}|{self.criterion}|ct={ct}"


@dataclass(frozen=True)
class SweepConfig:
    """Everything besides the cell that changes a result; its fingerprint guards resumption."""

    x0: tuple[float, ...] = (0.0,) * N_STATES
    xT: tuple[float, ...] = (5.0, 4.0, 1.0) + (0.0,) * (N_STATES - 3)  # noqa: N815 (the paper's χT)
    grid: int = 1000
    p: int = 2
    junction: float | None = None
    params_sha256: str = ""
    params_path: str | None = None  # None: the vehicle's own parameter file
    planner: str = DEFAULT_PLANNER  # module with the planner API: PlanRequest, PlanningError, solve

    @property
    def fingerprint(self) -> str:
        """Hash of the settings; journal lines from other settings are never reused."""
        doc = asdict(self)
        doc.pop("params_path")  # the hash of the file's content is what matters, not its path
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class CellResult:
    """The outcome of one cell; numbers only when ``status == "ok"``."""

    cell: Cell
    status: str
    duration: float | None = None
    consumption: float | None = None
    final_state_error: float | None = None
    iterations: int | None = None
    solve_time: float | None = None
    cpu_time: float | None = None  # CPU seconds of the solve, its multi-start workers included
    solver_status: str = ""
    message: str = ""
    fingerprint: str = ""
    starts: str = ""  # "agreeing/converged/starts" of the multi-start, e.g. "5/7/9"
    knots_sha256: str = ""  # hash of the plan's knots (run-to-run comparison)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (the cell flattened in)."""
        doc = asdict(self)
        doc.pop("cell")
        return {"key": self.cell.key, "failed": list(self.cell.failed), "criterion": self.cell.criterion,
                "c_t": self.cell.c_t, **doc}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> CellResult:
        """Inverse of :meth:`to_json`; raises KeyError/TypeError/ValueError on a malformed line."""
        cell = Cell(tuple(int(i) for i in doc["failed"]), str(doc["criterion"]),
                    None if doc["c_t"] is None else float(doc["c_t"]))
        fields = {k: doc.get(k) for k in ("duration", "consumption", "final_state_error",
                                           "iterations", "solve_time", "cpu_time")}
        return cls(cell=cell, status=str(doc["status"]), solver_status=str(doc.get("solver_status", "")),
                   message=str(doc.get("message", "")), fingerprint=str(doc.get("fingerprint", "")),
                   starts=str(doc.get("starts") or ""), knots_sha256=str(doc.get("knots_sha256") or ""),
                   **fields)


def parse_failure_sets(spec: str, params: VehicleParams | None = None) -> list[tuple[int, ...]]:
    """Failure sets from ``"none;singles;pairs;2,3"`` (';'-separated, order kept, duplicates dropped).

    ``none`` is the fully actuated vehicle, ``singles`` all eight single failures, ``pairs`` all 28
    pairs, ``all-tables`` the rows of the paper's Tables III/IV (:data:`TABLE_SETS`), anything else
    one explicit set.
    """
    keywords: dict[str, list[tuple[int, ...]]] = {
        "none": [()],
        "singles": [(i,) for i in range(1, N_THRUSTERS + 1)],
        "pairs": list(itertools.combinations(range(1, N_THRUSTERS + 1), 2)),
        "all-tables": list(TABLE_SETS),
    }
    try:
        given = parse_thruster_sets(spec, "--failed-sets", keywords)
    except ValueError as exc:
        raise SweepError(str(exc)) from None
    sets = list(dict.fromkeys(given))  # order kept, duplicates dropped
    if not sets:
        raise SweepError("--failed-sets: no failure set given")
    return sets


def build_cells(
    failure_sets: Sequence[tuple[int, ...]], criteria: Sequence[str], c_ts: Sequence[float]
) -> list[Cell]:
    """All cells: min-time criteria once per failure set, consumption criteria once per cT."""
    for c in criteria:
        if c not in SWEEP_CRITERIA:
            raise SweepError(f"--criteria: '{c}' is not one of {', '.join(SWEEP_CRITERIA)}")
    if any(c.endswith("consumption") for c in criteria) and not c_ts:
        raise SweepError("--ct: consumption criteria need at least one cT value")
    for ct in c_ts:
        if not (math.isfinite(ct) and ct >= 1.0):
            raise SweepError(f"--ct: cT must be a finite number >= 1, got {ct:g}")
    cells: list[Cell] = []
    for failed in failure_sets:
        for crit in criteria:
            if crit.endswith("consumption"):
                cells.extend(Cell(tuple(failed), crit, float(ct)) for ct in c_ts)
            else:
                cells.append(Cell(tuple(failed), crit, None))
    return cells


# --- one cell (runs in a worker process) ----------------------------------------------------------


def run_cell(cell: Cell, config: SweepConfig) -> CellResult:
    """Solve one cell; never raises (any exception becomes an ``error`` result)."""
    fp = config.fingerprint
    try:
        from odin_fc.model.params import load_params

        params = load_params(config.params_path)
        planner = importlib.import_module(config.planner)
        request = planner.PlanRequest(
            criterion=cell.criterion, x0=np.array(config.x0), xT=np.array(config.xT),
            failed=cell.failed, c_t=cell.c_t, n_intervals=config.grid, p=config.p,
            junction=config.junction,
        )
        started = time.monotonic()
        cpu0 = _cpu_seconds()
        try:
            result = planner.solve(request, params=params, progress=None)
        except planner.PlanningError as exc:
            # no converged start is a failed search, not a proof of infeasibility
            no_plan = getattr(planner, "NoConvergenceError", None)
            status = FAILED if no_plan is not None and isinstance(exc, no_plan) else INFEASIBLE
            return CellResult(cell, status, message=str(exc), solve_time=time.monotonic() - started,
                              cpu_time=_cpu_seconds() - cpu0, fingerprint=fp)
        if not result.success:
            # A failed solve's numbers are meaningless: keep only how it failed.
            return CellResult(cell, FAILED, iterations=int(result.iterations),
                              solve_time=float(result.solve_time), cpu_time=_cpu_seconds() - cpu0,
                              solver_status=str(result.status),
                              message="solver did not converge", fingerprint=fp)
        duration, consumption = finite_or_none(result.duration), finite_or_none(result.consumption)
        if duration is None or consumption is None:
            return CellResult(cell, FAILED, solver_status=str(result.status),
                              message="solver reported success with non-finite values", fingerprint=fp)
        return CellResult(cell, OK, duration=duration, consumption=consumption,
                          final_state_error=finite_or_none(result.final_state_error),
                          iterations=int(result.iterations), solve_time=float(result.solve_time),
                          cpu_time=_cpu_seconds() - cpu0,
                          solver_status=str(result.status), fingerprint=fp, starts=_starts(result),
                          knots_sha256=_knots_of(result))
    except Exception as exc:  # a worker must report, not die: the sweep goes on
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return CellResult(cell, ERROR, message=tb, fingerprint=fp)


def _cpu_seconds() -> float:
    """CPU seconds of this process and its reaped children (the planner's forked multi-start workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _starts(result: Any) -> str:
    """"agreeing/converged/starts" of the multi-start that chose the plan (the last one reported)."""
    summaries = [s for s in getattr(result, "stages", []) if s.get("stage") == "multistart"]
    if not summaries:
        return ""
    last = summaries[-1]
    return f"{last['agreeing']}/{last['converged']}/{last['starts']}"


def _knots_of(result: Any) -> str:
    """:func:`knots_hash` of a result, or "" for a planner that returns no knots."""
    times, thrusts = getattr(result, "knot_times", None), getattr(result, "knot_thrusts", None)
    return "" if times is None or thrusts is None else knots_hash(times, thrusts)


def knots_hash(knot_times: Any, knot_thrusts: Any) -> str:
    """SHA-256 (hex, 16 digits) of a plan's knots as float64 bytes: equal only if bit-identical."""
    h = hashlib.sha256(np.ascontiguousarray(knot_times, dtype=float).tobytes())
    h.update(np.ascontiguousarray(knot_thrusts, dtype=float).tobytes())
    return h.hexdigest()[:16]


# --- the journal (resumption) -------------------------------------------------------------------


class Journal:
    """Append-only JSON-lines record of finished cells in ``<out_dir>/cells.jsonl``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.skipped: list[SkippedLine] = []  # unreadable lines of the last load

    def load(self, fingerprint: str) -> dict[str, CellResult]:
        """Finished cells with these settings (last line per key wins); malformed lines are skipped
        and listed in :attr:`skipped` (a crash can cut the last line short)."""
        done: dict[str, CellResult] = {}
        self.skipped = []
        if not self.path.exists():
            return done
        records, self.skipped = read_records(self.path, CellResult.from_json)
        for _, res in records:
            if res.fingerprint == fingerprint and res.status in FINAL_STATUSES:
                done[res.cell.key] = res
        return done

    def append(self, result: CellResult) -> None:
        """Write one line and fsync it: after this returns, a crash cannot lose the cell."""
        append_record(self.path, result.to_json(), separators=(",", ":"))


# --- running ------------------------------------------------------------------------------------


@dataclass
class SweepOutcome:
    """All cell results of a run (resumed and new), in cell order, plus what was done this time."""

    results: list[CellResult]
    resumed: int = 0
    computed: int = 0
    lost: list[str] = field(default_factory=list)  # cells whose worker died (retried on rerun)


def run_sweep(
    cells: Sequence[Cell],
    config: SweepConfig,
    executor: Executor,
    journal: Journal | None = None,
    on_result: Callable[[CellResult], None] | None = None,
    retry_failed: bool = False,
) -> SweepOutcome:
    """Run the cells not yet in the journal on ``executor``; journal each as it completes.

    ``executor`` is anything with ``submit`` returning :class:`concurrent.futures.Future`: a
    ``ProcessPoolExecutor`` or a Dask ``Client(...).get_executor()``.
    """
    fp = config.fingerprint
    done = journal.load(fp) if journal is not None else {}
    if retry_failed:
        done = {k: v for k, v in done.items() if v.status != FAILED}
    by_key: dict[str, CellResult] = {c.key: done[c.key] for c in cells if c.key in done}
    outcome = SweepOutcome(results=[], resumed=len(by_key))
    todo = [c for c in cells if c.key not in by_key]
    futures: dict[Future[CellResult], Cell] = {executor.submit(run_cell, c, config): c for c in todo}
    try:
        for fut in as_completed(futures):
            cell = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # the worker process died (BrokenProcessPool, KilledWorker, ...)
                res = CellResult(cell, ERROR, message=f"worker lost: {type(exc).__name__}: {exc}",
                                 fingerprint=fp)
                outcome.lost.append(cell.key)
            if journal is not None and res.status in FINAL_STATUSES:
                journal.append(res)
            by_key[cell.key] = res
            outcome.computed += 1
            if on_result is not None:
                on_result(res)
    finally:
        for fut in futures:
            fut.cancel()  # on Ctrl-C: do not leave queued cells running behind our back
    outcome.results = [by_key[c.key] for c in cells if c.key in by_key]
    return outcome


@contextmanager
def open_executor(
    scheduler: str | None = None, workers: int | None = None, connect_timeout: float = 10.0
) -> Iterator[Executor]:
    """A local process pool (``scheduler=None``) or an executor on the Dask cluster at ``scheduler``."""
    if scheduler is None:
        # spawn, not fork: the parent has threads (rich's refresh, CasADi) that fork would copy badly.
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            yield pool
        return
    from distributed import Client  # optional at runtime: only the cluster path needs it

    with Client(scheduler, timeout=f"{connect_timeout}s") as client:
        # pure=False: each cell is a fresh task, never deduplicated by Dask's argument hashing.
        executor = client.get_executor(pure=False)
        try:
            yield executor
        finally:
            executor.shutdown(wait=False)


# --- outputs ------------------------------------------------------------------------------------


CSV_FIELDS = ("failed", "criterion", "c_t", "status", "duration", "consumption", "final_state_error",
              "iterations", "solve_time", "solver_status", "message")


def _csv_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def results_csv(results: Iterable[CellResult]) -> str:
    """Long-format CSV: one row per cell; failed cells have empty number columns."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_FIELDS)
    for r in results:
        doc = r.to_json()
        doc["failed"] = " ".join(map(str, r.cell.failed)) or "none"
        writer.writerow([_csv_value(doc[k]) for k in CSV_FIELDS])
    return buf.getvalue()


def _columns(results: Sequence[CellResult]) -> list[tuple[str, float | None]]:
    cols: list[tuple[str, float | None]] = []
    for r in results:
        col = (r.cell.criterion, r.cell.c_t)
        if col not in cols:
            cols.append(col)
    return cols


def column_label(criterion: str, c_t: float | None) -> str:
    """Header of a table column, e.g. ``Tmin [s]``, ``C2 [A·s]``, ``STPP C2 [A·s]``."""
    prefix = "STPP " if criterion.startswith("stpp") else ""
    if criterion.endswith("min-time"):
        return f"{prefix}Tmin [s]"
    return f"{prefix}C{c_t:g} [A·s]"


def cell_text(r: CellResult | None) -> str:
    """What a table cell shows: the number for ``ok`` cells, the status word otherwise."""
    if r is None:
        return "…"
    if r.status != OK:
        return r.status
    value = r.duration if r.cell.criterion.endswith("min-time") else r.consumption
    return "?" if value is None else f"{value:.4f}"


def wide_table(results: Sequence[CellResult]) -> tuple[list[str], list[list[str]]]:
    """Rows = failure sets, columns = criteria × cT (the paper's Table III/IV layout)."""
    cols = _columns(results)
    lookup = {(r.cell.failed, r.cell.criterion, r.cell.c_t): r for r in results}
    sets: list[tuple[int, ...]] = []
    for r in results:
        if r.cell.failed not in sets:
            sets.append(r.cell.failed)
    header = ["failed", *(column_label(c, ct) for c, ct in cols)]
    rows = [[",".join(map(str, s)) or "none", *(cell_text(lookup.get((s, c, ct))) for c, ct in cols)]
            for s in sets]
    return header, rows


def rich_table(results: Sequence[CellResult], title: str = "Sweep") -> Table:
    """The wide table for the terminal; non-numbers in red."""
    header, rows = wide_table(results)
    table = Table(title=title, header_style="bold")
    for i, h in enumerate(header):
        table.add_column(h, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(row[0], *(v if _is_number(v) else f"[red]{v}[/]" for v in row[1:]))
    return table


def markdown_table(results: Sequence[CellResult]) -> str:
    """One row per cell: ours beside the paper's value (where odin-model.md gives one), starts, wall."""
    lines = ["| failed | criterion | ours | paper | ours − paper | starts agreeing/converged/run | "
             "final error | wall [s] | CPU [s] | knots sha256 |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        paper = PAPER_VALUES.get((r.cell.failed, r.cell.criterion, r.cell.c_t))
        ours = cell_text(r)
        value = finite_or_none(ours) if _is_number(ours) else None
        diff = f"{100 * (value - paper) / paper:+.2f} %" if value is not None and paper else ""
        crit = r.cell.criterion + ("" if r.cell.c_t is None else f" cT {r.cell.c_t:g}")
        err = "" if r.final_state_error is None else f"{r.final_state_error:.1e}"
        wall = "" if r.solve_time is None else f"{r.solve_time:.1f}"
        cpu = "" if r.cpu_time is None else f"{r.cpu_time:.1f}"
        relaxed = re.search(r"relaxed target: ‖χ\(T\) − χT‖ ≤ ([0-9.e-]+)", r.solver_status)
        if relaxed and r.status == OK:
            ours += f" (target relaxed to ≤ {relaxed.group(1)})"
        lines.append(f"| {','.join(map(str, r.cell.failed)) or 'none'} | {crit} | {ours} | "
                     f"{'' if paper is None else f'{paper:.4f}'} | {diff} | {r.starts} | {err} | {wall} | "
                     f"{cpu} | {r.knots_sha256} |")
    return "\n".join(lines) + "\n"


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def write_outputs(results: Sequence[CellResult], config: SweepConfig, out_dir: Path) -> tuple[Path, Path]:
    """Write ``sweep.csv`` (one row per cell), ``sweep.md`` (:func:`markdown_table`) and
    ``sweep.json`` (settings, cells, wide table)."""
    csv_path, json_path = out_dir / "sweep.csv", out_dir / "sweep.json"
    atomic_write_text(csv_path, results_csv(results))
    atomic_write_text(out_dir / "sweep.md", markdown_table(results))
    header, rows = wide_table(results)
    doc = {
        "format": SWEEP_FORMAT,
        "version": SWEEP_VERSION,
        "config": {**asdict(config), "fingerprint": config.fingerprint},
        "cells": [r.to_json() for r in results],
        "table": {"header": header, "rows": rows},
    }
    atomic_write_text(json_path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return csv_path, json_path


def default_config(params: VehicleParams | None = None, **kwargs: Any) -> SweepConfig:
    """A :class:`SweepConfig` stamped with the parameter hash."""
    params = params or default_params()
    return SweepConfig(params_sha256=params.sha256, **kwargs)
