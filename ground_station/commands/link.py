"""``odin-gs connect|upload|download|arm|disarm|start|abort|surface|resume|fault|param|monitor``.

Each subcommand opens its own connection to a vehicle started separately (default
``tcp:127.0.0.1:5760``, ``odin-sim vehicle``'s TCP server), waits for its heartbeat, does one thing
and exits: for scripts. A one-shot command's heartbeat ends with it, so between commands the
vehicle's link-loss failsafe (FS_LINK_S) counts; ``odin-gs console`` keeps one connection and its
heartbeat for a whole session. ``--tlog FILE`` logs the session (mavlogdump.py reads it), ``--key-file``
or ``$ODIN_MAVLINK_KEY`` sets the MAVLink 2 signing passphrase.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from ground_station.link import (
    DEFAULT_FAULT_URL,
    DEFAULT_VEHICLE_URL,
    CommandOutcome,
    GroundConnection,
    LinkError,
    abort,
    arm,
    cancel_upload,
    download_plan,
    param_get,
    param_list,
    param_set,
    prepare_upload,
    resume,
    start_mission,
    surface,
    upload_plan,
)
from ground_station.link.faults import ALIASES, KINDS, parse_fault_command, send_fault
from odin_fc.model.params import default_params
from odin_fc.plan import PlanError, load_plan, save_plan
from odin_fc.protocol.faults import FaultError
from odin_fc.protocol.mavlink.plan_items import plan_from_wire
from odin_fc.protocol.mavlink.signing import key_from_passphrase
from odin_fc.util.argtypes import positive_seconds

KEY_ENV = "ODIN_MAVLINK_KEY"


def add_connection_options(p: argparse.ArgumentParser, default_url: str = DEFAULT_VEHICLE_URL) -> None:
    """--url, --tlog, --key-file, --timeout (every command that talks to a vehicle)."""
    p.add_argument("--url", default=default_url,
                   help=f"MAVLink connection: tcp:HOST:PORT, udpin:HOST:PORT (where the vehicle sends), "
                        f"udpout:HOST:PORT (default {default_url})")
    p.add_argument("--tlog", type=Path, help="write every packet of this session to a .tlog file")
    p.add_argument("--key-file", type=Path,
                   help=f"file holding the signing passphrase (default: ${KEY_ENV} if set; none = unsigned)")
    p.add_argument("--timeout", type=positive_seconds, default=5.0,
                   help="seconds to wait for the heartbeat (default 5)")


def register(subparsers: Any) -> None:
    """Add the link subcommands to the ``odin-gs`` parser."""
    p = subparsers.add_parser("connect", help="connect to the vehicle and print its status")
    add_connection_options(p)
    p.set_defaults(func=run_connect)

    p = subparsers.add_parser("upload", help="upload a plan file to the vehicle (mission protocol)")
    add_connection_options(p)
    p.add_argument("plan", type=Path, help="plan file (JSON)")
    p.add_argument("--ignore-params-hash", action="store_true",
                   help="accept a plan computed for other vehicle parameters (the vehicle still checks)")
    p.set_defaults(func=run_upload)

    p = subparsers.add_parser("download", help="read the vehicle's stored plan back")
    add_connection_options(p)
    p.add_argument("--out", type=Path, help="write it as a plan file")
    p.set_defaults(func=run_download)

    for name, text in (("arm", "arm the vehicle"), ("disarm", "disarm the vehicle"),
                       ("start", "start the mission: dive, settle, play the stored plan"),
                       ("abort", "abort: thrusters to zero, the vehicle surfaces by buoyancy"),
                       ("surface", "give the mission up: closed-loop ascent (SURFACE mode)"),
                       ("resume", "resume playback after a replan in FAULT_HOLD")):
        p = subparsers.add_parser(name, help=text)
        add_connection_options(p)
        p.set_defaults(func=run_command, action=name)

    p = subparsers.add_parser(
        "fault", help="inject a thruster fault (SITL: the simulator's fault endpoint)",
        description="Inject a thruster fault through the simulator's fault endpoint "
                    "(MAV_CMD_INJECT_FAILURE). KIND is the --fault vocabulary: dead, stuck=T (N), "
                    "weak=G (gain in (0,1)), phantom=G[,B] (gain, bias N), silent, clear; the MAVLink "
                    "FAILURE_TYPE names are accepted too: off=dead, ok=clear, slow=weak, wrong=phantom, "
                    "delayed/intermittent=silent (docs/mavlink.md).")
    add_connection_options(p, DEFAULT_FAULT_URL)
    p.add_argument("thruster", type=int, help="thruster 1..8 (0 = all)")
    p.add_argument("kind", metavar="KIND[=ARGS]", help=f"one of {', '.join(KINDS)} (or {', '.join(ALIASES)})")
    p.set_defaults(func=run_fault)

    param = subparsers.add_parser("param", help="list, get or set vehicle parameters")
    psub = param.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = psub.add_parser("list", help="print every parameter and its value")
    add_connection_options(p)
    p.set_defaults(func=run_param, name=None, value=None)
    p = psub.add_parser("get", help="print one parameter's value")
    add_connection_options(p)
    p.add_argument("name", nargs="?", help="parameter name, e.g. DIVE_DEPTH")
    p.set_defaults(func=run_param, value=None)
    p = psub.add_parser("set", help="set a parameter; the vehicle may refuse (then exit 1 with its reason)")
    add_connection_options(p)
    p.add_argument("name", nargs="?", help="parameter name, e.g. DIVE_DEPTH")
    p.add_argument("value", nargs="?", type=float, help="new value")
    p.set_defaults(func=run_param)

    p = subparsers.add_parser("monitor", help="print live telemetry and events (Ctrl-C to stop)")
    add_connection_options(p)
    p.add_argument("--duration", type=positive_seconds, default=math.inf,
                   help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--period", type=positive_seconds, default=1.0, help="seconds between lines (default 1)")
    p.set_defaults(func=run_monitor)


# --- plumbing ------------------------------------------------------------------------------------


def signing_key_from_args(args: argparse.Namespace) -> bytes | None:
    """The signing key of --key-file or $ODIN_MAVLINK_KEY (None: unsigned)."""
    if args.key_file is not None:
        try:
            text = args.key_file.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise LinkError(f"--key-file {args.key_file}: cannot read ({exc.strerror})") from exc
        return key_from_passphrase(text)
    env = os.environ.get(KEY_ENV, "")
    return key_from_passphrase(env) if env else None


def connect_from_args(args: argparse.Namespace) -> GroundConnection:
    """A connection to --url whose vehicle has answered (LinkError otherwise)."""
    gc = GroundConnection(args.url, signing_key=signing_key_from_args(args), tlog=args.tlog)
    try:
        gc.wait_heartbeat(args.timeout)
    except LinkError:
        gc.close()
        raise
    return gc


def _fail(message: str) -> int:
    print(f"odin-gs: {message}", file=sys.stderr)
    return 1


def _bad_input(message: str) -> int:
    """A usage or input-file error: exit 2, as the README promises."""
    print(f"odin-gs: {message}", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace, body: Any) -> int:
    try:
        with connect_from_args(args) as gc:
            return int(body(gc) or 0)
    except (LinkError, PlanError, ValueError) as exc:
        return _fail(str(exc))


def mode_label(gc: GroundConnection, value: int) -> str:
    """The executor mode of a HEARTBEAT.custom_mode (ODIN_MODE in the dialect)."""
    entry = gc.d.enums["ODIN_MODE"].get(int(value))
    if entry is None or entry.name.endswith("_ENUM_END"):
        return f"mode {value}"
    return str(entry.name).removeprefix("ODIN_MODE_")


# --- subcommands ---------------------------------------------------------------------------------


def run_connect(args: argparse.Namespace) -> int:
    """Print who answered and what state it is in."""
    def body(gc: GroundConnection) -> int:
        hb = gc.latest["HEARTBEAT"]
        d = gc.d
        kind = d.enums["MAV_TYPE"][hb.type].name if hb.type in d.enums["MAV_TYPE"] else str(hb.type)
        armed = bool(hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED)
        print(f"vehicle {gc.target_system}/{gc.target_component} on {args.url}: {kind}, "
              f"{mode_label(gc, hb.custom_mode)}, {'armed' if armed else 'disarmed'}")
        ps = gc.wait("ODIN_PLAN_STATUS", 2.0)  # the plan identity (1 Hz, with MISSION_CURRENT)
        if ps is not None:
            plan = f"plan {ps.plan_id:08x} ({ps.n_knots} knots)" if ps.plan_id else "no plan stored"
            print(plan)
        return 0
    return _run(args, body)


def run_upload(args: argparse.Namespace) -> int:
    """Upload a plan file and report its identity."""
    try:
        plan = load_plan(args.plan, check_params_hash=not args.ignore_params_hash)
        wire = prepare_upload(plan)
    except PlanError as exc:
        return _bad_input(str(exc))

    def body(gc: GroundConnection) -> int:
        try:
            result = upload_plan(gc, wire)
        except KeyboardInterrupt:
            cancel_upload(gc)
            raise
        print(f"plan {result.plan_id:08x} stored on the vehicle: {result.n_knots} knots in "
              f"{result.seconds:.2f} s ({result.items_sent} items sent, attempt {result.attempts})")
        return 0
    return _run(args, body)


def run_download(args: argparse.Namespace) -> int:
    """Read the stored plan back; optionally save it as a plan file."""
    def body(gc: GroundConnection) -> int:
        wire = download_plan(gc)
        if wire is None:
            print("the vehicle has no plan stored")
            return 0
        failed = ", ".join(map(str, wire.failed)) or "none"
        print(f"plan {wire.plan_id:08x}: {wire.n_knots} knots, {float(wire.times[-1]):.2f} s, "
              f"criterion {wire.criterion}, failed thrusters {failed}")
        if args.out is not None:
            plan = plan_from_wire(wire, default_params(), note=f"downloaded from {args.url}")
            save_plan(plan, args.out)
            print(f"wrote {args.out}")
        return 0
    return _run(args, body)


def run_command(args: argparse.Namespace) -> int:
    """arm / disarm / start / abort / surface / resume."""
    actions = {
        "arm": lambda gc: arm(gc, True), "disarm": lambda gc: arm(gc, False), "start": start_mission,
        "abort": abort, "surface": surface, "resume": resume,
    }

    def body(gc: GroundConnection) -> int:
        return _report(args.action, actions[args.action](gc))
    return _run(args, body)


def _report(what: str, outcome: CommandOutcome) -> int:
    if outcome.accepted:
        print(f"{what}: accepted")
        return 0
    reason = f" ({outcome.reason})" if outcome.reason else ""
    return _fail(f"{what}: {outcome.result_name}{reason}")


def run_fault(args: argparse.Namespace) -> int:
    """MAV_CMD_INJECT_FAILURE to the simulator's fault endpoint."""
    try:
        fault = parse_fault_command(args.thruster, args.kind)
    except FaultError as exc:
        return _bad_input(str(exc))

    def body(gc: GroundConnection) -> int:
        who = "all thrusters" if fault.thruster == 0 else f"thruster {fault.thruster}"
        return _report(f"fault {fault.kind} on {who}", send_fault(gc, fault))
    return _run(args, body)


