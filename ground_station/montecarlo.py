"""Monte Carlo fault campaigns: random failure cases, a crash-safe journal, and their statistics.

:func:`draw_cases` draws N cases from a seed: the failure set (one, two or three thrusters, with
weights), each failure's kind (dead, stuck, weak, silent, phantom) and severity, and its onset,
uniform over the whole mission: the first failure at a vehicle time anywhere in dive, settle and
playback; a later one either at another vehicle time, during the FAULT_HOLD of the first
(``hold+x``) or during the replanned playback (``replan+x``). Case k depends only on (seed, k),
so a longer campaign with the same seed starts with the same cases.

:class:`Journal` appends one JSON line per finished case (flushed and fsync'ed): a campaign killed
halfway resumes with the cases not in it, and nothing finished is lost.

:func:`statistics` gives the safe rate with its 95 % Wilson interval, the outcome by fault kind
and by thruster, the detection-latency and final-error distributions and the worst cases, each
with the command that flies it again exactly; :func:`plot_outcomes` draws outcome against onset
time per thruster.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.campaign import CampaignCase, CampaignError, CampaignSettings, CaseResult
from ground_station.jsonl import SkippedLine, append_record, parse_line, read_records
from odin_fc.model import VehicleParams, default_params
from odin_fc.plan import Plan

KINDS = ("dead", "stuck", "weak", "silent", "phantom")
#: Vehicle seconds from START to playback in the pool and STPP missions (dive to 1.5 m + 5 s settle).
DIVE_AND_SETTLE_S = 17.4
JOURNAL = "journal.jsonl"
JOURNAL_FORMAT = "odin-campaign-journal"


@dataclass(frozen=True)
class DrawOptions:
    """How random cases are drawn."""

    seed: int = 0
    set_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)  # failure sets of 1, 2, 3 thrusters
    kinds: tuple[str, ...] = KINDS
    dive_and_settle: float = DIVE_AND_SETTLE_S

    def __post_init__(self) -> None:
        weights = self.set_weights
        if len(weights) != 3 or any(not (math.isfinite(w) and w >= 0) for w in weights) or sum(weights) <= 0:
            raise CampaignError(f"--weights: three weights >= 0 for 1, 2, 3 thrusters, got {weights}")
        unknown = set(self.kinds) - set(KINDS)
        if not self.kinds or unknown:
            raise CampaignError(f"--kinds: choose from {', '.join(KINDS)}, got {', '.join(self.kinds)}")


def _on_tick(seconds: float, period: float = 0.02) -> float:
    """Onsets on the control tick (20 ms), so the fault lands exactly at the drawn time."""
    return round(seconds / period) * period


def _severity(kind: str, thruster: int, rng: np.random.Generator, params: VehicleParams) -> str:
    """The ``=ARGS`` part of a fault spec."""
    if kind == "stuck":
        lo, hi = float(params.thrust_min[thruster - 1]), float(params.thrust_max[thruster - 1])
        return f"={rng.uniform(lo, hi):.2f}"
    if kind == "weak":
        return f"={rng.uniform(0.1, 0.9):.2f}"
    if kind == "phantom":
        return f"={rng.uniform(0.5, 1.0):.2f},{rng.uniform(-1.0, 1.0):.2f}"
    return ""


def draw_case(plan: Plan, k: int, options: DrawOptions, params: VehicleParams | None = None) -> CampaignCase:
    """Case ``k`` of the campaign with ``options.seed`` (independent of how many cases are drawn)."""
    params = params or default_params()
    rng = np.random.default_rng([options.seed, k])
    candidates = [i for i in range(1, 9) if i not in plan.failed]
    weights = np.asarray(options.set_weights, dtype=float)
    size = int(rng.choice([1, 2, 3], p=weights / weights.sum()))
    size = min(size, len(candidates))
    thrusters = sorted(int(i) for i in rng.choice(candidates, size=size, replace=False))
    span = options.dive_and_settle + plan.duration
    specs = []
    for n, thruster in enumerate(rng.permutation(thrusters)):
        kind = str(rng.choice(options.kinds))
        severity = _severity(kind, int(thruster), rng, params)
        where = 0 if n == 0 else int(rng.integers(3))
        if where == 0:
            when = f"t={_on_tick(rng.uniform(0.0, span)):.2f}"
        elif where == 1:
            when = f"hold+{_on_tick(rng.uniform(0.0, 8.0)):.2f}"
        else:
            when = f"replan+{_on_tick(rng.uniform(0.0, 0.5 * plan.duration)):.2f}"
        specs.append(f"{int(thruster)}:{kind}{severity}@{when}")
    label = "+".join(specs)
    return CampaignCase(f"R{k:05d} {label}", tuple(thrusters), 0.0, "random", tuple(specs),
                        seed=options.seed * 100_003 + k)


def draw_cases(plan: Plan, n: int, options: DrawOptions) -> list[CampaignCase]:
    """``n`` random cases (see the module text)."""
    if n < 1:
        raise CampaignError(f"--random: must be >= 1, got {n}")
    params = default_params()
    return [draw_case(plan, k, options, params) for k in range(n)]


def reproduce_command(case: CampaignCase, settings: CampaignSettings) -> str:
    """The ``odin-gs mission run`` command that flies ``case`` again, exactly."""
    seed = settings.seed if case.seed is None else case.seed
    parts = ["odin-gs", "mission", "run", settings.plan_path, "--seed", str(seed),
             "--end-hold", f"{settings.end_hold:g}", "--replanner", settings.replanner,
             "--tolerance", f"{settings.tolerance:g}"]
    if settings.frame_drop > 0:
        parts += ["--frame-drop", repr(settings.frame_drop)]
    parts += case.fault_args()
    return " ".join(parts)


# --- the journal --------------------------------------------------------------------------------


def _case_from_json(doc: dict[str, Any]) -> CampaignCase:
    if not isinstance(doc["name"], str) or not isinstance(doc["kind"], str):
        raise TypeError("case name and kind must be text")
    return CampaignCase(doc["name"], tuple(int(i) for i in doc["thrusters"]), float(doc["at"]), doc["kind"],
                        tuple(str(s) for s in doc.get("specs", ())), doc.get("seed"))


def result_from_json(doc: dict[str, Any]) -> CaseResult:
    """A :class:`CaseResult` back from its journal line (KeyError/TypeError/ValueError if it is not one)."""
    fields = {k: v for k, v in doc.items() if k in CaseResult.__dataclass_fields__ and k != "case"}
    fields["fault_onsets"] = [tuple(f) for f in fields.get("fault_onsets", [])]
    if not isinstance(fields.get("verdict"), str):
        raise TypeError("verdict must be text")
    return CaseResult(case=_case_from_json(doc["case"]), **fields)


def code_fingerprint() -> str:
    """SHA-256 (16 hex) of the installed odin code and data (the three packages' .py, .json, .dbc
    and .xml files): a journal resumed by other code would mix the results of two versions."""
    import hashlib
    import importlib.util

    digest = hashlib.sha256()
    for name in ("odin_fc", "ground_station", "sim_bridge"):
        # located, not imported: the ground station does not import the simulator
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(next(iter(spec.submodule_search_locations))).resolve()
        for path in sorted(root.rglob("*")):
            if path.suffix in (".py", ".json", ".dbc", ".xml") and "__pycache__" not in path.parts:
                digest.update(str(path.relative_to(root.parent)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


class Journal:
    """``journal.jsonl``: a header (the settings), then one line per finished case."""

    def __init__(self, out: Path, settings: CampaignSettings, header: dict[str, Any]) -> None:
        self.path = out / JOURNAL
        self.done: dict[str, CaseResult] = {}
        self.skipped: list[SkippedLine] = []  # unreadable lines found on resume
        head = {"format": JOURNAL_FORMAT, "settings": asdict(settings), **header}
        if self.path.exists():
            self._resume(head)
        else:
            out.mkdir(parents=True, exist_ok=True)
            self._append(head)

    def _resume(self, head: dict[str, Any]) -> None:
        raw = self.path.read_bytes().split(b"\n", 1)[0]
        try:
            first = parse_line(raw) if raw.strip() else {}
        except ValueError:
            first = {}
        if not isinstance(first, dict) or first.get("format") != JOURNAL_FORMAT:
            raise CampaignError(f"{self.path} is not a campaign journal: move it away or choose "
                                "another --out")
        if first.get("code") != head.get("code"):
            raise CampaignError(f"{self.path} was started by other code (fingerprint {first.get('code')}, "
                                f"this is {head.get('code')}): its results and new ones would mix two "
                                "versions; choose another --out")
        same = {k: first.get(k) for k in head} == head
        if not same:
            raise CampaignError(f"{self.path} belongs to a campaign with other settings: resume it with "
                                "the same options, or choose another --out")
        # A line cut short by a crash, or damaged, is not there: its case runs again (self.skipped
        # says which lines, for the user); every sound line is kept.
        records, self.skipped = read_records(self.path, result_from_json, first=2)
        for _, result in records:
            self.done[result.case.name] = result

    def _append(self, doc: dict[str, Any]) -> None:
        append_record(self.path, doc)

    def record(self, result: CaseResult) -> None:
        """Append one finished case (flushed to disk before returning)."""
        self.done[result.case.name] = result
        self._append(result.to_json())


# --- statistics ---------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _kinds_of(case: CampaignCase) -> list[tuple[int, str]]:
    out = []
    for text in case.specs:
        head = text.split("@", 1)[0]
        thruster, _, rest = head.partition(":")
        out.append((int(thruster), rest.split("=", 1)[0]))
    return out or [(i, case.kind) for i in case.thrusters]


def _percentiles(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    return {"n": float(a.size), "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _badness(r: CaseResult) -> tuple[int, float]:
    err = r.final_position_error_m if r.final_position_error_m is not None else math.inf
    return (0 if r.safe else 1, err if r.verdict not in ("surfaced",) else -1.0)


def statistics(results: Sequence[CaseResult], settings: CampaignSettings, worst: int = 10) -> dict[str, Any]:
    """The Monte Carlo summary (see the module text)."""
    n = len(results)
    safe = sum(r.safe for r in results)
    low, high = wilson_interval(safe, n)
    by_kind: dict[str, dict[str, int]] = {}
    by_thruster: dict[str, dict[str, int]] = {}
    for r in results:
        for thruster, kind in _kinds_of(r.case):
            by_kind.setdefault(kind, {}).setdefault(r.verdict, 0)
            by_kind[kind][r.verdict] += 1
            by_thruster.setdefault(str(thruster), {}).setdefault(r.verdict, 0)
            by_thruster[str(thruster)][r.verdict] += 1
    latencies = [d["latency_s"] for r in results for d in r.detections if d.get("latency_s") is not None]
    errors = [r.final_position_error_m for r in results
              if r.final_position_error_m is not None and r.verdict in ("reached", "missed")]
    ranked = sorted(results, key=_badness, reverse=True)[:worst]
    unsafe = [r for r in results if not r.safe]
    return {
        "unsafe": len(unsafe), "unsafe_unavoidable": sum(r.unavoidable for r in unsafe),
        "unsafe_cases": [{"case": r.case.name, "verdict": r.verdict, "unavoidable": r.unavoidable,
                          "physics": r.physics, "outcome": r.outcome,
                          "command": reproduce_command(r.case, settings)} for r in unsafe],
        "cases": n, "safe": safe, "safe_rate": safe / n if n else None, "safe_rate_ci95": [low, high],
        "verdicts": {v: sum(r.verdict == v for r in results) for v in sorted({r.verdict for r in results})},
        "by_kind": by_kind, "by_thruster": dict(sorted(by_thruster.items())),
        "detection_latency_s": _percentiles(latencies), "final_position_error_m": _percentiles(errors),
        "worst": [{"case": r.case.name, "verdict": r.verdict,
                   "final_position_error_m": r.final_position_error_m, "outcome": r.outcome,
                   "command": reproduce_command(r.case, settings)} for r in ranked],
    }


def statistics_markdown(stats: dict[str, Any]) -> str:
    """The summary as Markdown (campaign.md of a Monte Carlo campaign starts with it)."""
    low, high = stats["safe_rate_ci95"]
    lines = [f"**{stats['safe']}/{stats['cases']} safe** ({100 * (stats['safe_rate'] or 0):.1f} %, "
             f"95 % Wilson interval {100 * low:.1f}–{100 * high:.1f} %). Verdicts: "
             + ", ".join(f"{v} {c}" for v, c in stats["verdicts"].items()) + ".", ""]
    for title, key in (("fault kind", "by_kind"), ("thruster", "by_thruster")):
        verdicts = sorted({v for row in stats[key].values() for v in row})
        lines += [f"| {title} | " + " | ".join(verdicts) + " |", "|---|" + "---|" * len(verdicts)]
        lines += [f"| {name} | " + " | ".join(str(row.get(v, 0)) for v in verdicts) + " |"
                  for name, row in stats[key].items()]
        lines.append("")
    dists = (("detection latency", "detection_latency_s", 1000.0, "ms"),
             ("final position error (reached/missed)", "final_position_error_m", 1.0, "m"))
    for title, key, scale, unit in dists:
        d = stats[key]
        if d:
            lines.append(f"{title}: n {d['n']:.0f}, median {d['p50'] * scale:.3g} {unit}, "
                         f"p90 {d['p90'] * scale:.3g}, p99 {d['p99'] * scale:.3g}, "
                         f"max {d['max'] * scale:.3g} {unit}")
    lines += ["", f"Unsafe: {stats['unsafe']}, of which {stats['unsafe_unavoidable']} physically unavoidable "
              "(with the faults really injected the survivors cannot hold, and the vehicle sinks even at "
              "its best ascent, level or tilted); the others are defects:", ""]
    lines += [f"- {u['case']}: {u['verdict']} ({'unavoidable' if u['unavoidable'] else 'DEFECT'}: "
              f"{u['physics']}) {u['outcome'][:160]}: `{u['command']}`" for u in stats["unsafe_cases"]]
    lines += ["", "Worst cases (unsafe first, then the largest final error), each with the command that "
              "flies it again:", ""]
    lines += [f"- {w['case']}: {w['verdict']}, error {w['final_position_error_m']}: `{w['command']}`"
              for w in stats["worst"]]
    return "\n".join(lines) + "\n"


def plot_outcomes(results: Iterable[CaseResult], path: Path) -> Path:
    """Outcome against the true onset time, one row per thruster (each failure of each case)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"reached": "tab:green", "surfaced": "tab:blue", "missed": "tab:orange", "failed": "tab:red",
               "error": "black"}
    fig, ax = plt.subplots(figsize=(9, 4.5))
    seen: set[str] = set()
    for r in results:
        for t, thruster, _kind in r.fault_onsets:
            label = r.verdict if r.verdict not in seen else None
            seen.add(r.verdict)
            ax.scatter([t], [thruster], c=colours.get(r.verdict, "grey"), s=14, label=label, alpha=0.8)
    ax.set_xlabel("fault onset [s, vehicle time]")
    ax.set_ylabel("thruster")
    ax.set_yticks(range(1, 9))
    ax.set_title("Monte Carlo campaign: outcome by failure onset")
    if seen:
        ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
