"""Entry point of the replanner's worker process (``python -m ground_station.mission.replan_worker NAME``).

A module of its own so that ``-m`` does not re-import the package module that ``runner`` uses.
"""

from __future__ import annotations

import os
import sys

from ground_station.mission.replan_service import serve


def main() -> int:
    """The protocol on the original stdout; everything printed goes to stderr."""
    replies = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # IPOPT, CasADi and print() write to fd 1: keep them out of the protocol
    return serve(sys.argv[1], sys.stdin.buffer, replies)


if __name__ == "__main__":
    sys.exit(main())
