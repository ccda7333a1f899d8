"""Fault campaigns: many SITL missions, each with thruster failures injected mid-plan, and a summary.

The default table (:func:`default_cases`): every single thruster dead at three moments of the
plan (25 %, 50 %, 75 % of its duration), plus failure sets of two and three thrusters at the
middle of the plan (default ``2,3``, the paper's experiment, still controllable, and ``1,2,3``,
which fails the §2.5 test: the vehicle must surface). Each case is one ``odin-gs mission run``
(:class:`~ground_station.mission.runner.MissionRunner`: its own SITL vehicle process, its own
ports and run folder), executed through the same executor path as the planner sweep
(:func:`ground_station.sweep.open_executor`: a local process pool or a Dask cluster).

Per case the summary has: detected (per failed thruster, latency from the true fault onset in the
simulator's truth), outcome (reached the target within the tolerance / surfaced safely / failed),
final position error against the mission target (truth), consumption (A·s, truth) and the
recovery's wall times. ``safe`` = reached or surfaced.
"""

from __future__ import annotations

import atexit
import csv
import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich.table import Table

from ground_station.mission.outlook import Outlook, outlook
from ground_station.mission.replan import DEFAULT_REPLANNER
from ground_station.planner_io import parse_thruster_sets
from ground_station.report.verdict import SAFE_VERDICTS
from odin_fc.model import default_params
from odin_fc.plan import Plan, load_plan
from odin_fc.protocol.faults import Anchor, FaultEvent, FaultSpec, parse_fault

#: Moments of the plan (fractions of its duration) at which single failures are injected.
DEFAULT_FRACTIONS = (0.25, 0.5, 0.75)
#: Multi-thruster failure sets injected at the middle of the plan.
DEFAULT_SETS: tuple[tuple[int, ...], ...] = ((2, 3), (1, 2, 3))


class CampaignError(ValueError):
    """Bad campaign settings (the message names the option)."""


@dataclass(frozen=True)
class CampaignCase:
    """One mission of the campaign: which thrusters fail when (seconds after playback start).

    ``specs`` (``--fault`` texts of ``mission run``, e.g. ``3:stuck=-1.2@t=31.5``, ``7:weak=0.4@hold+2``)
    override ``at``/``kind`` when given (Monte Carlo cases); ``seed`` overrides the campaign's noise seed.
    """

    name: str
    thrusters: tuple[int, ...]
    at: float
    kind: str = "dead"
    specs: tuple[str, ...] = ()
    seed: int | None = None

    def faults(self) -> list[FaultEvent]:
        """The simulator fault events of this case."""
        if self.specs:
            return [parse_fault(text, Anchor.PLAYBACK) for text in self.specs]
        spec = {"dead": FaultSpec.dead(), "silent": FaultSpec.silent()}[self.kind]
        return [FaultEvent(self.at, i, spec, Anchor.PLAYBACK) for i in self.thrusters]

    def fault_args(self) -> list[str]:
        """The faults as ``mission run`` options."""
        args = []
        for event in self.faults():
            args += ["--fault", event.describe() if event.anchor is not Anchor.TIME
                     else event.describe().replace("@", "@t=")]
        return args


@dataclass(frozen=True)
class CampaignSettings:
    """What every case shares."""

    plan_path: str
    out: str
    replanner: str = DEFAULT_REPLANNER
    frame_drop: float = 0.0
    tolerance: float = 0.5
    seed: int = 0
    end_hold: float = 2.0
    speedup: float | None = None
    artifacts: str = "lean"  # what each case's run folder keeps (MissionOptions.artifacts)


@dataclass
class CaseResult:
    """One row of the summary."""

    case: CampaignCase
    verdict: str  # reached / surfaced / missed / failed / error
    outcome: str = ""
    detections: list[dict[str, Any]] = field(default_factory=list)  # thruster, latency_s
    final_position_error_m: float | None = None
    final_depth_m: float | None = None
    consumption_As: float | None = None  # noqa: N815 (A·s, the unit)
    # Vehicle seconds (the lockstep clock): identical run to run, whatever the machine does.
    recovery_s: list[float] = field(default_factory=list)  # replan start to resume, per recovery
    replan_s: list[float] = field(default_factory=list)  # replan + upload, per resumed recovery
    # (vehicle s, thruster, kind) from the simulator's truth: when each fault really began
    fault_onsets: list[tuple[float, int, str]] = field(default_factory=list)
    wall_s: float = 0.0  # machine-dependent: kept in campaign.json only
    run_folder: str = ""
    # What the faults the simulator really applied leave the vehicle able to do (mission.outlook):
    # an unsafe case is a defect unless ``unavoidable``.
    physics: str = ""
    unavoidable: bool = False

    @property
    def safe(self) -> bool:
        """Reached the target or surfaced safely."""
        return self.verdict in SAFE_VERDICTS

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        doc = asdict(self)
        doc["case"] = asdict(self.case)
        doc["safe"] = self.safe
        return doc


