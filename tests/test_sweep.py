"""Sweeps: cells, the executor-agnostic runner (process pool and Dask on loopback), the journal
(resumption after a crash), and outputs that never show a number for a failed solve.

This module doubles as a fake planner (``PlanRequest``, ``PlanningError``, ``solve`` below) that the
sweep loads by module name in its worker processes, so these tests exercise the sweep machinery in
seconds. The real planner is exercised by the slow test at the end.
"""

from __future__ import annotations

import csv
import io
import json
import os
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from ground_station.cli import main
from ground_station.sweep import (
    ERROR,
    FAILED,
    INFEASIBLE,
    OK,
    PAPER_VALUES,
    TABLE_SETS,
    Cell,
    CellResult,
    Journal,
    SweepError,
    build_cells,
    default_config,
    markdown_table,
    parse_failure_sets,
    results_csv,
    run_cell,
    run_sweep,
    wide_table,
    write_outputs,
)
from odin_fc.model import default_params

P = default_params()
FAKE = __name__  # this module, as the sweep's planner

# --- the fake planner -----------------------------------------------------------------------------


class PlanningError(Exception):
    pass


class NoConvergenceError(PlanningError):
    pass


@dataclass(frozen=True)
class PlanRequest:
    criterion: str
    x0: np.ndarray
    xT: np.ndarray  # noqa: N815 (the planner API's name)
    failed: tuple[int, ...] = ()
    c_t: float | None = None
    n_intervals: int = 1000
    p: int = 2
    junction: float | None = None


def fake_tmin(failed: tuple[int, ...]) -> float:
    return 17.3 + 0.6 * len(failed) + 0.01 * sum(failed)


def solve(request: PlanRequest, params: Any = None, progress: Any = None) -> SimpleNamespace:
    """Deterministic stand-in: T and C depend on the cell; some cells fail in chosen ways."""
    calls = os.environ.get("FAKE_PLANNER_CALLS")
    if calls:
        with open(calls, "a", encoding="utf-8") as fh:
            fh.write(f"{request.failed}|{request.criterion}|{request.c_t}\n")
    if os.environ.get("FAKE_PLANNER_DIE_ON") == ",".join(map(str, request.failed)):
        os._exit(17)  # the worker process dies: the sweep must lose nothing already finished
    if request.failed == (2,) and request.c_t == 2.5:
        raise RuntimeError("boom")  # a bug in the planner
    if request.failed == (4,):
        raise NoConvergenceError("none of the 8 coarse starts converged")  # a failed search
    if request.failed == (1, 3):
        raise PlanningError("target unreachable: a certificate says so")  # the planner decides, not the sweep
    if request.failed == (1,) and request.criterion == "min-consumption" and request.c_t == 2.0:
        return SimpleNamespace(success=False, status="Maximum_Iterations_Exceeded", iterations=3000,
                               solve_time=9.0, duration=34.6, consumption=1.0, final_state_error=3.0)
    tmin = fake_tmin(request.failed)
    if request.criterion.endswith("min-time"):
        duration, consumption = tmin, 550.0
    else:
        assert request.c_t is not None
        duration = request.c_t * params.tmin_reference
        if duration < tmin:
            raise PlanningError(f"T = {duration:.3f} s is shorter than Tmin = {tmin:.3f} s")
        consumption = 320.0 / request.c_t + 10.0 * len(request.failed) + request.n_intervals / 1000.0
    return SimpleNamespace(success=True, status="Solve_Succeeded", iterations=42, solve_time=0.01,
                           duration=duration, consumption=consumption, final_state_error=1e-7)


def worker_can_import_this_module(monkeypatch: pytest.MonkeyPatch) -> None:
    """Spawned Dask workers get a fresh interpreter: let them import this module by name."""
    here = str(Path(__file__).parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))


def config(**kw: Any) -> Any:
    return default_config(P, grid=kw.pop("grid", 60), planner=FAKE, **kw)


# --- cells ------------------------------------------------------------------------------------


def test_failure_set_spec():
    sets = parse_failure_sets("none;singles;2,3;3,2")
    assert sets[0] == () and sets[1:9] == [(i,) for i in range(1, 9)] and sets[9] == (2, 3)
    assert len(sets) == 10  # duplicates dropped
    assert len(parse_failure_sets("pairs")) == 28
    with pytest.raises(SweepError, match="--failed-sets"):
        parse_failure_sets("2,9")
    with pytest.raises(SweepError, match=r"--failed-sets: 'twos' is not a thruster number \(or one of: none"):
        parse_failure_sets("twos")


