"""``odin-gs plan``: compute an optimal thrust plan and write it as a plan file; show a plan file.

    odin-gs plan min-time        [--target 5,4,1] [--failed 3] [--grid 1000] --out plans/x.json
    odin-gs plan min-consumption --ct 2 ...
    odin-gs plan stpp            --ct 2 --p 2 [--junction 1.2] [--min-time] ...
    odin-gs plan show FILE       [--knots] [--out-dir DIR] [--no-plot]

Exit codes: 0 success, 2 bad input (bad option value, unreadable or invalid plan file),
3 the solver failed or the request is infeasible (no plan file is written; with ``--keep-failed``
the result goes to ``<out>.failed.json`` with ``solver.success = false``), 1 anything else (I/O).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from ground_station.planner_io import (
    ResultNotUsableError,
    parse_numbers,
    parse_thrusters,
    plan_command,
    plan_from_result,
    recorded_note,
    target_state,
)
from ground_station.progress import SolveProgress, knots_table, plan_table, result_table
from odin_fc.model.params import N_STATES, ParameterError, VehicleParams, default_params, load_params
from odin_fc.plan import PlanError, load_plan, save_plan

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2
EXIT_SOLVER_FAILED = 3

#: Smallest grid worth solving: below this the RK2 transcription is too coarse to mean anything.
MIN_GRID = 10


# --- argument types (argparse turns a raised ArgumentTypeError into "argument --x: ...", exit 2) ---


def _positive_int(minimum: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from exc
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def _float_at_least(minimum: float, strict: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"'{text}' is not a number") from exc
        if not np.isfinite(value) or value < minimum or (strict and value == minimum):
            rel = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"must be a finite number {rel} {minimum:g}, got {text}")
        return value

    return parse


def _thrusters(text: str) -> tuple[int, ...]:
    try:
        return parse_thrusters(text, "failed thrusters")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _position(text: str) -> np.ndarray:
    try:
        return parse_numbers(text, "target position (x,y,z in metres)", 3)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


# --- registration -------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add ``plan`` and its sub-subcommands to the ``odin-gs`` parser."""
    parser = subparsers.add_parser(
        "plan",
        help="compute an optimal thrust plan, or show a plan file",
        description="Compute an optimal thrust plan (min-time, min-consumption, STPP) or show a plan file.",
    )
    sub = parser.add_subparsers(dest="plan_command", required=True, metavar="CRITERION|show")
    helps = {
        "min-time": "minimum time from x0 to xT (T free)",
        "min-consumption": "minimum consumption with T = cT · Tmin_reference",
        "stpp": "switching-time parameterisation (p switches, linear junctions): implementable thrusts",
    }
    for name, text in helps.items():
        p = sub.add_parser(name, help=text, description=text)
        _add_solve_options(p, name)
        p.set_defaults(func=run_solve, plan_kind=name)
    show = sub.add_parser("show", help="print a plan file and plot its thrusts and trajectory")
    show.add_argument("file", type=Path, help="plan file (JSON)")
    show.add_argument("--out-dir", type=Path, default=Path("."), help="where the PNG files go (default .)")
    show.add_argument("--no-plot", action="store_true", help="print only, write no PNG")
    show.add_argument("--knots", action="store_true", help="also print the knot table")
    show.add_argument("--params", type=Path, help="vehicle parameter file (default: the vehicle's own)")
    show.add_argument(
        "--ignore-params-hash",
        action="store_true",
        help="load a plan computed for other vehicle parameters (shows it; never for execution)",
    )
    show.set_defaults(func=run_show)