def default_cases(plan: Plan, fractions: Sequence[float] = DEFAULT_FRACTIONS,
                  sets: Sequence[tuple[int, ...]] = DEFAULT_SETS, singles: Sequence[int] = range(1, 9),
                  kind: str = "dead") -> list[CampaignCase]:
    """The campaign table: singles × fractions of the plan, then the multi-thruster sets at 50 %."""
    cases = []
    for thruster in singles:
        if thruster in plan.failed:
            continue  # already failed in the plan: nothing to lose
        for f in fractions:
            at = round(f * plan.duration, 2)
            cases.append(CampaignCase(f"T{thruster}@{at:g}", (thruster,), at, kind))
    for group in sets:
        at = round(0.5 * plan.duration, 2)
        cases.append(CampaignCase(f"T{','.join(map(str, group))}@{at:g}", tuple(group), at, kind))
    return cases


def run_case(case: CampaignCase, settings: CampaignSettings) -> CaseResult:
    """Fly one case (in a worker process); never raises: a crash becomes an ``error`` row."""
    from ground_station.mission.runner import MissionOptions, MissionRunner

    began = time.monotonic()
    folder = Path(settings.out) / "runs" / case.name.replace(",", "-").replace("@", "_at_")
    try:
        plan = load_plan(Path(settings.plan_path))
        options = MissionOptions(
            plan_path=Path(settings.plan_path), plan=plan, out=folder, faults=case.faults(),
            speedup=settings.speedup, seed=settings.seed if case.seed is None else case.seed,
            end_hold=settings.end_hold,
            replanner=settings.replanner, frame_drop=settings.frame_drop, target_tolerance=settings.tolerance,
            artifacts=settings.artifacts,
        )
        replanner = _worker_replanner(settings.replanner, Path(settings.out))
        outcome = MissionRunner(options, replanner=replanner).run()
    except Exception:
        return CaseResult(case, "error", outcome=traceback.format_exc(limit=5),
                          wall_s=time.monotonic() - began, run_folder=str(folder))
    s = outcome.summary
    rec = s.get("recovery", {})
    onsets = [tuple(f) for f in s.get("fault_onsets", [])]
    physics = case_outlook(case, {int(f[1]) for f in onsets})
    detections = [{"thruster": d["thruster"], "latency_s": d["latency_s"]}
                  for d in rec.get("fault_detection", [])]
    return CaseResult(
        case=case, verdict=str(s.get("verdict", "failed")), outcome=outcome.outcome.splitlines()[0],
        detections=detections, final_position_error_m=s.get("final_position_error_m"),
        final_depth_m=s.get("final_depth_m"), consumption_As=s.get("consumption_total_As"),
        recovery_s=[r["total_s"] for r in s.get("recoveries", []) if r.get("total_s") is not None],
        replan_s=[r["replan_s"] + (r.get("upload_s") or 0.0) for r in s.get("recoveries", [])
                  if r.get("replan_s") is not None and r.get("resumed")],
        fault_onsets=onsets, wall_s=time.monotonic() - began, run_folder=str(folder),
        physics=physics.describe(), unavoidable=physics.unavoidable,
    )


def case_outlook(case: CampaignCase, applied: set[int]) -> Outlook:
    """The outlook (hold test, best ascent) with the faults of ``case`` that really happened (a
    fault anchored to a hold or a replan that never came is not applied)."""
    faults = [(e.thruster, e.spec) for e in case.faults() if e.spec is not None and e.thruster in applied]
    return outlook(default_params(), faults)


_REPLANNERS: dict[str, Any] = {}


def _worker_replanner(name: str, out: Path) -> Any:
    """This worker process's replanner process, started (and its NLP compiled) once for all its
    cases rather than once a case; it is stateless between requests, so a case flies the same
    whatever ran before it (tests/test_campaign.py compares by hash). Stopped when the worker exits;
    its log is ``replanner-<worker pid>.log`` in the campaign folder."""
    from ground_station.mission.replan_service import ReplanService

    key = f"{name} {out}"
    service = _REPLANNERS.get(key)
    if service is None or service.dead():
        out.mkdir(parents=True, exist_ok=True)
        service = _REPLANNERS[key] = ReplanService(name, out / f"replanner-{os.getpid()}.log")
        atexit.register(service.close)
    return service


def run_campaign(cases: Sequence[CampaignCase], settings: CampaignSettings, executor: Any,
                 on_result: Callable[[CaseResult], None] | None = None) -> list[CaseResult]:
    """Submit every case to ``executor`` (concurrent.futures interface); results in table order."""
    futures = {executor.submit(run_case, case, settings): k for k, case in enumerate(cases)}
    results: list[CaseResult | None] = [None] * len(cases)
    for future in as_completed(futures):
        k = futures[future]
        try:
            result = future.result()
        except Exception as exc:  # the worker itself died
            result = CaseResult(cases[k], "error", outcome=f"worker failed: {exc!r}")
        results[k] = result
        if on_result is not None:
            on_result(result)
    return [r for r in results if r is not None]