def run_param(args: argparse.Namespace) -> int:
    """param list | get NAME | set NAME VALUE."""
    if args.action in ("get", "set") and not args.name:
        return _bad_input(f"param {args.action}: give a parameter name")
    if args.action == "set" and args.value is None:
        return _bad_input("param set: give a value")

    def body(gc: GroundConnection) -> int:
        if args.action == "list":
            for name, value in param_list(gc).items():
                print(f"{name:<16} {value:g}")
            return 0
        if args.action == "get":
            print(f"{args.name} {param_get(gc, args.name):g}")
            return 0
        began = gc.clock.stamp()
        now = param_set(gc, args.name, args.value)
        if now != float(args.value):
            reason = gc.last_text(began)
            return _fail(f"{args.name} stays {now:g}" + (f": {reason}" if reason else ""))
        print(f"{args.name} = {now:g}")
        return 0
    return _run(args, body)


def run_monitor(args: argparse.Namespace) -> int:
    """One status line per period, and every STATUSTEXT once, when its last chunk has arrived."""
    def body(gc: GroundConnection) -> int:
        end = time.monotonic() + args.duration
        next_line = time.monotonic()
        seen = gc.text_count
        try:
            while time.monotonic() < end:
                gc.recv(0.1)
                for _stamp, severity, text in gc.new_texts(seen):
                    print(f"  [{severity}] {text}", flush=True)
                seen = gc.text_count
                if time.monotonic() >= next_line:
                    next_line += args.period
                    print(status_line(gc), flush=True)
        except KeyboardInterrupt:
            pass
        return 0
    return _run(args, body)


