"""``odin-gs``: the ground-station command line.

Each subcommand lives in a module of :mod:`ground_station.commands` that exposes
``register(subparsers)``. :data:`COMMANDS` lists them in the order of the workflow (plan, fly,
operate a vehicle, campaigns) with their one-line help. Only the module of the command being run
is imported: ``odin-gs --help`` imports none, so it does not pay for CasADi, SciPy or matplotlib.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from odin_fc.util.cli_format import HelpFormatter, apply_to_tree

#: (command, module in ground_station.commands, one-line help), in workflow order.
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("plan", "plan", "compute optimal thrust plans (min-time, min-consumption, STPP) and show plan files"),
    ("mission", "mission", "fly a plan on a SITL vehicle end to end (faults, replanning, report)"),
    ("console", "console", "operator console on a running vehicle: live state and events, step commands"),
    ("connect", "link", "connect to the vehicle and print its status"),
    ("upload", "link", "upload a plan file to the vehicle (mission protocol)"),
    ("download", "link", "read the vehicle's stored plan back"),
    ("arm", "link", "arm the vehicle"),
    ("start", "link", "start the mission: dive, settle, play the stored plan"),
    ("fault", "link", "inject a thruster fault (SITL: the simulator's fault endpoint)"),
    ("replan", "replan", "replan from the vehicle's current state without its failed thrusters, and upload"),
    ("resume", "link", "resume playback after a replan in FAULT_HOLD"),
    ("abort", "link", "abort: thrusters to zero, the vehicle surfaces by buoyancy"),
    ("surface", "link", "give the mission up: closed-loop ascent (SURFACE mode)"),
    ("disarm", "link", "disarm the vehicle"),
    ("param", "link", "list, get or set vehicle parameters"),
    ("monitor", "link", "print live telemetry and events (Ctrl-C to stop)"),
    ("log", "log", "telemetry logs (.tlog): dump messages, plot fields"),
    ("campaign", "campaign", "fly many failure missions (listed cases or Monte Carlo) and tabulate them"),
    ("sweep", "sweep", "Table III/IV-style sweep of plans over C_T and failure sets"),
)
_ORDER = {name: i for i, (name, _, _) in enumerate(COMMANDS)}
_HELP = {name: text for name, _, text in COMMANDS}


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (its first word that is not an option), if it is one."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in _ORDER else None
    return None


def build_parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The argument parser; ``command`` says which subcommands get their full parser.

    ``"*"``: all of them (every module imported); a name: only that one's module; None: none (the
    rest are listed with their help only, which is all ``odin-gs --help`` needs).
    """
    parser = argparse.ArgumentParser(
        prog="odin-gs", formatter_class=HelpFormatter,
        description="ODIN ground station: plan, fly SITL missions, operate a vehicle over MAVLink, "
                    "run campaigns. 'odin-gs COMMAND --help' describes each command.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = [m for n, m, _ in COMMANDS if command == "*" or n == command]
    for module in dict.fromkeys(wanted):
        importlib.import_module(f"ground_station.commands.{module}").register(sub)
    for name, _module, text in COMMANDS:
        if name not in sub.choices:
            sub.add_parser(name, help=text, add_help=False)  # listed only: not the command being run
    # One help text per command (the table above), in workflow order.
    for action in sub._choices_actions:
        action.help = _HELP.get(action.dest, action.help)
    sub._choices_actions.sort(key=lambda a: _ORDER.get(a.dest, len(_ORDER)))
    apply_to_tree(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(args_in))
    args = parser.parse_args(args_in)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