def _add_solve_options(p: argparse.ArgumentParser, kind: str) -> None:
    target = p.add_mutually_exclusive_group()
    target.add_argument(
        "--target", type=_position, default=None, metavar="X,Y,Z",
        help="target position in metres (earth frame, z down), at rest and level (default 5,4,1; "
             "write --target=-2,1,0 when the first value is negative)",
    )
    target.add_argument(
        "--target-state", nargs="+", default=None, metavar="V",
        help=f"the full target state χT: {N_STATES} numbers (x y z φ θ ψ u v w p q r)",
    )
    p.add_argument(
        "--initial-state", nargs="+", default=None, metavar="V",
        help=f"initial state χ0: {N_STATES} numbers (default all zero: at rest where playback starts)",
    )
    p.add_argument("--failed", type=_thrusters, default=(), metavar="I,J",
                   help="failed thrusters, numbers 1..8 (e.g. 2,3)")
    p.add_argument("--thrust-min", nargs=8, type=float, default=None, metavar="N",
                   help="per-thruster lower bounds of the delivered thrust (8 numbers, N), with "
                        "--thrust-max: a fault identification (dead 0 0, stuck at s: s s, weak g: "
                        "g x Table II); "
                        "default Table II with --failed at 0")
    p.add_argument("--thrust-max", nargs=8, type=float, default=None, metavar="N",
                   help="per-thruster upper bounds of the delivered thrust (8 numbers, N), with --thrust-min")
    p.add_argument("--grid", type=_positive_int(MIN_GRID), default=1000, metavar="N",
                   help="number of grid intervals N (default 1000; 60..150 for a quick look)")
    if kind in ("min-consumption", "stpp"):
        p.add_argument("--ct", type=_float_at_least(1.0), default=None, metavar="CT",
                       help="T = CT · Tmin_reference (fully actuated Tmin); required unless stpp --min-time")
    if kind == "stpp":
        p.add_argument("--p", type=_positive_int(0), default=2, metavar="P",
                       help="switching times (default 2)")
        p.add_argument("--junction", type=_float_at_least(0.0, strict=True), default=None, metavar="S",
                       help="junction length in seconds (default from the vehicle parameters, 1.2)")
        p.add_argument("--min-time", action="store_true", help="minimise T instead of consumption")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="plan file to write (default: a name from the criterion in the current folder)")
    p.add_argument("--keep-failed", action="store_true",
                   help="on solver failure, write the result to <out>.failed.json (solver.success=false)")
    p.add_argument("--params", type=Path, help="vehicle parameter file (default: the vehicle's own)")
    p.add_argument("--note", default="", help="free text stored in the plan")
    p.add_argument("--quiet", action="store_true", help="no live progress display")


# --- plan <criterion> ---------------------------------------------------------------------------


class BadInputError(ValueError):
    """An option combination or value the planner cannot take."""


def _state_arg(values: list[str] | None, name: str) -> np.ndarray | None:
    if values is None:
        return None
    try:
        return parse_numbers(" ".join(values), name, N_STATES)
    except ValueError as exc:
        raise BadInputError(str(exc)) from exc


def build_request(args: argparse.Namespace) -> Any:
    """The planner's ``PlanRequest`` from parsed options; raises :class:`BadInputError`."""
    from ground_station.planner import PlanRequest  # the planner is heavy (CasADi): import on use

    kind = args.plan_kind
    if kind == "min-time":
        criterion = "min-time"
    elif kind == "min-consumption":
        criterion = "min-consumption"
    else:
        criterion = "stpp-min-time" if args.min_time else "stpp-min-consumption"
    c_t = getattr(args, "ct", None)
    if criterion.endswith("consumption") and c_t is None:
        raise BadInputError(f"--ct: {kind} needs the time factor cT (T = cT · Tmin_reference), e.g. --ct 2")
    if criterion == "stpp-min-time" and c_t is not None:
        raise BadInputError("--ct: stpp --min-time leaves T free; drop --ct")
    x0 = _state_arg(args.initial_state, "--initial-state")
    full = _state_arg(args.target_state, "--target-state")
    position = args.target if args.target is not None else (None if full is not None else (5.0, 4.0, 1.0))
    xT = target_state(position, full)
    kwargs: dict[str, Any] = {
        "criterion": criterion,
        "x0": x0 if x0 is not None else np.zeros(N_STATES),
        "xT": xT,
        "failed": tuple(args.failed),
        "c_t": c_t,
        "n_intervals": args.grid,
    }
    if kind == "stpp":
        kwargs["p"] = args.p
        kwargs["junction"] = args.junction
    t_min, t_max = getattr(args, "thrust_min", None), getattr(args, "thrust_max", None)
    if (t_min is None) != (t_max is None):
        raise BadInputError("--thrust-min and --thrust-max go together (8 numbers each)")
    if t_min is not None and t_max is not None:
        kwargs["thrust_bounds"] = (tuple(t_min), tuple(t_max))
    return PlanRequest(**kwargs)


def default_out_name(request: Any) -> str:
    """A file name that says what the plan is, e.g. ``stpp2-min-consumption-ct2-failed23.json``."""
    crit = str(request.criterion)
    name = f"stpp{request.p}-{crit[5:]}" if crit.startswith("stpp") else crit
    if request.c_t is not None:
        name += f"-ct{request.c_t:g}"
    if request.failed:
        name += "-failed" + "".join(map(str, request.failed))
    return name + ".json"


def failed_path(out: Path) -> Path:
    """Where ``--keep-failed`` writes: ``x.json`` -> ``x.failed.json``."""
    stem = out.name[:-5] if out.name.endswith(".json") else out.name
    return out.with_name(stem + ".failed.json")


def _load_params(path: Path | None) -> VehicleParams:
    return default_params() if path is None else load_params(path)


