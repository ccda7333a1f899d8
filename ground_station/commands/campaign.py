"""``odin-gs campaign``: a table of SITL missions with mid-mission thruster failures, and its summary.

    odin-gs campaign --out runs/campaign                       # 24 singles + 2 sets, local pool
    odin-gs campaign --plan plans/x.json --workers 2 --out runs/c
    odin-gs campaign --scheduler tcp://127.0.0.1:8786 --out runs/c  # on a Dask cluster
    odin-gs campaign --singles 6 --at 0.5 --sets none --out runs/one  # one case
    odin-gs campaign --random 1000 --seed 7 --out runs/mc           # Monte Carlo, resumable journal
    odin-gs campaign --random 20 --scheduler local --out runs/mc20  # ... on a Dask LocalCluster
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from ground_station.campaign import (
    DEFAULT_FRACTIONS,
    CampaignError,
    CampaignSettings,
    default_cases,
    parse_fractions,
    parse_sets,
    run_campaign,
    summary_table,
    write_summary,
)
from ground_station.jsonl import describe_skipped
from ground_station.mission.replan import DEFAULT_REPLANNER, REPLANNERS
from ground_station.montecarlo import (
    KINDS,
    DrawOptions,
    Journal,
    code_fingerprint,
    draw_cases,
    plot_outcomes,
    statistics,
    statistics_markdown,
)
from odin_fc.model import default_params
from odin_fc.plan import PlanError, load_plan, save_plan


def register(sub: Any) -> None:
    """Add ``campaign``."""
    p = sub.add_parser(
        "campaign", help="run many SITL missions with mid-mission thruster failures and summarise them",
        description="Flies one SITL mission per case (every single thruster dead at three moments of the "
                    "plan, and multi-thruster failure sets), each with automatic detection, replanning and "
                    "failsafes, and writes campaign.json/.csv/.md with detection latency, outcome, final "
                    "position error and consumption. Exit status 0 when every case ended safe.")
    p.add_argument("--plan", type=Path, default=None,
                   help="mission plan (default: the STPP_2 minimum-consumption plan, cT = 2, from rest to "
                        "--target, planned now and saved as OUT/plan.json)")
    p.add_argument("--target", default="5,4,1", help="x,y,z of the default plan's target (default 5,4,1)")
    p.add_argument("--out", type=Path, default=Path("runs/campaign"), help="output folder")
    p.add_argument("--at", default=",".join(f"{f:g}" for f in DEFAULT_FRACTIONS), metavar="FRACTIONS",
                   help="moments of the plan for single failures (default 0.25,0.5,0.75)")
    p.add_argument("--singles", default="1,2,3,4,5,6,7,8", help="thrusters failed one at a time (or none)")
    p.add_argument("--sets", default="2,3;1,2,3", help="';'-separated multi-thruster sets at 50%% (or none)")
    p.add_argument("--kind", choices=("dead", "silent"), default="dead", help="fault kind (default dead)")
    p.add_argument("--replanner", choices=REPLANNERS, default=DEFAULT_REPLANNER,
                   help=f"replanner (default {DEFAULT_REPLANNER})")
    p.add_argument("--frame-drop", type=float, default=0.0, metavar="P", help="CAN frame loss (default 0)")
    p.add_argument("--tolerance", type=float, default=0.5, help="target tolerance, m (default 0.5)")
    p.add_argument("--workers", type=int, default=2, help="local worker processes (default 2)")
    p.add_argument("--artifacts", choices=("lean", "full"), default="lean",
                   help="per case: lean (truth.npz, mission.json, report without figures; default) or full "
                        "(also can.log, truth.csv and the figures); each case's command flies it in full")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler (tcp://host:port) instead of the local pool; 'local': a Dask "
                        "LocalCluster of --workers processes on 127.0.0.1")
    p.add_argument("--seed", type=int, default=0,
                   help="sensor noise seed; with --random also the seed of the draw (default 0)")
    p.add_argument("--random", type=int, default=None, metavar="N",
                   help="Monte Carlo: N random cases (failure set, kind, severity, onset anywhere in the "
                        "mission) instead of the table; results stream to OUT/journal.jsonl and a rerun "
                        "with the same options resumes where it stopped")
    p.add_argument("--weights", default="1,1,1", metavar="W1,W2,W3",
                   help="--random: relative weights of failure sets of 1, 2, 3 thrusters (default 1,1,1)")
    p.add_argument("--kinds", default=",".join(KINDS), metavar="KINDS",
                   help=f"--random: fault kinds to draw from (default {','.join(KINDS)})")
    p.set_defaults(func=_run)


def _weights(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CampaignError(f"--weights: '{text}' is not three numbers") from None
    if len(values) != 3:
        raise CampaignError(f"--weights: three weights (1, 2, 3 thrusters), got '{text}'")
    return values[0], values[1], values[2]


@contextlib.contextmanager
def _executor(args: argparse.Namespace) -> Iterator[Any]:
    """The local pool, a Dask cluster at --scheduler, or (--scheduler local) a Dask LocalCluster."""
    from ground_station.sweep import open_executor

    if args.scheduler != "local":
        with open_executor(args.scheduler, args.workers) as executor:
            yield executor
        return
    from distributed import LocalCluster

    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster, \
            open_executor(cluster.scheduler_address, args.workers) as executor:
        yield executor


def _singles(text: str) -> list[int]:
    if text.strip().lower() in ("", "none"):
        return []
    try:
        values = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise CampaignError(f"--singles: '{text}' is not a list of thruster numbers") from None
    if any(not 1 <= v <= 8 for v in values):
        raise CampaignError(f"--singles: thrusters are 1..8, got '{text}'")
    return values


def _plan(args: argparse.Namespace) -> Path:
    if args.plan is not None:
        load_plan(args.plan)  # validated here, so a bad file is one message, not 26 failed runs
        return args.plan
    from ground_station.planner import PlanningError, PlanRequest, solve
    from ground_station.planner_io import plan_from_result

    try:
        xyz = [float(v) for v in args.target.split(",")]
    except ValueError:
        raise CampaignError(f"--target: '{args.target}' is not x,y,z") from None
    if len(xyz) != 3:
        raise CampaignError(f"--target: expected x,y,z, got '{args.target}'")
    target = np.zeros(12)
    target[:3] = xyz
    path = args.out / "plan.json"
    args.out.mkdir(parents=True, exist_ok=True)
    request = PlanRequest(criterion="stpp-min-consumption", x0=np.zeros(12), xT=target, c_t=2.0, p=2)
    try:
        result = solve(request)
        plan = plan_from_result(result, default_params(), note="campaign mission plan: STPP_2, cT = 2")
    except (PlanningError, PlanError) as exc:
        raise CampaignError(f"--target {args.target}: no mission plan ({exc})") from None
    save_plan(plan, path)
    return path


def _run(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    try:
        if not 0.0 <= args.frame_drop < 1.0:
            raise CampaignError(f"--frame-drop: must be in [0, 1), got {args.frame_drop}")
        if args.workers < 1:
            raise CampaignError(f"--workers: must be >= 1, got {args.workers}")
        fractions, sets, singles = parse_fractions(args.at), parse_sets(args.sets), _singles(args.singles)
        what = "planning the mission (STPP_2, cT = 2)" if args.plan is None else "reading the plan"
        with console.status(what):
            plan_path = _plan(args)
        plan = load_plan(plan_path)
    except (CampaignError, PlanError, OSError) as exc:
        console.print(f"[red]odin-gs campaign: {exc}[/red]")
        return 2
    try:
        if args.random is not None:
            draw = DrawOptions(seed=args.seed, set_weights=_weights(args.weights),
                               kinds=tuple(k.strip() for k in args.kinds.split(",") if k.strip()))
            cases = draw_cases(plan, args.random, draw)
        else:
            cases = default_cases(plan, fractions, sets, singles, args.kind)
    except CampaignError as exc:
        console.print(f"[red]odin-gs campaign: {exc}[/red]")
        return 2
    if not cases:
        console.print("[red]odin-gs campaign: no case to run (--singles and --sets are both empty)[/red]")
        return 2
    settings = CampaignSettings(plan_path=str(plan_path.resolve()), out=str(args.out.resolve()),
                                replanner=args.replanner, frame_drop=args.frame_drop,
                                tolerance=args.tolerance, seed=args.seed, artifacts=args.artifacts)
    console.print(f"{len(cases)} missions, plan {plan_path} ({plan.duration:.1f} s), "
                  f"{'Dask ' + args.scheduler if args.scheduler else f'{args.workers} local workers'}")
    journal: Journal | None = None
    todo = cases
    if args.random is not None:
        try:
            journal = Journal(args.out, settings, {"random": args.random, "weights": args.weights,
                                                   "kinds": args.kinds, "code": code_fingerprint()})
        except CampaignError as exc:
            console.print(f"[red]odin-gs campaign: {exc}[/red]")
            return 2
        if journal.skipped:
            console.print(f"[yellow]odin-gs campaign: {journal.path}: "
                          f"{describe_skipped(journal.skipped, 'those cases run again')}[/yellow]")
        todo = [c for c in cases if c.name not in journal.done]
        if len(todo) < len(cases):
            console.print(f"resuming {journal.path}: {len(cases) - len(todo)} of {len(cases)} cases done")
    done = [len(cases) - len(todo)]

    def progress(result: Any) -> None:
        if journal is not None:
            journal.record(result)  # on disk before anything else: a crash loses nothing finished
        done[0] += 1
        console.print(f"[{done[0]}/{len(cases)}] {result.case.name}: {result.verdict} "
                      f"({result.wall_s:.0f} s wall) {result.outcome[:80]}")

    with _executor(args) as executor:
        ran = run_campaign(todo, settings, executor, on_result=progress) if todo else []
    results = [journal.done[c.name] for c in cases] if journal is not None else ran
    doc = write_summary(results, settings, args.out)
    if journal is not None:
        stats = statistics(results, settings)
        doc["monte_carlo"] = stats
        (args.out / "campaign.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
        md = (args.out / "campaign.md").read_text(encoding="utf-8")
        (args.out / "campaign.md").write_text(statistics_markdown(stats) + "\n" + md, encoding="utf-8")
        plot_outcomes(results, args.out / "campaign.png")
        low, high = stats["safe_rate_ci95"]
        console.print(f"safe rate {100 * stats['safe_rate']:.1f} % "
                      f"(95 % CI {100 * low:.1f}–{100 * high:.1f} %)")
    else:
        console.print(summary_table(results))
    console.print(f"{doc['safe']}/{doc['cases']} safe; summary in {args.out / 'campaign.md'}")
    print(args.out / "campaign.json", file=sys.stdout)
    return 0 if doc["safe"] == doc["cases"] else 1