# --- outputs ------------------------------------------------------------------------------------


def _detected_text(r: CaseResult) -> str:
    if not r.detections:
        return "—"
    parts = []
    for d in r.detections:
        lat = d.get("latency_s")
        if lat is not None:
            parts.append(f"T{d['thruster']} {lat * 1000:.0f} ms")
        else:  # after a failsafe the vehicle is disarmed: a later failure is neither seen nor needed
            parts.append(f"T{d['thruster']} not seen" + (" (surfacing)" if r.verdict == "surfaced" else ""))
    return ", ".join(parts)


def _onsets_text(r: CaseResult) -> str:
    return ", ".join(f"T{i} {t:.2f}" for t, i, _kind in r.fault_onsets) or "—"


def _md_row(r: CaseResult) -> str:
    recovery = ", ".join(f"{s:.2f}" for s in r.recovery_s) or "—"
    replan = ", ".join(f"{s:.2f}" for s in r.replan_s) or "—"
    return (f"| {r.case.name} | {_detected_text(r)} | {r.verdict} | {_num(r.final_position_error_m, '.3f')} "
            f"| {_num(r.final_depth_m, '.2f')} | {_num(r.consumption_As, '.1f')} | {replan} | {recovery} "
            f"| {'yes' if r.safe else 'NO'} | {_onsets_text(r)} | {r.physics or '—'} |")


def _num(value: float | None, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def summary_table(results: Sequence[CaseResult]) -> Table:
    """The campaign summary as a rich table."""
    table = Table(title="ODIN fault campaign")
    for col in ("case", "detected (latency)", "outcome", "pos. error [m]", "depth [m]", "A·s",
                "replan+upload [s]", "safe"):
        table.add_column(col)
    for r in results:
        table.add_row(r.case.name, _detected_text(r), r.verdict, _num(r.final_position_error_m, ".3f"),
                      _num(r.final_depth_m, ".2f"), _num(r.consumption_As, ".1f"),
                      ", ".join(f"{s:.2f}" for s in r.replan_s) or "—", "yes" if r.safe else "NO")
    return table


def write_summary(results: Sequence[CaseResult], settings: CampaignSettings, out: Path) -> dict[str, Any]:
    """campaign.json, campaign.csv and campaign.md in ``out``; returns the JSON document."""
    out.mkdir(parents=True, exist_ok=True)
    latencies = [d["latency_s"] for r in results for d in r.detections if d.get("latency_s") is not None]
    doc = {
        "format": "odin-campaign", "version": 1, "settings": asdict(settings),
        "cases": len(results), "safe": sum(r.safe for r in results),
        "verdicts": {v: sum(r.verdict == v for r in results) for v in sorted({r.verdict for r in results})},
        "detection_latency_s": {"max": max(latencies), "mean": sum(latencies) / len(latencies)}
        if latencies else None,
        "results": [r.to_json() for r in results],
    }
    (out / "campaign.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    with open(out / "campaign.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["case", "thrusters", "at_s", "detected", "verdict", "safe", "final_position_error_m",
                    "final_depth_m", "consumption_As", "recovery_s", "replan_s", "fault_onsets", "outcome"])
        for r in results:
            w.writerow([r.case.name, ",".join(map(str, r.case.thrusters)), r.case.at, _detected_text(r),
                        r.verdict, r.safe, r.final_position_error_m, r.final_depth_m, r.consumption_As,
                        ";".join(f"{s:.3f}" for s in r.recovery_s),
                        ";".join(f"{s:.3f}" for s in r.replan_s),
                        ";".join(f"T{i} {k}@{t:.2f}" for t, i, k in r.fault_onsets), r.outcome])
    lines = ["| case | detected (latency) | outcome | final pos. error [m] | final depth [m] | "
             "consumption [A·s] | replan+upload [s] | replan to resume [s] | safe | onset [s, vehicle] | "
             "physics of the true faults |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_md_row(r) for r in results]
    (out / "campaign.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    return doc


def parse_sets(text: str) -> list[tuple[int, ...]]:
    """``"2,3;1,2,3"`` → [(2, 3), (1, 2, 3)]; ``""``/``none`` → [] (no multi-thruster cases)."""
    if text.strip().lower() in ("", "none"):
        return []
    try:
        return parse_thruster_sets(text, "--sets", allow_empty=False)
    except ValueError as exc:
        raise CampaignError(str(exc)) from None


def parse_fractions(text: str) -> list[float]:
    """``"0.25,0.5,0.75"`` → floats in (0, 1)."""
    try:
        values = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise CampaignError(f"--at: '{text}' is not a list of numbers") from None
    if not values or any(not 0.0 < v < 1.0 for v in values):
        raise CampaignError(f"--at: fractions of the plan must be in (0, 1), got '{text}'")
    return values