def test_build_cells_and_errors():
    cells = build_cells([(), (3,)], ["min-time", "min-consumption"], [1.5, 2.0])
    assert [c.key for c in cells] == [
        "failed=none|min-time|ct=-", "failed=none|min-consumption|ct=1.5", "failed=none|min-consumption|ct=2",
        "failed=3|min-time|ct=-", "failed=3|min-consumption|ct=1.5", "failed=3|min-consumption|ct=2",
    ]
    with pytest.raises(SweepError, match="--criteria"):
        build_cells([()], ["fastest"], [2.0])
    with pytest.raises(SweepError, match="--ct"):
        build_cells([()], ["min-consumption"], [0.9])
    with pytest.raises(SweepError, match="--ct"):
        build_cells([()], ["min-consumption"], [])


def test_fingerprint_changes_with_the_settings():
    assert config().fingerprint == config().fingerprint
    assert config().fingerprint != config(grid=61).fingerprint
    assert config().fingerprint != config(p=3).fingerprint


def test_run_cell_statuses():
    cfg = config()
    ok = run_cell(Cell((3,), "min-time"), cfg)
    assert ok.status == OK and ok.duration == pytest.approx(fake_tmin((3,)))
    infeasible = run_cell(Cell((3,), "min-consumption", 1.0), cfg)  # T = 17.31 s < Tmin = 17.93 s
    assert infeasible.status == INFEASIBLE and infeasible.consumption is None
    assert "shorter" in infeasible.message
    failed = run_cell(Cell((1,), "min-consumption", 2.0), cfg)
    assert failed.status == FAILED and failed.consumption is None and failed.duration is None
    assert failed.solver_status == "Maximum_Iterations_Exceeded"
    error = run_cell(Cell((2,), "min-consumption", 2.5), cfg)
    assert error.status == ERROR and "boom" in error.message and error.consumption is None
    no_plan = run_cell(Cell((4,), "min-time"), cfg)  # no converged start: failed, not infeasible
    assert no_plan.status == FAILED and "none of" in no_plan.message
    refused = run_cell(Cell((1, 3), "min-time"), cfg)  # the planner refuses it (the sweep asks it)
    assert refused.status == INFEASIBLE and "unreachable" in refused.message


# --- running, on each kind of executor ---------------------------------------------------------------


CELLS = build_cells([(), (1,), (2,), (3,), (1, 3)], ["min-time", "min-consumption"], [1.0, 2.0, 2.5])


def check_outcome(results: list[CellResult]) -> None:
    by_key = {r.cell.key: r for r in results}
    assert len(by_key) == len(CELLS)
    assert by_key["failed=none|min-consumption|ct=1"].status == OK  # 17.3083 >= fake Tmin 17.3
    assert by_key["failed=3|min-consumption|ct=1"].status == INFEASIBLE
    assert by_key["failed=1|min-consumption|ct=2"].status == FAILED
    assert by_key["failed=2|min-consumption|ct=2.5"].status == ERROR
    assert by_key["failed=1,3|min-time|ct=-"].status == INFEASIBLE
    assert by_key["failed=3|min-consumption|ct=2"].consumption == pytest.approx(160.0 + 10.0 + 0.06)


def test_run_sweep_on_threads_journals_every_final_cell(tmp_path):
    journal = Journal(tmp_path / "cells.jsonl")
    seen: list[str] = []
    with ThreadPoolExecutor(2) as ex:
        outcome = run_sweep(CELLS, config(), ex, journal, on_result=lambda r: seen.append(r.cell.key))
    check_outcome(outcome.results)
    assert sorted(seen) == sorted(c.key for c in CELLS)
    lines = journal.path.read_text().splitlines()
    assert len(lines) == len(CELLS) - 1  # everything but the "error" cell, which a rerun retries
    assert [r.cell.key for r in outcome.results] == [c.key for c in CELLS]  # cell order, not finish order


def test_run_sweep_on_a_process_pool(tmp_path):
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as ex:
        outcome = run_sweep(CELLS, config(), ex, Journal(tmp_path / "cells.jsonl"))
    check_outcome(outcome.results)


def test_run_sweep_on_dask_local_cluster_threads(tmp_path):
    distributed = pytest.importorskip("distributed")
    # processes=False defaults to the inproc:// protocol, which rejects host=: ask for TCP on loopback.
    cluster = distributed.LocalCluster(host="127.0.0.1", protocol="tcp://", n_workers=2, processes=False,
                                       dashboard_address=None)
    with cluster as cl, distributed.Client(cl) as client:
        outcome = run_sweep(CELLS, config(), client.get_executor(pure=False), Journal(tmp_path / "j.jsonl"))
    check_outcome(outcome.results)


