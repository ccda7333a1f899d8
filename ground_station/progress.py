"""Live display of a running solve (rich), and the summary table printed when it ends.

The planner calls a ``progress(dict)`` callback with keys such as ``stage``, ``iteration``,
``objective`` and ``inf_pr`` (IPOPT's primal infeasibility). :class:`SolveProgress` is such a
callback: it keeps the latest values and shows them in a one-table live view, refreshed a few
times a second so that a fast solver callback never slows the solve down with terminal output.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from types import TracebackType
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from odin_fc.plan import Plan


def _fmt(value: Any, spec: str = ".6g") -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return format(value, spec) if math.isfinite(value) else str(value)
    return str(value)


class SolveProgress:
    """A ``progress`` callback for :func:`ground_station.planner.solve` that renders with rich.

    Use as a context manager; with ``enabled=False`` it only records the values (for quiet runs
    and tests).
    """

    def __init__(self, title: str, console: Console | None = None, enabled: bool = True) -> None:
        self.title = title
        self.console = console or Console(stderr=True)
        self.enabled = enabled
        self.latest: dict[str, Any] = {}
        self.stages: list[str] = []
        self.updates = 0
        self._start = time.monotonic()
        self._live: Live | None = None

    def __call__(self, info: Mapping[str, Any]) -> None:
        """Record one progress report from the solver."""
        self.updates += 1
        stage = info.get("stage")
        new_stage = stage is not None and (not self.stages or self.stages[-1] != str(stage))
        if new_stage:
            self.stages.append(str(stage))
        self.latest.update(info)
        if new_stage and self.enabled and not self.console.is_terminal:
            # Logs and CI have no live display: one line per stage keeps them readable.
            self.console.print(f"[{time.monotonic() - self._start:7.1f} s] {stage}", highlight=False)
        if self._live is not None:
            # Live refreshes on its own timer; handing it a new renderable is cheap.
            self._live.update(self._render())

    def _render(self) -> Table:
        table = Table(title=self.title, show_header=True, header_style="bold", expand=False)
        for col in ("stage", "iteration", "objective", "inf_pr", "elapsed"):
            table.add_column(col, justify="left" if col == "stage" else "right")
        info = self.latest
        table.add_row(
            _fmt(info.get("stage", "starting")),
            _fmt(info.get("iteration")),
            _fmt(info.get("objective")),
            _fmt(info.get("inf_pr"), ".2e"),
            f"{time.monotonic() - self._start:.1f} s",
        )
        return table

    def __enter__(self) -> SolveProgress:
        self._start = time.monotonic()
        if self.enabled and self.console.is_terminal:
            self._live = Live(self._render(), console=self.console, refresh_per_second=4, transient=True)
            self._live.__enter__()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._live is not None:
            self._live.__exit__(exc_type, exc, tb)
            self._live = None


def result_table(result: Any, title: str = "Solve summary") -> Table:
    """Summary of a planner result: status, T, consumption, final error, solver effort, stages."""
    req = result.request
    table = Table(title=title, show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    table.add_row("criterion", str(req.criterion))
    table.add_row("failed thrusters", ", ".join(map(str, req.failed)) or "none")
    if req.c_t is not None:
        table.add_row("cT", _fmt(float(req.c_t)))
    table.add_row("grid N", str(req.n_intervals))
    if str(req.criterion).startswith("stpp"):
        table.add_row("p (switching times)", str(req.p))
    status = Text(str(result.status), style="green" if result.success else "bold red")
    table.add_row("status", status)
    table.add_row("success", "yes" if result.success else "NO")
    table.add_row("duration T", f"{_fmt(float(result.duration), '.4f')} s")
    table.add_row("consumption", f"{_fmt(float(result.consumption), '.4f')} A·s")
    table.add_row("final state error", _fmt(float(result.final_state_error), ".3e"))
    table.add_row("iterations", str(result.iterations))
    table.add_row("solve time", f"{float(result.solve_time):.2f} s")
    table.add_row("variables", str(result.n_variables))
    stages = getattr(result, "stages", None) or []
    if stages:
        table.add_row("stages", str(len(stages)))
    return table


def plan_table(plan: Plan, title: str = "Plan") -> Table:
    """Summary of a plan file's metadata (what ``odin-gs plan show`` prints)."""
    table = Table(title=title, show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    table.add_row("criterion", plan.criterion)
    table.add_row("failed thrusters", ", ".join(map(str, plan.failed)) or "none")
    table.add_row("duration T", f"{plan.duration:.4f} s")
    if plan.c_t is not None:
        table.add_row("cT", _fmt(plan.c_t))
    if plan.p is not None:
        table.add_row("p (switching times)", str(plan.p))
    if plan.junction is not None:
        table.add_row("junction", f"{plan.junction:g} s")
    table.add_row("knots", str(plan.n_knots))
    table.add_row("x0", " ".join(f"{v:g}" for v in plan.x0))
    table.add_row("xT", " ".join(f"{v:g}" for v in plan.xT))
    cons = plan.predicted_consumption
    table.add_row("predicted consumption", "-" if cons is None else f"{cons:.4f} A·s")
    err = plan.predicted_final_error
    table.add_row("predicted final error", "-" if err is None else f"{err:.3e}")
    table.add_row("trajectory samples", str(plan.predicted_times.shape[0]))
    s = plan.solver
    table.add_row(
        "solver",
        f"{s.name} {s.status} ({'success' if s.success else 'NOT a success'}), "
        f"{s.iterations} it, {s.solve_time:.1f} s, {s.n_variables} variables",
    )
    table.add_row("vehicle params", plan.params_sha256[:16] + "…" if plan.params_sha256 else "-")
    table.add_row("plan id", f"0x{plan.plan_id:08x}")
    if plan.created:
        table.add_row("created", plan.created)
    if plan.note:
        table.add_row("note", plan.note)
    return table


def knots_table(plan: Plan, max_rows: int = 40) -> Group:
    """The knots (t, γ1..γ8); long plans show the first and last rows only."""
    table = Table(title=f"Knots ({plan.n_knots})", show_header=True, header_style="bold")
    table.add_column("k", justify="right")
    table.add_column("t [s]", justify="right")
    for i in range(plan.knot_thrusts.shape[1]):
        table.add_column(f"γ{i + 1} [N]", justify="right")
    k = plan.n_knots
    rows = list(range(k)) if k <= max_rows else [*range(max_rows // 2), -1, *range(k - max_rows // 2, k)]
    for i in rows:
        if i < 0:
            table.add_row("…", *([""] * (1 + plan.knot_thrusts.shape[1])))
            continue
        table.add_row(str(i), f"{plan.knot_times[i]:.4f}", *(f"{g:.3f}" for g in plan.knot_thrusts[i]))
    return Group(table)
