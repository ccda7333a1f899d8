"""``odin-gs sweep``: Tmin and consumption over many failure sets and cT values (Tables III/IV).

    odin-gs sweep --failed-sets "none;singles" --criteria min-time,min-consumption --ct 1.5,2,2.5 \\
                  --grid 1000 --out-dir sweeps/table3 [--workers 2 | --scheduler tcp://host:8786]

Runs on a local process pool, or on a Dask cluster with ``--scheduler``; writes
``<out-dir>/cells.jsonl`` (journal, one line per finished cell), ``sweep.csv`` and ``sweep.json``,
and prints the table. Rerunning the same command resumes: journalled cells are not solved again.
Exit codes: 0 every cell finished (infeasible or failed solves are results, shown as such),
1 some cells errored (a crash or a lost worker; rerun to retry them), 2 bad input.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ground_station.jsonl import describe_skipped
from ground_station.planner_io import parse_numbers, target_state
from ground_station.sweep import (
    DEFAULT_PLANNER,
    ERROR,
    JOURNAL_NAME,
    OK,
    SWEEP_CRITERIA,
    CellResult,
    Journal,
    SweepError,
    SweepOutcome,
    build_cells,
    cell_text,
    default_config,
    open_executor,
    parse_failure_sets,
    rich_table,
    run_sweep,
    write_outputs,
)
from odin_fc.model.params import N_STATES, ParameterError, default_params, load_params

EXIT_OK, EXIT_CELL_ERRORS, EXIT_BAD_INPUT = 0, 1, 2


def register(subparsers: Any) -> None:
    """Add ``sweep`` to the ``odin-gs`` parser."""
    p = subparsers.add_parser(
        "sweep",
        help="Tmin and consumption over failure sets and cT values (the paper's Tables III/IV)",
        description="Solve many (failure set, criterion, cT) cells in parallel; resumable.",
    )
    p.add_argument("--failed-sets", default="none;singles", metavar="SPEC",
                   help="';'-separated: none, singles, pairs, or sets like 2,3 (default 'none;singles')")
    p.add_argument("--criteria", default="min-time,min-consumption", metavar="LIST",
                   help=f"comma-separated, of {', '.join(SWEEP_CRITERIA)} (default min-time,min-consumption)")
    p.add_argument("--ct", default="1.5,2,2.5", metavar="LIST",
                   help="cT values for the consumption criteria (default 1.5,2,2.5)")
    p.add_argument("--target", default=None, metavar="X,Y,Z",
                   help="target position (default 5,4,1; --target=-2,1,0 for a negative first value)")
    p.add_argument("--target-state", nargs="+", default=None, metavar="V",
                   help=f"full χT ({N_STATES} numbers)")
    p.add_argument("--initial-state", nargs="+", default=None, metavar="V",
                   help=f"χ0 ({N_STATES} numbers, default 0)")
    p.add_argument("--grid", type=int, default=1000, metavar="N", help="grid intervals N (default 1000)")
    p.add_argument("--p", type=int, default=2, metavar="P", help="STPP switching times (default 2)")
    p.add_argument("--junction", type=float, default=None, metavar="S", help="STPP junction seconds")
    p.add_argument("--out-dir", type=Path, default=Path("sweep"), metavar="DIR",
                   help="journal and results folder (default ./sweep); reuse it to resume")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: CPU count)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (e.g. tcp://10.0.0.5:8786): run on that cluster instead")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the Dask scheduler (default 10)")
    p.add_argument("--retry-failed", action="store_true", help="solve again the cells whose solver failed")
    p.add_argument("--params", type=Path, default=None,
                   help="vehicle parameter file (default: the vehicle's own)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--planner", default=DEFAULT_PLANNER, metavar="MODULE",
                   help="module with the planner API (PlanRequest, PlanningError, solve); "
                        f"default {DEFAULT_PLANNER}")
    p.set_defaults(func=run)


def _config(args: argparse.Namespace) -> Any:
    params = default_params() if args.params is None else load_params(args.params)
    if args.grid < 10:
        raise SweepError(f"--grid: must be at least 10, got {args.grid}")
    if args.p < 0:
        raise SweepError(f"--p: must be >= 0, got {args.p}")
    if args.junction is not None and not (np.isfinite(args.junction) and args.junction > 0):
        raise SweepError(f"--junction: must be a positive number of seconds, got {args.junction}")
    if args.workers is not None and args.workers < 1:
        raise SweepError(f"--workers: must be at least 1, got {args.workers}")
    if args.target is not None and args.target_state is not None:
        raise SweepError("--target and --target-state: give one of them")
    try:
        position = parse_numbers(args.target, "--target", 3) if args.target is not None else None
        full = parse_numbers(" ".join(args.target_state), "--target-state", N_STATES) \
            if args.target_state is not None else None
        x0 = parse_numbers(" ".join(args.initial_state), "--initial-state", N_STATES) \
            if args.initial_state is not None else np.zeros(N_STATES)
    except ValueError as exc:
        raise SweepError(str(exc)) from exc
    xT = target_state(position if position is not None or full is not None else (5.0, 4.0, 1.0), full)
    return default_config(
        params,
        x0=tuple(float(v) for v in x0),
        xT=tuple(float(v) for v in xT),
        grid=args.grid,
        p=args.p,
        junction=args.junction,
        params_path=None if args.params is None else str(args.params.resolve()),
        planner=args.planner,
    ), params


def run(args: argparse.Namespace) -> int:
    """Run (or resume) a sweep; returns the exit code."""
    out, err = Console(), Console(stderr=True, soft_wrap=True)
    try:
        config, params = _config(args)
        sets = parse_failure_sets(args.failed_sets, params)
        criteria = [c.strip() for c in args.criteria.split(",") if c.strip()]
        c_ts = [float(v) for v in parse_numbers(args.ct, "--ct")] if args.ct.strip() else []
        cells = build_cells(sets, criteria, c_ts)
    except (SweepError, ValueError, ParameterError) as exc:
        err.print(f"[bold red]error:[/] {exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:
        err.print(f"[bold red]error:[/] --params: cannot read {args.params} ({exc.strerror})")
        return EXIT_BAD_INPUT
    journal = Journal(args.out_dir / JOURNAL_NAME)
    local = f"{args.workers or os.cpu_count()} local workers"
    where = f"Dask cluster {args.scheduler}" if args.scheduler else local
    err.print(f"sweep: {len(cells)} cells on {where}; journal {journal.path}")
    outcome: SweepOutcome
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=err, disable=args.quiet, transient=False) as bar:
        task = bar.add_task("cells", total=len(cells))
        done = set(journal.load(config.fingerprint)) & {c.key for c in cells}
        if journal.skipped:
            err.print(f"[yellow]sweep: {journal.path}: "
                      f"{describe_skipped(journal.skipped, 'those cells are solved again')}[/]")
        bar.update(task, completed=0 if args.retry_failed else len(done))

        def report(res: CellResult) -> None:
            bar.advance(task)
            style = "green" if res.status == OK else "red"
            bar.console.print(f"  {res.cell.key}: [{style}]{cell_text(res)}[/]"
                              + (f"  ({res.message})" if res.message and res.status != OK else ""),
                              highlight=False)

        try:
            with open_executor(args.scheduler, args.workers, args.connect_timeout) as executor:
                outcome = run_sweep(cells, config, executor, journal, on_result=report,
                                    retry_failed=args.retry_failed)
        except OSError as exc:
            err.print(f"[bold red]error:[/] cannot reach the Dask scheduler {args.scheduler}: {exc}")
            return EXIT_BAD_INPUT
    results = outcome.results
    csv_path, json_path = write_outputs(results, config, args.out_dir)
    out.print(rich_table(results, title=f"Sweep (grid N = {config.grid})"))
    errors = [r for r in results if r.status == ERROR]
    out.print(f"{outcome.resumed} cells from the journal, {outcome.computed} solved now; "
              f"results in {csv_path} and {json_path}")
    if errors:
        err.print(f"[bold red]{len(errors)} cells errored[/] (rerun the same command to retry them)")
        return EXIT_CELL_ERRORS
    return EXIT_OK