def status_line(gc: GroundConnection) -> str:
    """One line: mode, depth, attitude, current, charge, plan progress (from the newest telemetry)."""
    m = gc.latest
    parts = []
    if "HEARTBEAT" in m:
        hb = m["HEARTBEAT"]
        armed = "armed" if hb.base_mode & gc.d.MAV_MODE_FLAG_SAFETY_ARMED else "disarmed"
        parts.append(f"{mode_label(gc, hb.custom_mode)} {armed}")
    if "LOCAL_POSITION_NED" in m:
        parts.append(f"depth {m['LOCAL_POSITION_NED'].z:.2f} m")
    if "ATTITUDE" in m:
        a = m["ATTITUDE"]
        rpy = "/".join(f"{math.degrees(x):.1f}" for x in (a.roll, a.pitch, a.yaw))
        parts.append(f"rpy {rpy} deg")
    if "BATTERY_STATUS" in m:
        parts.append(f"{m['BATTERY_STATUS'].current_battery / 100:.1f} A")
    if "NAMED_VALUE_FLOAT" in m:
        parts.append(f"{m['NAMED_VALUE_FLOAT'].value:.1f} A·s")
    if "MISSION_CURRENT" in m and "ODIN_PLAN_STATUS" in m:
        mc, ps = m["MISSION_CURRENT"], m["ODIN_PLAN_STATUS"]
        if ps.plan_id:
            parts.append(f"plan {ps.plan_id:08x} knot {mc.seq}/{mc.total}")
    return " | ".join(parts) if parts else "(no telemetry yet)"
