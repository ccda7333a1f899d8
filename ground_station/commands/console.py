"""``odin-gs console``: a long-running operator console on a vehicle started separately.

One connection for the whole session (its heartbeat keeps the vehicle's FS_LINK_S failsafe quiet),
live state and events, and the step commands (upload, arm, start, fault, replan, resume, abort,
param, mode, ...) typed at the prompt or piped in (ground_station/console/session.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ground_station.commands.link import add_connection_options, connect_from_args, mode_label
from ground_station.link import DEFAULT_FAULT_URL, LinkError
from ground_station.mission.replan import DEFAULT_REPLANNER, REPLANNERS
from odin_fc.util.argtypes import non_negative_seconds


def register(sub: Any) -> None:
    """Add ``console``."""
    p = sub.add_parser(
        "console", help="operator console on a running vehicle",
        description="Connect to a running vehicle (odin-sim vehicle, by default on tcp:127.0.0.1:5760) "
                    "and keep the connection: the GCS heartbeat at 1 Hz, mode changes, STATUSTEXT and "
                    "thruster events as they arrive, a status line, and the step commands read from "
                    "stdin (a terminal or a pipe; 'help' lists them): upload, arm, start, fault, "
                    "replan, resume, abort, param, mode, wait, wait-for. Ends at 'quit' or end of input; "
                    "exit 1 if a command failed.")
    add_connection_options(p)
    p.add_argument("--fault-url", default=DEFAULT_FAULT_URL,
                   help="the simulator's fault endpoint for 'fault'")
    p.add_argument("--replanner", choices=REPLANNERS, default=DEFAULT_REPLANNER,
                   help="the replanner of 'replan' (it runs in its own process)")
    p.add_argument("--status-period", type=non_negative_seconds, default=5.0,
                   help="seconds between status lines (0: only on 'status')")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for replanned plans and the replanner's log "
                        "(default runs/console-<UTC time>)")
    p.set_defaults(func=run_console)


def run_console(args: argparse.Namespace) -> int:
    """Connect, then serve commands until quit or end of input."""
    from ground_station.console.loop import run
    from ground_station.console.session import ConsoleSession

    try:
        gc = connect_from_args(args)
    except LinkError as exc:
        print(f"odin-gs: {exc}", file=sys.stderr)
        return 1
    with gc:
        session = ConsoleSession(gc, out=sys.stdout, fault_url=args.fault_url, replanner=args.replanner,
                                 status_period=args.status_period, run_dir=args.out, timeout=args.timeout)
        hb = gc.latest["HEARTBEAT"]
        session.say(f"connected to vehicle {gc.target_system}/{gc.target_component} on {args.url} "
                    f"({mode_label(gc, hb.custom_mode)}); 'help' lists the commands")
        return run(session)

