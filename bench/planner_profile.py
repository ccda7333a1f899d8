"""Where a planner solve spends its time: the stages of a ``PlanResult`` grouped into phases.

Used by ``bench_planner.py`` and ``bench_replan.py`` to print, for each speed target, the measured
profile of what limits it. Every IPOPT run records its wall and CPU seconds and the CPU of the NLP
function evaluations (CasADi's ``t_proc_nlp_*``); the rest of a run's CPU is IPOPT itself, mostly
the MUMPS factorisations. What no stage accounts for (building or loading the NLP, worker
start-up, the conversion into a plan) is its own row, from the process and worker CPU totals.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

#: Trailing per-run detail of a stage name that one phase groups (start number, scale, radius, T).
_DETAIL = re.compile(r"\s+(\d+/\d+|scale \S+|radius \S+|T = \S+ s)$")


def phase_of(stage: str) -> str:
    """A stage's phase: its name without the per-run detail ("coarse start 3/8" -> "coarse start")."""
    return _DETAIL.sub("", stage)


@dataclass
class Phase:
    """IPOPT runs (or the re-simulation) of one phase of a solve, summed."""

    name: str
    runs: int = 0
    iterations: int = 0
    wall: float = 0.0  # sum of the runs' wall seconds (runs in parallel workers overlap)
    cpu: float = 0.0
    eval_cpu: float = 0.0
    in_workers: bool = False

    @property
    def solver_cpu(self) -> float:
        """CPU inside IPOPT but outside the function evaluations (linear algebra, mostly MUMPS)."""
        return max(self.cpu - self.eval_cpu, 0.0)

    @property
    def ms_per_iteration(self) -> float | None:
        return 1e3 * self.cpu / self.iterations if self.iterations else None

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Phase:
        """The phase :meth:`as_dict` wrote."""
        return cls(d["phase"], d["runs"], d["iterations"], d["wall_s"], d["cpu_s"], d["eval_cpu_s"],
                   d["in_workers"])

    def as_dict(self) -> dict[str, Any]:
        return {"phase": self.name, "runs": self.runs, "iterations": self.iterations, "wall_s": self.wall,
                "cpu_s": self.cpu, "eval_cpu_s": self.eval_cpu, "solver_cpu_s": self.solver_cpu,
                "ms_per_iteration": self.ms_per_iteration, "in_workers": self.in_workers}


def phases(stages: list[dict], cpu_total: float | None = None) -> list[Phase]:
    """The stages with a CPU record grouped by phase, in first-seen order.

    ``cpu_total`` (the CPU of the process and its workers over the whole solve) adds a row "outside
    the IPOPT runs" with what the stages do not account for.
    """
    out: dict[str, Phase] = {}
    for s in stages:
        if "cpu" not in s:
            continue
        ph = out.setdefault(phase_of(str(s["stage"])), Phase(phase_of(str(s["stage"]))))
        ph.runs += 1
        ph.iterations += int(s.get("iterations", 0) or 0)
        ph.wall += float(s.get("seconds", 0.0) or 0.0)
        ph.cpu += float(s["cpu"])
        ph.eval_cpu += float(s.get("eval_cpu", 0.0) or 0.0)
        ph.in_workers = ph.in_workers or int(s.get("workers", 1) or 1) > 1
    rows = list(out.values())
    if cpu_total is not None:
        rest = cpu_total - sum(p.cpu for p in rows)
        rows.append(Phase("outside IPOPT (NLP build/load, workers, plan)", cpu=max(rest, 0.0)))
    return rows


def limit(rows: list[Phase]) -> str:
    """One sentence: the phase with the most CPU, its share, and what inside it costs."""
    total = sum(p.cpu for p in rows)
    if total <= 0:
        return "no CPU recorded"
    top = max(rows, key=lambda p: p.cpu)
    text = f"limited by {top.name}: {top.cpu:.2f} s CPU, {top.cpu / total:.0%} of {total:.2f} s"
    if top.iterations:
        text += (f"; {top.runs} run(s), {top.iterations} IPOPT iterations × {top.ms_per_iteration:.1f} ms"
                 f", {top.solver_cpu / top.cpu:.0%} of it inside IPOPT/MUMPS (linear algebra), "
                 f"{top.eval_cpu / top.cpu:.0%} in the NLP's function evaluations")
    if top.in_workers:
        text += "; runs in the parallel workers"
    return text


def table(rows: list[Phase], indent: str = "    ") -> str:
    """The phases as aligned text lines."""
    lines = [f"{indent}{'phase':58} {'runs':>4} {'iters':>6} {'wall s':>7} {'cpu s':>7} {'eval s':>7} "
             f"{'ipopt s':>7} {'ms/it':>6}"]
    for p in rows:
        ms = "-" if p.ms_per_iteration is None else f"{p.ms_per_iteration:.1f}"
        name = p.name + (" [workers]" if p.in_workers else "")
        lines.append(f"{indent}{name[:58]:58} {p.runs:4d} {p.iterations:6d} {p.wall:7.2f} {p.cpu:7.2f} "
                     f"{p.eval_cpu:7.2f} {p.solver_cpu:7.2f} {ms:>6}")
    return "\n".join(lines)
