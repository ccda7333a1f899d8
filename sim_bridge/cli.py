"""``odin-sim``: run the simulated ODIN (SITL) and its flight controller.

``odin-sim vehicle`` alone starts like ArduSub's SITL: real time, until Ctrl-C or SIGTERM (a clean
stop: the run folder is written and the FC's state saved), MAVLink sent to UDP 127.0.0.1:14550
(where QGroundControl and MAVProxy listen) plus a TCP server on 127.0.0.1:5760 (where
``odin-gs`` connects by default), the simulator's fault endpoint on UDP 127.0.0.1:14560, and the
FC's parameters, plan and signing key kept in ``runs/sitl-state``. A banner says all this at
start-up, and what to type next.

Examples::

    odin-sim vehicle                                      # the SITL vehicle, as above
    odin-sim vehicle --fast --duration 60 --mavlink none --out runs/demo --fault 6:dead@12
    odin-sim vehicle --bind 0.0.0.0                       # TCP server reachable from other hosts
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
from odin_fc.model.mismatch import ModelMismatch, parse_mismatch
from odin_fc.protocol.can.bus import BusSpecError
from odin_fc.util.argtypes import positive as _positive
from odin_fc.util.argtypes import probability as _probability
from odin_fc.util.cli_format import HelpFormatter
from sim_bridge.can_server import CanServerError, RemoteCanServer
from sim_bridge.esc import EscConfig
from sim_bridge.faults import FaultError, FaultEvent, parse_fault
from sim_bridge.launcher import CLOCK_MODES, FC_MODES, LOG_MODES, LaunchConfig, SitlVehicle
from sim_bridge.sensors import SensorConfig
from sim_bridge.simulator import SimConfig, SimError


def _mismatch(text: str) -> ModelMismatch:
    try:
        return parse_mismatch(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _fault(text: str) -> FaultEvent:
    try:
        return parse_fault(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


#: The SITL vehicle's endpoints by default, as ArduPilot's SITL: MAVLink sent to UDP 14550 (where
#: QGroundControl and MAVProxy listen) and a TCP server on 5760 (``odin-gs``'s default).
DEFAULT_UDP_OUT = "127.0.0.1:14550"
DEFAULT_TCP_PORT = 5760
DEFAULT_FAULT_ENDPOINT = "127.0.0.1:14560"
DEFAULT_STATE_DIR = Path("runs") / "sitl-state"
NONE = "none"


def default_mavlink(bind: str = "127.0.0.1") -> str:
    """The default ``--mavlink``: udpout to 14550 and a TCP server on ``bind``:5760."""
    return f"udpout:{DEFAULT_UDP_OUT},tcpin:{bind}:{DEFAULT_TCP_PORT}"


def _optional_path(text: str) -> Path | None:
    return None if text.strip().lower() == NONE else Path(text)


def build_parser() -> argparse.ArgumentParser:
    """The ``odin-sim`` argument parser."""
    fmt = HelpFormatter
    parser = argparse.ArgumentParser(prog="odin-sim", description="ODIN software-in-the-loop simulator",
                                     formatter_class=fmt)
    sub = parser.add_subparsers(dest="command", required=True)

    v = sub.add_parser(
        "vehicle", help="run the simulated vehicle with its flight controller", formatter_class=fmt,
        description="The simulated ODIN and its flight controller, started like ArduSub's SITL: real "
                    "time until Ctrl-C/SIGTERM, MAVLink to UDP 127.0.0.1:14550 and a TCP server on "
                    "127.0.0.1:5760, the fault endpoint on 127.0.0.1:14560, state in runs/sitl-state. "
                    "--fast --duration S --mavlink none gives a batch run as fast as possible.")
    v.add_argument("--can", default="local:odin",
                   help="bus: local:<ch>, virtual:<ch>, socketcan:<iface>, remote:ws://127.0.0.1:PORT/")
    v.add_argument("--fc", choices=FC_MODES, default="inline",
                   help="flight controller: inline (in the simulator's thread; in a thread of its own on "
                        "socketcan:/remote:), in a thread, as a separate process, or none (external)")
    pace = v.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true",
                      help="run at real time (what happens without --fast or --speedup)")
    pace.add_argument("--speedup", type=_positive, default=None, metavar="X",
                      help="run at X times real time")
    pace.add_argument("--fast", action="store_true",
                      help="run as fast as the CPU allows (batch runs; a ground station's 1 Hz "
                           "heartbeat is then too slow for the vehicle's link-loss failsafe)")
    v.add_argument("--duration", type=_positive, default=None,
                   help="stop after this many vehicle seconds (default: run until stopped)")
    v.add_argument("--forever", action="store_true",
                   help="run until Ctrl-C/SIGTERM, whatever --duration says (the default without --duration)")
    v.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    v.add_argument("--out", type=Path, default=None,
                   help="run folder (default runs/sitl-<UTC time>): can.log, truth.npz/csv, summary.json")
    v.add_argument("--fault", type=_fault, action="append", default=[], metavar="N:KIND[=ARGS][@T]",
                   help="schedule a thruster fault at vehicle time T, e.g. 6:dead@12, 3:stuck=2.5@10, "
                        "2:weak=0.5@5, 4:phantom=0.8,0.3@0, 5:silent@20, 6:clear@30, or relative to a "
                        "mission event seen on CAN: 6:dead@play+12, 7:dead@hold+5, 7:dead@replan+0.5 "
                        "(repeatable)")
    v.add_argument("--period", type=_positive, default=0.02, help="control period, s (50 Hz)")
    v.add_argument("--physics-dt", type=_positive, default=0.005, help="RK4 substep, s")
    v.add_argument("--esc-timeout", type=_positive, default=EscConfig.timeout, help="ESC command timeout, s")
    v.add_argument("--imu-rate", type=_positive, default=SensorConfig.imu_rate, help="IMU rate, Hz")
    v.add_argument("--depth-rate", type=_positive, default=SensorConfig.depth_rate,
                   help="depth sensor rate, Hz")
    v.add_argument("--frame-drop", type=_probability, default=0.0, metavar="P",
                   help="lose each CAN frame with probability P (seeded; never the lockstep clock frames)")
    v.add_argument("--model-mismatch", type=_mismatch, default=ModelMismatch(), metavar="SPEC",
                   help="simulated vehicle differs from the FC's model: scale its drag and added mass, "
                        "e.g. drag=1.1,added_mass=0.9 (default: none)")
    v.add_argument("--mavlink", default=None, metavar="ENDPOINTS",
                   help=f"the FC's ground link, comma-separated udpout:/udpin:/tcpin:/tcp:/serial: "
                        f"endpoints, "
                        f"or 'none' (default: {default_mavlink()}, the TCP host from --bind)")
    v.add_argument("--bind", default="127.0.0.1", metavar="HOST",
                   help="address of the default TCP server (0.0.0.0: every interface)")
    v.add_argument("--plan", type=Path, default=None, help="plan file the FC loads at start")
    v.add_argument("--state-dir", type=_optional_path, default=DEFAULT_STATE_DIR,
                   help="the FC's plan store, parameters and signing key, kept across restarts ('none': "
                        "nothing kept)")
    v.add_argument("--fault-endpoint", default=DEFAULT_FAULT_ENDPOINT, metavar="HOST:PORT",
                   help="serve MAV_CMD_INJECT_FAILURE (odin-gs fault) on this UDP address ('none': off)")
    v.add_argument("--logs", choices=LOG_MODES, default="full",
                   help="what the run folder keeps: full (can.log, truth.npz, truth.csv; default) or lean "
                        "(truth.npz only: campaigns)")
    v.add_argument("--log-epoch", type=float, default=None, metavar="UNIX_S",
                   help="UNIX time of vehicle time 0 in the candump logs (default: the run's start)")
    v.add_argument("--sync-timeout", type=_positive, default=10.0,
                   help="wall s to wait for the FC each tick before giving up")
    v.add_argument("--clock", choices=CLOCK_MODES, default="free",
                   help="free: vehicle time runs on its own; gated: only as far as the ground station "
                        "grants with ODIN_SIM_STEP on the fault endpoint (lockstep, reproducible)")
    v.add_argument("--gate-timeout", type=_positive, default=600.0,
                   help="gated clock: wall s without a grant before the run gives up")
    add_key_options(v)  # the FC finds the key in --state-dir (required with these options)
    v.add_argument("--fc-start-timeout", type=_positive,
                   default=float(os.environ.get("ODIN_FC_START_TIMEOUT", "30")),
                   help="--fc process: wall s for the FC process to answer its first tick "
                        "($ODIN_FC_START_TIMEOUT: an emulated guest takes minutes to import it)")

    s = sub.add_parser("can-server", help="host a CAN bus on 127.0.0.1 for separate processes",
                       description="Host a python-can-remote CAN bus on 127.0.0.1 until Ctrl-C.",
                       formatter_class=fmt)
    s.add_argument("--port", type=int, default=None, help="TCP port (default: a free one)")
    return parser


def _speedup(args: argparse.Namespace) -> float | None:
    """Times real time; None = as fast as possible."""
    if args.fast:
        return None
    return args.speedup if args.speedup is not None else 1.0


def _mavlink(args: argparse.Namespace) -> str | None:
    text = args.mavlink if args.mavlink is not None else default_mavlink(args.bind)
    return None if text.strip().lower() == NONE else text


def banner(config: LaunchConfig, speedup: float | None) -> str:
    """What the vehicle uses and what to type next (printed at start-up)."""
    sim = config.sim
    pace = "as fast as possible" if speedup is None else \
        "real time" if speedup == 1.0 else f"{speedup:g} x real time"
    until = f"for {sim.duration:g} vehicle s" if sim.duration is not None else "until Ctrl-C (or SIGTERM)"
    lines = [f"ODIN SITL vehicle: {pace}, {until}; a clean stop writes the run folder and saves the state"]
    tcp: str | None = None
    udp_out: str | None = None
    if config.mavlink:
        for i, item in enumerate(e.strip() for e in config.mavlink.split(",")):
            note = ""
            if item.startswith("udpout:"):
                udp_out = udp_out or item
                note = "   (QGroundControl and MAVProxy listen here)"
            elif item.startswith("tcpin:"):
                tcp = tcp or item
                note = "    (TCP server: odin-gs connects here)"
            lines.append(f"  {'MAVLink' if i == 0 else '':<11}{item}{note}")
    else:
        lines.append(f"  {'MAVLink':<11}none (--mavlink)")
    fault = f"udpin:{config.fault_endpoint}  (MAV_CMD_INJECT_FAILURE: odin-gs fault)" \
        if config.fault_endpoint else "none (--fault-endpoint)"
    lines.append(f"  {'faults':<11}{fault}")
    lines.append(f"  {'CAN bus':<11}{config.can} (flight controller: {config.fc})")
    state_dir = config.state_dir
    if state_dir is not None:
        stored = (state_dir / "plan.json").exists()
        lines.append(f"  {'state dir':<11}{config.state_dir} (parameters, plan, signing key)")
    else:
        stored = False
        lines.append(f"  {'state dir':<11}none: nothing is kept after the run")
    if config.plan is not None:
        plan = f"{config.plan} (loaded at start)"
    elif stored and state_dir is not None:
        plan = f"the one stored in {state_dir / 'plan.json'}"
    else:
        plan = "none yet: upload one (odin-gs upload PLAN, or 'upload PLAN' in odin-gs console)"
    lines.append(f"  {'plan':<11}{plan}")
    lines.append(f"  {'run folder':<11}{config.out}")
    if config.mavlink:
        lines.append("Next, in another terminal:")
        hints: list[tuple[str, str]] = []
        if tcp is not None:
            host_port = tcp.removeprefix("tcpin:").replace("0.0.0.0:", "127.0.0.1:")
            gs = "" if host_port == f"127.0.0.1:{DEFAULT_TCP_PORT}" else f" --url tcp:{host_port}"
            hints.append((f"odin-gs console{gs}", "operator console: upload, arm, start, fault, replan ..."))
        if udp_out is not None:
            listen = udp_out.removeprefix("udpout:")
            mp = "mavproxy.py" if listen == DEFAULT_UDP_OUT else f"mavproxy.py --master=udpin:{listen}"
            hints.append((mp, "MAVProxy (QGroundControl connects by itself)"))
        width = max(len(cmd) for cmd, _ in hints) if hints else 0
        lines += [f"  {cmd:<{width}}   # {what}" for cmd, what in hints]
        if speedup is None:
            lines.append("  (as fast as possible: a ground station's 1 Hz heartbeat is too slow for the "
                         "vehicle's FS_LINK_S failsafe; use real time with MAVProxy/QGroundControl)")
    return "\n".join(lines)


def _vehicle(args: argparse.Namespace) -> int:
    speedup = _speedup(args)
    out = args.out or Path("runs") / datetime.now(UTC).strftime("sitl-%Y%m%d-%H%M%S")
    fault_endpoint = None if args.fault_endpoint.strip().lower() == NONE else args.fault_endpoint
    try:
        if (args.signing_key_file or args.signing_passphrase) and args.state_dir is None:
            raise ValueError("--signing-key-file/--signing-passphrase need --state-dir "
                             "(the FC keeps its key there)")
        if args.state_dir is not None:
            args.state_dir.mkdir(parents=True, exist_ok=True)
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
            model_mismatch=args.model_mismatch,
        )
        config = LaunchConfig(sim=sim, can=args.can, fc=args.fc, out=out, faults=args.fault,
                              mavlink=_mavlink(args), plan=args.plan, state_dir=args.state_dir,
                              fault_endpoint=fault_endpoint, clock=args.clock,
                              gate_timeout=args.gate_timeout, fc_start_timeout=args.fc_start_timeout,
                              log_epoch=args.log_epoch, logs=args.logs)
        vehicle = SitlVehicle(config)
    except (ValueError, BusSpecError, FaultError, OSError) as exc:
        print(f"odin-sim: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        vehicle.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    vehicle.on_ready = lambda: print(banner(config, speedup), flush=True)
    try:
        summary = vehicle.run()
    except (BusSpecError, CanServerError, ValueError, OSError) as exc:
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
