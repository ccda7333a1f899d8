"""``odin-gs replan PLAN``: replan a flying vehicle from its current state, and upload (one shot).

For scripts; the console has the same ``replan``. PLAN is the mission's plan (its target and its
failed thrusters); the failed set adds what the vehicle reports (ground_station/console/replan.py).
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from ground_station.commands.link import add_connection_options, connect_from_args
from ground_station.mission.replan import DEFAULT_REPLANNER, REPLANNERS


def _thrusters(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected thruster numbers like 2,6, got {text!r}") from None
    if not all(1 <= v <= 8 for v in values):
        raise argparse.ArgumentTypeError(f"thrusters are 1..8, got {text!r}")
    return values


def register(sub: Any) -> None:
    """Add ``replan``."""
    p = sub.add_parser(
        "replan", help="replan from the vehicle's state without its failed thrusters, and upload",
        description="Read the vehicle's state (ODOMETRY, once its hold has stopped it) and the thrusters "
                    "it reports unusable, plan from there to PLAN's target with the STPP replanner "
                    "(minimum time, the failed thrusters at zero; in its own process, so the heartbeat "
                    "goes on), and upload the new plan. Then 'odin-gs resume' (or --resume) plays it.")
    add_connection_options(p)
    p.add_argument("plan", type=Path, help="the mission's plan file (its target state and failed thrusters)")
    p.add_argument("--failed", type=_thrusters, default=(), metavar="N,M",
                   help="thrusters to leave out besides those the vehicle reports")
    p.add_argument("--replanner", choices=REPLANNERS, default=DEFAULT_REPLANNER, help="the replanner")
    p.add_argument("--listen", type=float, default=3.0, metavar="S",
                   help="seconds of telemetry to read first (ODOMETRY, ESC_INFO failure flags)")
    p.add_argument("--out", type=Path, default=None,
                   help="where to save the new plan (default runs/replan-<UTC time>.json)")
    p.add_argument("--resume", action="store_true", help="resume playback once the plan is on board")
    p.set_defaults(func=run_replan)


def run_replan(args: argparse.Namespace) -> int:
    """Replan, upload, optionally resume."""
    from ground_station.console.replan import replan_vehicle
    from ground_station.link import LinkError, resume
    from ground_station.mission.monitor import TelemetryMonitor
    from ground_station.mission.replan import ReplanError
    from ground_station.mission.replan_service import ReplanService
    from odin_fc.plan import PlanError, load_plan, save_plan

    try:
        target = load_plan(args.plan)
    except PlanError as exc:
        print(f"odin-gs: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("runs") / datetime.now(UTC).strftime("replan-%Y%m%d-%H%M%S.json")
    service = ReplanService(args.replanner)  # starts compiling while we listen
    try:
        with connect_from_args(args) as gc:
            monitor = TelemetryMonitor(vehicle_system=gc.target_system, vehicle_component=gc.target_component)
            gc.conn.message_hooks.append(
                lambda _c, m: monitor.handle(m) if m.get_type() != "BAD_DATA" else None)

            def pump(seconds: float) -> None:
                gc.clock.pump(gc, seconds)

            pump(args.listen)
            done = replan_vehicle(gc, monitor, target, service, pump, extra_failed=args.failed,
                                  status=lambda text: print(text, flush=True))
            save_plan(done.replan.plan, out)
            print(f"plan {done.upload.plan_id:08x} stored on the vehicle: {done.upload.n_knots} knots "
                  f"(saved as {out})")
            if args.resume:
                outcome = resume(gc)
                if not outcome.accepted:
                    print(f"odin-gs: resume: {outcome.result_name} {outcome.reason}", file=sys.stderr)
                    return 1
                print("resume: accepted")
            return 0
    except (LinkError, ReplanError, PlanError) as exc:
        print(f"odin-gs: replan: {exc}", file=sys.stderr)
        return 1
    finally:
        service.close()
