"""The vehicle's plan store: the one validated plan the executor may fly, kept across restarts.

A new plan replaces the old one only once it is complete and valid; the file is written
atomically with a checksum (``odin_fc.plan.save_plan``), so a crash or power loss leaves either
the old or the new plan on disk, never a mix.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from odin_fc.model.params import VehicleParams, default_params
from odin_fc.plan import Plan, PlanError, load_plan, save_plan, validate_plan

log = logging.getLogger(__name__)


class PlanStore:
    """Implements :class:`odin_fc.ground_link.PlanSource`; ``path=None`` keeps the plan in memory only."""

    def __init__(self, path: str | Path | None = None, params: VehicleParams | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.params = params or default_params()
        self._plan: Plan | None = None
        #: Why the stored file could not be loaded at start-up ("" if it loaded or did not exist).
        self.load_error = ""
        if self.path is not None and self.path.exists():
            try:
                self._plan = load_plan(self.path, self.params)
            except PlanError as exc:
                # A corrupt or foreign file must not be flown; start without a plan and say why.
                self.load_error = str(exc)
                log.error("stored plan not loaded: %s", exc)

    def current(self) -> Plan | None:
        """The stored, validated plan, or None."""
        return self._plan

    def replace(self, plan: Plan) -> None:
        """Validate, persist atomically, then make ``plan`` current; on any error nothing changes."""
        validate_plan(plan, self.params)
        if self.path is not None:
            save_plan(plan, self.path, self.params)
        self._plan = plan

    def replace_in_background(self, plan: Plan) -> PendingSave:
        """Validate now (PlanError at once), persist in a thread, make ``plan`` current once it is on disk.

        Writing a 10 000-knot plan takes ~0.4 s; the control loop must not stall that long, so the
        caller polls :meth:`PendingSave.done` and only then reports success.
        """
        validate_plan(plan, self.params)
        return PendingSave(self, plan)

    def _commit(self, plan: Plan) -> None:
        if self.path is not None:
            save_plan(plan, self.path, self.params)
        self._plan = plan  # one reference assignment: the executor sees the old or the new plan


class PendingSave:
    """A plan being written by :meth:`PlanStore.replace_in_background`."""

    def __init__(self, store: PlanStore, plan: Plan) -> None:
        self.plan = plan
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(store,), name="plan-save", daemon=True)
        self._thread.start()

    def _run(self, store: PlanStore) -> None:
        try:
            store._commit(self.plan)
        except BaseException as exc:  # reported to the uploader by the link
            self.error = exc

    def done(self) -> bool:
        """True once the plan is stored (or the write failed: see :attr:`error`)."""
        return not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        """Block until :meth:`done`."""
        self._thread.join(timeout)