def test_cli_sweep_on_dask_worker_processes(tmp_path, monkeypatch, capsys):
    """The CLI's --scheduler path, with the cells computed in a separate Dask worker process."""
    distributed = pytest.importorskip("distributed")
    worker_can_import_this_module(monkeypatch)
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("FAKE_PLANNER_CALLS", str(calls))
    with distributed.LocalCluster(host="127.0.0.1", n_workers=1, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        rc = main(["sweep", "--planner", FAKE, "--failed-sets", "none;3", "--ct", "1,2", "--grid", "60",
                   "--out-dir", str(tmp_path / "out"), "--scheduler", cluster.scheduler_address, "--quiet"])
    assert rc == 0
    assert len(calls.read_text().splitlines()) == 6  # solved in the worker (which inherited the env)
    doc = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert doc["table"]["header"] == ["failed", "Tmin [s]", "C1 [A·s]", "C2 [A·s]"]
    assert doc["table"]["rows"][1] == ["3", f"{fake_tmin((3,)):.4f}", "infeasible", f"{170.06:.4f}"]
    assert "infeasible" in capsys.readouterr().out


def test_cli_bad_scheduler_address_is_bad_input(tmp_path, capsys):
    rc = main(["sweep", "--planner", FAKE, "--failed-sets", "none", "--criteria", "min-time", "--quiet",
               "--out-dir", str(tmp_path), "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"])
    assert rc == 2
    assert "Dask scheduler" in capsys.readouterr().err


# --- resumption ------------------------------------------------------------------------------------


def test_crash_loses_nothing_and_rerun_skips_done_cells(tmp_path, monkeypatch):
    worker_can_import_this_module(monkeypatch)
    calls = tmp_path / "calls.txt"
    monkeypatch.setenv("FAKE_PLANNER_CALLS", str(calls))
    out = tmp_path / "out"
    args = ["sweep", "--planner", FAKE, "--failed-sets", "none;3;5", "--ct", "2", "--grid", "60",
            "--workers", "1", "--out-dir", str(out), "--quiet"]
    # The worker dies on the first cell of set 5 (the fake planner's set 4 is a failed search).
    monkeypatch.setenv("FAKE_PLANNER_DIE_ON", "5")
    assert main(args) == 1  # lost cells are errors: rerun to retry
    journalled = Journal(out / "cells.jsonl").load(config(grid=60).fingerprint)
    assert set(journalled) == {"failed=none|min-time|ct=-", "failed=none|min-consumption|ct=2",
                               "failed=3|min-time|ct=-", "failed=3|min-consumption|ct=2"}
    before = len(calls.read_text().splitlines())
    monkeypatch.delenv("FAKE_PLANNER_DIE_ON")
    assert main(args) == 0
    solved_again = calls.read_text().splitlines()[before:]
    assert sorted(solved_again) == ["(5,)|min-consumption|2.0", "(5,)|min-time|None"]
    rows = list(csv.DictReader(io.StringIO((out / "sweep.csv").read_text())))
    assert len(rows) == 6 and all(r["status"] == "ok" for r in rows)


def test_journal_survives_a_torn_last_line_and_ignores_other_settings(tmp_path):
    journal = Journal(tmp_path / "cells.jsonl")
    cfg = config()
    a = run_cell(Cell((), "min-time"), cfg)
    journal.append(a)
    with journal.path.open("a") as fh:
        fh.write('{"key": "failed=3|min-ti')  # the process died mid-write
    b = run_cell(Cell((3,), "min-time"), cfg)
    journal.append(b)
    other = run_cell(Cell((5,), "min-time"), config(grid=80))
    journal.append(other)
    done = journal.load(cfg.fingerprint)
    assert set(done) == {a.cell.key, b.cell.key}
    assert done[b.cell.key].duration == b.duration


def test_retry_failed_solves_failed_cells_again(tmp_path):
    journal = Journal(tmp_path / "cells.jsonl")
    cells = [Cell((1,), "min-consumption", 2.0), Cell((), "min-time")]
    with ThreadPoolExecutor(1) as ex:
        first = run_sweep(cells, config(), ex, journal)
        again = run_sweep(cells, config(), ex, journal)
        retried = run_sweep(cells, config(), ex, journal, retry_failed=True)
    assert first.computed == 2 and again.computed == 0 and again.resumed == 2
    assert retried.computed == 1 and retried.resumed == 1


# --- outputs -----------------------------------------------------------------------------------------


def test_outputs_never_show_a_number_for_a_failed_cell(tmp_path):
    with ThreadPoolExecutor(2) as ex:
        results = run_sweep(CELLS, config(), ex).results
    csv_path, json_path = write_outputs(results, config(), tmp_path)
    rows = list(csv.DictReader(io.StringIO(csv_path.read_text())))
    for row in rows:
        if row["status"] != OK:
            assert row["duration"] == "" and row["consumption"] == "", row
        else:
            assert float(row["duration"]) > 0 and float(row["consumption"]) > 0
    header, table = wide_table(results)
    assert header == ["failed", "Tmin [s]", "C1 [A·s]", "C2 [A·s]", "C2.5 [A·s]"]
    row1 = dict(zip(header, table[1], strict=True))
    assert row1["failed"] == "1" and row1["C2 [A·s]"] == "failed"
    assert dict(zip(header, table[2], strict=True))["C2.5 [A·s]"] == "error"
    assert table[4][1:] == ["infeasible"] * 4
    doc = json.loads(json_path.read_text())
    assert doc["format"] == "odin-sweep" and len(doc["cells"]) == len(CELLS)
    assert doc["config"]["fingerprint"] == config().fingerprint
    assert results_csv([]).strip() == ",".join(
        ["failed", "criterion", "c_t", "status", "duration", "consumption", "final_state_error", "iterations",
         "solve_time", "solver_status", "message"])


def test_all_tables_sets_and_the_markdown_table_with_paper_values():
    sets = parse_failure_sets("all-tables")
    assert sets == list(TABLE_SETS) and sets[0] == () and (6, 7, 8) in sets and len(sets) == 16
    results = [CellResult(Cell((), "min-time"), OK, duration=17.43, consumption=560.0, solve_time=3.0,
                          starts="5/8/8"),
               CellResult(Cell((7,), "min-time"), FAILED, solver_status="Maximum_Iterations_Exceeded")]
    text = markdown_table(results)
    paper = PAPER_VALUES[((), "min-time", None)]
    assert f"| none | min-time | 17.4300 | {paper:.4f} | +0.70 % | 5/8/8 |" in text
    assert "| 7 | min-time | failed |  |  |" in text  # no paper value invented, no number for a failure


def test_cli_bad_input_exit_code_2(tmp_path, capsys):
    assert main(["sweep", "--planner", FAKE, "--ct", "0.5", "--out-dir", str(tmp_path), "--quiet"]) == 2
    assert "--ct" in capsys.readouterr().err
    assert main(["sweep", "--planner", FAKE, "--failed-sets", "9", "--out-dir", str(tmp_path)]) == 2
    assert main(["sweep", "--planner", FAKE, "--grid", "3", "--out-dir", str(tmp_path)]) == 2
    assert main(["sweep", "--planner", FAKE, "--target", "1,2", "--out-dir", str(tmp_path)]) == 2
    assert not (tmp_path / "cells.jsonl").exists()


# --- the real planner ----------------------------------------------------------------------------


@pytest.mark.slow
def test_real_planner_sweep_on_dask(tmp_path, monkeypatch, tmp_path_factory):
    """Real cells on a Dask LocalCluster: an STPP solve, and a failure set the planner refuses."""
    distributed = pytest.importorskip("distributed")
    monkeypatch.setenv("ODIN_PLANNER_CACHE", str(tmp_path_factory.getbasetemp() / "planner-cache"))
    cells = [*build_cells([()], ["stpp-min-consumption"], [2.0]), Cell(tuple(range(1, 9)), "min-time")]
    cfg = default_config(P, grid=100)  # the real planner, ground_station.planner
    cluster = distributed.LocalCluster(host="127.0.0.1", protocol="tcp://", n_workers=1, processes=False,
                                       dashboard_address=None)
    with cluster as cl, distributed.Client(cl) as client:
        outcome = run_sweep(cells, cfg, client.get_executor(pure=False), Journal(tmp_path / "cells.jsonl"))
    stpp, unc = outcome.results
    assert stpp.status == OK, stpp.message or stpp.solver_status
    # Fully actuated STPP_2 at cT = 2: 171.72 A·s re-computed, 173.88 in the paper (coarse grid: 5 %).
    assert stpp.consumption == pytest.approx(171.72, rel=0.05)
    assert stpp.duration == pytest.approx(2.0 * P.tmin_reference)
    assert unc.status == INFEASIBLE and unc.consumption is None and "no force or moment" in unc.message


def test_markdown_table_marks_a_relaxed_target_and_shows_cpu():
    status = "Solve_Succeeded (relaxed target: ‖χ(T) − χT‖ ≤ 0.005 instead of = χT, because ...)"
    relaxed = CellResult(Cell((1, 2, 6), "min-time"), OK, duration=22.25, consumption=419.6, solve_time=44.5,
                         cpu_time=38.4, solver_status=status, starts="1/9/9")
    exact = CellResult(Cell((3,), "min-time"), OK, duration=18.42, consumption=500.0, solve_time=9.0,
                       cpu_time=7.5, solver_status="Solve_Succeeded", starts="2/8/9")
    text = markdown_table([relaxed, exact])
    assert "| 1,2,6 | min-time | 22.2500 (target relaxed to ≤ 0.005) |" in text
    assert "| 44.5 | 38.4 |" in text
    assert "| 3 | min-time | 18.4200 |" in text and "relaxed" not in text.split("| 3 |")[1]
    assert CellResult.from_json(relaxed.to_json()).cpu_time == 38.4
