"""``odin-fc``: run the ODIN flight controller.

::

    odin-fc run --can virtual:odin --mavlink udpin:127.0.0.1:14550 --lockstep --state-dir ~/.odin-fc
    python -m odin_fc.cli run --can socketcan:can0 --free --rate 50

In ``--lockstep`` mode (SITL) every control tick is triggered by the simulator's SITL_SYNC frame;
in ``--free`` mode (hardware) a 50 Hz timer drives it. Ctrl-C (SIGINT) or SIGTERM stops cleanly:
the thrusters are commanded to zero and disarmed before exit.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from odin_fc.app import FcConfig, FlightController
from odin_fc.link.signing import add_key_options, key_from_options
from odin_fc.parameters import ParameterValueError
from odin_fc.plan import PlanError
from odin_fc.protocol.can.bus import BusSpecError

log = logging.getLogger("odin_fc")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``odin-fc``."""
    parser = argparse.ArgumentParser(prog="odin-fc", description="ODIN flight controller")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the flight controller on a CAN bus")
    run.add_argument("--can", default="virtual:odin",
                     help="CAN bus: virtual:CH, local:CH, socketcan:IFACE or remote:ws://127.0.0.1:PORT/ "
                          "(default virtual:odin)")
    run.add_argument("--mavlink", default=None,
                     help="MAVLink endpoint(s) of the ground link: udpin:/udpout:/tcpin:/tcp:HOST:PORT or "
                          "serial:/dev/ttyX[:BAUD], comma-separated for several (default: none)")
    clock = run.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                       help="tick on the simulator's SITL_SYNC frames (default)")
    clock.add_argument("--free", dest="lockstep", action="store_false",
                       help="free-running: tick on a fixed-rate timer (real hardware)")
    run.add_argument("--rate", type=float, default=50.0, help="control rate in --free mode, Hz (default 50)")
    run.add_argument("--state-dir", type=Path, default=None,
                     help="folder for the plan store and tuned parameters (kept across restarts)")
    run.add_argument("--log-dir", type=Path, default=None, help="folder for the candump log can.log")
    run.add_argument("--log-epoch", type=float, default=None,
                     help="UNIX time of vehicle time 0 in can.log's stamps (default: now; --free: the "
                          "wall clock)")
    run.add_argument("--params", type=Path, default=None,
                     help="parameter file (default STATE_DIR/params.json)")
    run.add_argument("--plan", type=Path, default=None, help="plan file to load into the store at start")
    run.add_argument("--sync-timeout", type=float, default=3600.0,
                     help="--lockstep: stop when no SITL_SYNC arrives for this many seconds (default 3600)")
    add_key_options(run)
    run.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        key = key_from_options(args.signing_key_file, args.signing_passphrase, args.state_dir)
        config = FcConfig(can=args.can, mavlink=args.mavlink, rate_hz=args.rate, lockstep=args.lockstep,
                          state_dir=args.state_dir, log_dir=args.log_dir, log_epoch=args.log_epoch,
                          params_file=args.params,
                          plan_file=args.plan, signing_key=key)
        fc = FlightController(config)
    except (BusSpecError, PlanError, ParameterValueError, ValueError, OSError) as exc:
        print(f"odin-fc: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    mode = "lockstep (SITL_SYNC)" if config.lockstep else f"free-running at {config.rate_hz:g} Hz"
    log.info("flight controller on %s, %s, ground link %s", config.can, mode, config.mavlink or "none")
    try:
        ticks = fc.run_lockstep(stop, timeout_s=args.sync_timeout) if config.lockstep else fc.run_free(stop)
        log.info("stopped after %d ticks", ticks)
    finally:
        fc.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
