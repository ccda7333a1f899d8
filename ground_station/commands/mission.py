"""``odin-gs mission run PLAN``: a whole SITL mission with live progress, faults and a report."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.markup import escape
from rich.table import Table

from ground_station.mission.monitor import TelemetryMonitor, mode_name
from ground_station.mission.replan import DEFAULT_REPLANNER, REPLANNERS
from ground_station.mission.runner import (
    EXIT_BAD_INPUT,
    EXIT_CODES_HELP,
    MissionOptions,
    MissionRunner,
    default_run_folder,
)
from odin_fc.model.mismatch import parse_mismatch
from odin_fc.plan import PlanError, load_plan
from odin_fc.protocol.faults import Anchor, FaultError, FaultEvent, parse_fault
from odin_fc.protocol.mavlink.signing import key_from_passphrase
from odin_fc.util.argtypes import (
    non_negative_int,
    non_negative_seconds,
    positive_number,
    probability,
    seconds_or_measured,
)


def _mismatch(text: str) -> str:
    """A --model-mismatch spec, checked here and passed to the simulator as text ("" for none)."""
    try:
        m = parse_mismatch(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return m.describe() if m.active else ""

def _fault(text: str) -> FaultEvent:
    try:
        return parse_fault(text, default_anchor=Anchor.PLAYBACK)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: Any) -> None:
    """Add ``mission run``."""
    mission = sub.add_parser("mission", help="run SITL missions")
    msub = mission.add_subparsers(dest="mission_command", required=True, metavar="ACTION")
    run = msub.add_parser(
        "run", help="fly a plan on a SITL vehicle end to end and write a run folder with a report",
        description="Starts a SITL vehicle (simulator + flight controller) on the embedded defaults, "
                    "uploads PLAN over MAVLink, arms, dives, settles, plays the plan back, injects the "
                    "requested thruster faults and writes telemetry, CAN log, ground truth and a report "
                    "that leads with the verdict (reached, missed, surfaced, failed).",
        epilog=EXIT_CODES_HELP)
    run.add_argument("plan", type=Path, help="plan file (see plans/)")
    run.add_argument("--fault", type=_fault, action="append", default=[],
                     metavar="N:KIND[=ARGS]@WHEN",
                     help="a thruster fault the simulator applies on the vehicle clock: WHEN is seconds "
                          "after playback starts (6:dead@12, 3:stuck=2.5@5, 2:weak=0.5@8, "
                          "4:phantom=0.8,0.3@0, 5:silent@10), or after another mission event: "
                          "7:dead@hold+5 (first FAULT_HOLD), 7:dead@replan+0.5 (replanned playback "
                          "starts), 6:dead@t=40 (vehicle time) (repeatable)")
    pace = run.add_mutually_exclusive_group()
    pace.add_argument("--speedup", type=positive_number, default=None, metavar="X",
                      help="lockstep, but no faster than X times real time (default: as fast as possible)")
    pace.add_argument("--realtime", action="store_true",
                      help="real time on the wall clock, the ground station not in the lockstep "
                           "(for real-time tests; not reproducible)")
    run.add_argument("--replan-latency", type=seconds_or_measured, default=3.0, metavar="S|measured",
                     help="lockstep: vehicle seconds a replan takes, as the vehicle sees it (default 3); "
                          "'measured': the real solve time x the speed-up (then runs differ)")
    run.add_argument("--signing-key", default=None, metavar="PASSPHRASE",
                     help="MAVLink 2 signing passphrase (key = SHA-256 of it, as MAVProxy)")
    run.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>-<plan>)")
    run.add_argument("--seed", type=non_negative_int, default=0, help="sensor noise seed (default 0)")
    run.add_argument("--fc", choices=("inline", "thread", "process"), default="inline",
                     help="flight controller in the simulator's process (inline: in its thread, the "
                          "default; thread: a thread of its own) or in its own process")
    run.add_argument("--can", default="local:odin", help="CAN bus spec (default local:odin)")
    run.add_argument("--end-hold", type=non_negative_seconds, default=5.0,
                     help="seconds recorded after plan end (default 5)")
    run.add_argument("--replanner", choices=REPLANNERS, default=DEFAULT_REPLANNER,
                     help="after a thruster failure, replan with the STPP planner (default: minimum time, "
                          "multiple shooting, 1-4 s) or the guidance rollout (not optimal)")
    run.add_argument("--frame-drop", type=probability, default=0.0, metavar="P",
                     help="simulated CAN frame loss probability (default 0)")
    run.add_argument("--model-mismatch", type=_mismatch, default="", metavar="SPEC",
                     help="simulated vehicle differs from the FC's model: scale its drag and added mass, "
                          "e.g. drag=1.1,added_mass=0.9 (default: none)")
    run.add_argument("--tolerance", type=positive_number, default=0.5, metavar="M",
                     help="final position error (m, truth) that counts as reaching the target (default 0.5)")
    run.add_argument("--replan-timeout", type=positive_number, default=None, metavar="S",
                     help="vehicle FS_REPLAN_S: seconds of vehicle time the vehicle holds for a new plan "
                          "before its failsafe (default: the vehicle's, 120 s)")
    run.add_argument("--max-recoveries", type=non_negative_int, default=5, metavar="N",
                     help="replans after thruster failures before the ground station gives the target "
                          "up and surfaces the vehicle (default 5)")
    run.set_defaults(func=_run)


def _table(mon: TelemetryMonitor, status: str) -> Table:
    table = Table(title="ODIN SITL mission", show_header=False, min_width=60)
    roll, pitch, yaw = (math.degrees(a) for a in mon.attitude)
    table.add_row("status", status)
    mode = "—" if mon.mode is None else mode_name(mon.mode) + (" (armed)" if mon.armed else "")
    table.add_row("mode", mode)
    table.add_row("vehicle time", f"{mon.vehicle_time:8.2f} s")
    table.add_row("depth", f"{mon.depth:6.3f} m")
    table.add_row("attitude", f"roll {roll:6.2f}°  pitch {pitch:6.2f}°  yaw {yaw:7.2f}°")
    table.add_row("consumed", f"{mon.consumed:8.2f} A·s   ({mon.current:5.2f} A now)")
    if mon.knots:
        table.add_row("plan", f"knot {mon.knot}/{mon.knots}")
    for when, text in mon.events[-6:]:
        table.add_row(f"{when:8.2f} s", text)
    return table


def _run(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    try:
        plan = load_plan(args.plan)
    except PlanError as exc:
        console.print(f"[red]odin-gs mission run: {exc}[/red]")
        return EXIT_BAD_INPUT
    options = MissionOptions(
        plan_path=args.plan, plan=plan, out=args.out or default_run_folder(args.plan), faults=args.fault,
        speedup=1.0 if args.realtime else args.speedup, seed=args.seed,
        lockstep=not args.realtime, replan_latency=args.replan_latency,
        signing_key=key_from_passphrase(args.signing_key) if args.signing_key else None,
        can=args.can, fc=args.fc, end_hold=args.end_hold, replanner=args.replanner,
        frame_drop=args.frame_drop, model_mismatch=args.model_mismatch, target_tolerance=args.tolerance,
        vehicle_params={} if args.replan_timeout is None else {"FS_REPLAN_S": args.replan_timeout},
        max_recoveries=args.max_recoveries,
    )
    with Live(_table(TelemetryMonitor(), "starting"), console=console, refresh_per_second=4,
              transient=False) as live:
        runner = MissionRunner(options, on_update=lambda mon, status: live.update(_table(mon, status)))
        outcome = runner.run()
    summary = outcome.summary
    out = Table(title="Mission summary", show_header=False)
    if "verdict" in summary:
        out.add_row("verdict", f"{str(summary['verdict']).upper()} (exit code {outcome.exit_code})")
    out.add_row("outcome", outcome.outcome)
    for key, label in (("consumption_total_As", "total consumption of the mission [A·s]"),
                       ("fault_time_s", "fault injected at [s]"),
                       ("detection_time_s", "fault detected at [s]"),
                       ("mission_position_error_m", "mission final position error [m] (truth)"),
                       ("position_error_m", "first plan: final position error [m]"),
                       ("attitude_error_deg", "final attitude error [deg]"),
                       ("consumption_planned_As", "consumption planned [A·s]"),
                       ("consumption_actual_As", "consumption actual [A·s]")):
        if summary.get(key) is not None:  # None: not measured in this mission (e.g. no playback)
            out.add_row(escape(label), f"{summary[key]:.3f}")  # "[m]" is not rich markup
    for row in summary.get("failures", []):
        out.add_row(f"thruster {row['thruster']}", f"{row['injected_as'] or row['injected']}: onset "
                    f"{row['onset_s']:.2f} s, {row['identified_as']}")
    for seg in summary.get("recovery", {}).get("replanned_segments", []):
        out.add_row(f"replan {seg['segment']}",
                    f"{seg['method']}, {seg['planned_with']}: replan {seg['replan_s'] or 0:.2f} s, "
                    f"upload {seg['upload_s'] or 0:.2f} s, played {seg['plan_duration_s']:.1f} s from "
                    f"t = {seg['start_s']:.2f} s")
    out.add_row("run folder", str(outcome.out))
    console.print(out)
    print(outcome.out / "report" / "report.html", file=sys.stdout)
    return outcome.exit_code
