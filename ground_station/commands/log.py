"""``odin-gs log dump RUN`` and ``odin-gs log plot RUN FIELD...``: telemetry logs in the usual forms.

RUN is a run folder (``mission run``'s, with telemetry.tlog) or a .tlog file (``--tlog``). The same
with pymavlink's tools needs the dialect on PYTHONPATH (docs/mavlink.md)::

    PYTHONPATH=$(python -m odin_fc.protocol.mavlink.site_dir) mavlogdump.py --dialect odin RUN/telemetry.tlog
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(sub: Any) -> None:
    """Add ``log dump`` and ``log plot``."""
    log = sub.add_parser("log", help="telemetry logs (.tlog): dump messages, plot fields")
    lsub = log.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    d = lsub.add_parser("dump", help="print the messages of a .tlog (as mavlogdump.py --dialect odin)",
                        description="Print every message of RUN's telemetry log (a run folder or a .tlog "
                                    "file), decoded with the ODIN dialect: text as mavlogdump.py prints "
                                    "it, or one JSON object per line.")
    d.add_argument("run", type=Path, help="run folder or .tlog file")
    d.add_argument("--types", default="", metavar="T1,T2",
                   help="only these message types, e.g. HEARTBEAT,STATUSTEXT (default: all)")
    d.add_argument("--format", choices=("text", "json"), default="text", help="output form")
    d.set_defaults(func=run_dump)
    p = lsub.add_parser("plot", help="plot message fields against time into a PNG (instead of mavgraph.py)",
                        description="Plot one or more fields (TYPE.field or TYPE.field[i], e.g. "
                                    "ATTITUDE.roll "
                                    "LOCAL_POSITION_NED.z) of RUN's telemetry log against time, into a PNG.")
    p.add_argument("run", type=Path, help="run folder or .tlog file")
    p.add_argument("fields", nargs="+", metavar="FIELD", help="TYPE.field or TYPE.field[i]")
    p.add_argument("--out", type=Path, default=None,
                   help="PNG to write (default: next to the log, plot-<fields>.png)")
    p.set_defaults(func=run_plot)


def run_dump(args: argparse.Namespace) -> int:
    """Print the log's messages."""
    from ground_station.logs import LogError, describe, messages

    types = [t for t in args.types.split(",") if t.strip()]
    try:
        for msg in messages(args.run, types):
            print(describe(msg, args.format))
    except LogError as exc:
        print(f"odin-gs: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `| head`
        return 0
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """Write the PNG and print its path."""
    from ground_station.logs import LogError, plot, tlog_path

    try:
        log = tlog_path(args.run)
        stem = "_".join(f.replace(".", "-").replace("[", "").replace("]", "") for f in args.fields)
        out = args.out or log.parent / f"plot-{stem}.png"
        print(plot(args.run, args.fields, out))
    except LogError as exc:
        print(f"odin-gs: {exc}", file=sys.stderr)
        return 2
    return 0