def run_solve(args: argparse.Namespace) -> int:
    """Solve one planning problem and write the plan file; returns the exit code."""
    out = Console()
    err = Console(stderr=True, soft_wrap=True)  # error lines stay whole (greppable logs)
    try:
        params = _load_params(args.params)
        request = build_request(args)
    except (BadInputError, ParameterError) as exc:
        err.print(f"[bold red]error:[/] {exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:
        err.print(f"[bold red]error:[/] --params: cannot read {args.params} ({exc.strerror})")
        return EXIT_BAD_INPUT
    from ground_station.planner import PlanningError, solve

    path = args.out if args.out is not None else Path(default_out_name(request))
    title = f"odin-gs plan {args.plan_kind}: {request.criterion}, N = {request.n_intervals}"
    try:
        with SolveProgress(title, console=err, enabled=not args.quiet) as progress:
            result = solve(request, params=params, progress=progress)
    except PlanningError as exc:
        # a failed search is not a proof of infeasibility: say which it is
        label = "no plan found" if type(exc).__name__ == "NoConvergenceError" else "infeasible"
        err.print(f"[bold red]{label}:[/] {exc}\nno plan written")
        return EXIT_SOLVER_FAILED
    except ValueError as exc:  # the planner rejects a malformed request
        err.print(f"[bold red]error:[/] {exc}")
        return EXIT_BAD_INPUT
    except RuntimeError as exc:  # CasADi/IPOPT failed inside the solve (not the operator's fault)
        err.print(f"[bold red]solver error:[/] {exc}\nno plan written")
        return EXIT_SOLVER_FAILED
    out.print(result_table(result, title="Solve summary"))
    # the plan records the command that makes it again (the planner is deterministic)
    params_path = None if args.params is None else str(args.params)
    args.note = recorded_note(args.note, plan_command(request, params_path))
    if not result.success:
        err.print(f"[bold red]solver failed:[/] status {result.status!r}; no plan written to {path}")
        if args.keep_failed:
            _keep_failed(result, params, failed_path(path), args.note, err)
        return EXIT_SOLVER_FAILED
    try:
        plan = plan_from_result(result, params, note=args.note)
        save_plan(plan, path, params)
    except PlanError as exc:
        # A "successful" solve whose thrusts break a plan rule is a solver failure, not a plan.
        err.print(f"[bold red]solver result is not a valid plan:[/] {exc}; no plan written")
        return EXIT_SOLVER_FAILED
    except OSError as exc:
        err.print(f"[bold red]error:[/] cannot write {path} ({exc.strerror})")
        return EXIT_ERROR
    out.print(f"plan written to [bold]{path}[/] ({plan.n_knots} knots, id 0x{plan.plan_id:08x})",
              soft_wrap=True)
    return EXIT_OK


def _keep_failed(result: Any, params: VehicleParams, path: Path, note: str, err: Console) -> None:
    try:
        plan = plan_from_result(result, params, note=note, allow_failed=True)
        save_plan(plan, path, params)
    except (PlanError, ResultNotUsableError) as exc:
        err.print(f"--keep-failed: the failed result is not even a well-formed plan ({exc}); nothing kept")
        return
    except OSError as exc:
        err.print(f"--keep-failed: cannot write {path} ({exc.strerror})")
        return
    err.print(f"failed result kept in {path} (solver.success = false: never execute it)")


# --- plan show ----------------------------------------------------------------------------------


def run_show(args: argparse.Namespace) -> int:
    """Print a plan file and write its thrust and trajectory PNGs; returns the exit code."""
    out = Console()
    err = Console(stderr=True, soft_wrap=True)  # error lines stay whole (greppable logs)
    try:
        params = _load_params(args.params)
        plan = load_plan(args.file, params, check_params_hash=not args.ignore_params_hash)
    except (PlanError, ParameterError) as exc:
        err.print(f"[bold red]invalid plan:[/] {exc}")
        return EXIT_BAD_INPUT
    except OSError as exc:
        err.print(f"[bold red]error:[/] --params: cannot read {args.params} ({exc.strerror})")
        return EXIT_BAD_INPUT
    out.print(plan_table(plan, title=str(args.file)))
    if not plan.solver.success:
        err.print("[bold red]warning:[/] this plan comes from a FAILED solve (solver.success = false)")
    if args.knots:
        out.print(knots_table(plan))
    if args.no_plot:
        return EXIT_OK
    from ground_station.plots import plot_thrusts, plot_trajectory  # matplotlib: import on use

    stem = args.file.name[:-5] if args.file.name.endswith(".json") else args.file.name
    try:
        thrust_png = plot_thrusts(plan, args.out_dir / f"{stem}-thrusts.png", params)
        traj_png = plot_trajectory(plan, args.out_dir / f"{stem}-trajectory.png")
    except OSError as exc:
        err.print(f"[bold red]error:[/] cannot write the plots into {args.out_dir} ({exc.strerror})")
        return EXIT_ERROR
    out.print(f"thrusts plot: {thrust_png}\ntrajectory plot: {traj_png}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Run ``odin-gs plan`` alone (for ``python -m ground_station.commands.plan``)."""
    from ground_station.cli import main as cli_main

    return cli_main(["plan", *(argv if argv is not None else sys.argv[1:])])
