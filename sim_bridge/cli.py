"""``odin-sim``: run the simulated ODIN (SITL) and its flight controller.

Examples::

    odin-sim vehicle --duration 60 --seed 1 --out runs/demo --fault 6:dead@12
    odin-sim vehicle --realtime --mavlink udpin:127.0.0.1:14550 --duration 600
    odin-sim vehicle --fc process --speedup 20            # FC as a second OS process (python-can-remote)
    odin-sim vehicle --can socketcan:vcan0 --fc none      # an external FC on vcan0
    odin-sim can-server --port 54701                      # host a bus for separate processes
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType

from odin_fc.link.signing import add_key_options, key_from_options
from odin_fc.protocol.can.bus import BusSpecError
from sim_bridge.can_server import CanServerError, RemoteCanServer
from sim_bridge.esc import EscConfig
from sim_bridge.faults import FaultError, FaultEvent, parse_fault
from sim_bridge.launcher import CLOCK_MODES, FC_MODES, LaunchConfig, SitlVehicle
from sim_bridge.sensors import SensorConfig
from sim_bridge.simulator import SimConfig, SimError


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1), got {text}")
    return value


def _fault(text: str) -> FaultEvent:
    try:
        return parse_fault(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    """The ``odin-sim`` argument parser."""
    parser = argparse.ArgumentParser(prog="odin-sim", description="ODIN software-in-the-loop simulator")
    sub = parser.add_subparsers(dest="command", required=True)

    v = sub.add_parser("vehicle", help="run the simulated vehicle with its flight controller")
    v.add_argument("--can", default="virtual:odin",
                   help="bus: virtual:<ch> (default virtual:odin), local:<ch>, socketcan:<iface>, "
                        "remote:ws://127.0.0.1:PORT/")
    v.add_argument("--fc", choices=FC_MODES, default="thread",
                   help="flight controller: in a thread (default), as a separate process, or none (external)")
    pace = v.add_mutually_exclusive_group()
    pace.add_argument("--speedup", type=_positive, default=None, metavar="X",
                      help="run at X times real time (default: as fast as possible)")
    pace.add_argument("--realtime", action="store_true", help="run at real time (= --speedup 1)")
    v.add_argument("--duration", type=_positive, default=60.0,
                   help="vehicle seconds to simulate (default 60)")
    v.add_argument("--forever", action="store_true", help="run until Ctrl-C instead of --duration")
    v.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    v.add_argument("--out", type=Path, default=None,
                   help="run folder (default runs/sitl-<UTC time>): can.log, truth.npz/csv, summary.json")
    v.add_argument("--fault", type=_fault, action="append", default=[], metavar="N:KIND[=ARGS][@T]",
                   help="schedule a thruster fault at vehicle time T, e.g. 6:dead@12, 3:stuck=2.5@10, "
                        "2:weak=0.5@5, 4:phantom=0.8,0.3@0, 5:silent@20, 6:clear@30, or relative to a "
                        "mission event seen on CAN: 6:dead@play+12, 7:dead@hold+5, 7:dead@replan+0.5 "
                        "(repeatable)")
    v.add_argument("--period", type=_positive, default=0.02, help="control period, s (default 0.02 = 50 Hz)")
    v.add_argument("--physics-dt", type=_positive, default=0.005, help="RK4 substep, s (default 0.005)")
    v.add_argument("--esc-timeout", type=_positive, default=EscConfig.timeout,
                   help="ESC command timeout, s (default 0.2)")
    v.add_argument("--imu-rate", type=_positive, default=SensorConfig.imu_rate, help="Hz (default 100)")
    v.add_argument("--depth-rate", type=_positive, default=SensorConfig.depth_rate, help="Hz (default 25)")
    v.add_argument("--frame-drop", type=_probability, default=0.0, metavar="P",
                   help="lose each CAN frame with probability P (seeded; never the lockstep clock frames)")
    v.add_argument("--mavlink", default=None, help="the FC's ground link, e.g. udpin:127.0.0.1:14550")
    v.add_argument("--plan", type=Path, default=None, help="plan file the FC loads at start")
    v.add_argument("--state-dir", type=Path, default=None,
                   help="the FC's plan store and parameters (default: none, nothing kept)")
    v.add_argument("--fault-endpoint", default=None, metavar="HOST:PORT",
                   help="serve MAV_CMD_INJECT_FAILURE on this UDP address (e.g. 127.0.0.1:14560)")
    v.add_argument("--log-epoch", type=float, default=None, metavar="UNIX_S",
                   help="UNIX time of vehicle time 0 in the candump logs (default: the run's start)")
    v.add_argument("--sync-timeout", type=_positive, default=10.0,
                   help="wall s to wait for the FC each tick before giving up (default 10)")
    v.add_argument("--clock", choices=CLOCK_MODES, default="free",
                   help="free (default): vehicle time runs on its own; gated: only as far as the ground "
                        "station grants with ODIN_SIM_STEP on the fault endpoint (lockstep, reproducible)")
    v.add_argument("--gate-timeout", type=_positive, default=600.0,
                   help="gated clock: wall s without a grant before the run gives up (default 600)")
    add_key_options(v)  # the FC finds the key in --state-dir (required with these options)
    v.add_argument("--fc-start-timeout", type=_positive,
                   default=float(os.environ.get("ODIN_FC_START_TIMEOUT", "30")),
                   help="--fc process: wall s for the FC process to answer its first tick (default 30, "
                        "or $ODIN_FC_START_TIMEOUT: an emulated guest takes minutes to import it)")

    s = sub.add_parser("can-server", help="host a CAN bus on 127.0.0.1 for separate processes")
    s.add_argument("--port", type=int, default=None, help="TCP port (default: a free one)")
    return parser


def _vehicle(args: argparse.Namespace) -> int:
    speedup = 1.0 if args.realtime else args.speedup
    out = args.out or Path("runs") / datetime.now(UTC).strftime("sitl-%Y%m%d-%H%M%S")
    try:
        if (args.signing_key_file or args.signing_passphrase) and args.state_dir is None:
            raise ValueError("--signing-key-file/--signing-passphrase need --state-dir "
                             "(the FC keeps its key there)")
        key_from_options(args.signing_key_file, args.signing_passphrase, args.state_dir)
        sim = SimConfig(
            duration=None if args.forever else args.duration,
            period=args.period,
            physics_dt=args.physics_dt,
            seed=args.seed,
            speedup=speedup,
            sync_timeout=args.sync_timeout,
            esc=EscConfig(timeout=args.esc_timeout),
            sensors=SensorConfig(imu_rate=args.imu_rate, depth_rate=args.depth_rate),
            frame_drop=args.frame_drop,
        )
        config = LaunchConfig(sim=sim, can=args.can, fc=args.fc, out=out, faults=args.fault,
                              mavlink=args.mavlink, plan=args.plan, state_dir=args.state_dir,
                              fault_endpoint=args.fault_endpoint, clock=args.clock,
                              gate_timeout=args.gate_timeout, fc_start_timeout=args.fc_start_timeout,
                              log_epoch=args.log_epoch)
        vehicle = SitlVehicle(config)
    except (ValueError, BusSpecError, FaultError) as exc:
        print(f"odin-sim: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        vehicle.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        summary = vehicle.run()
    except (BusSpecError, CanServerError, ValueError) as exc:
        print(f"odin-sim: {exc}", file=sys.stderr)
        return 2
    except SimError as exc:
        print(f"odin-sim: run failed: {exc}", file=sys.stderr)
        return 1
    keys = ("vehicle_time_s", "wall_s", "realtime_multiple", "sim_cost_per_tick_us", "max_depth_m",
            "consumption_As", "faults")
    print(json.dumps({k: summary.get(k) for k in keys}, indent=2))
    print(f"run folder: {out}")
    return 0


def _can_server(args: argparse.Namespace) -> int:
    try:
        server = RemoteCanServer(port=args.port).start()
    except CanServerError as exc:
        print(f"odin-sim: {exc}", file=sys.stderr)
        return 1
    print(f"CAN bus on {server.url}: use --can {server.spec} (Ctrl-C to stop)", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.is_set():
            time.sleep(0.2)
    finally:
        server.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 1 run failed, 2 bad input)."""
    args = build_parser().parse_args(argv)
    if args.command == "vehicle":
        return _vehicle(args)
    return _can_server(args)


if __name__ == "__main__":
    sys.exit(main())
