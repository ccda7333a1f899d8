"""Vehicle side of a plan upload: the MAVLink mission protocol, receiving ODIN_PLAN_ITEM knots.

MISSION_COUNT starts a transfer; the vehicle asks for each knot with MISSION_REQUEST_INT and
collects the ODIN_PLAN_ITEM answers. The common.xml we build on has no MISSION_COUNT.opaque_id, so
the plan identity comes with the items: the transfer keeps to the ``plan_id`` of the first item it
gets (items of another plan are ignored) and the completed content must hash to it.

Up to ``window`` requests are kept outstanding (the ground answers each request on its own, so
this is the same protocol, only pipelined: a 200-knot upload then needs a handful of control
ticks, not 200). A request that gets no answer within ``item_timeout`` (250 ms) is sent again.
The transfer fails when no new knot has arrived for ``(max_retries + 1) * item_timeout``
(5 retries, 1.5 s): the retry budget is spent on stalls, not per knot, so an upload over a lossy
link that keeps making progress completes. Nothing here touches the stored plan; the caller
validates and stores the completed content.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from odin_fc.model.params import N_THRUSTERS
from odin_fc.plan.format import MAX_KNOTS
from odin_fc.protocol.mavlink.plan_items import CRITERION_NAMES, PLAN_MISSION_TYPE, WirePlan, failed_from_mask


class UploadError(Exception):
    """A transfer ended without a usable plan; ``result`` is the MAV_MISSION_RESULT to send."""

    def __init__(self, result: int, reason: str) -> None:
        super().__init__(reason)
        self.result = result
        self.reason = reason


@dataclass
class _Transfer:
    system: int
    component: int
    count: int
    last_progress: float
    plan_id: int | None = None  # from the first item received
    items: dict[int, Any] = field(default_factory=dict)
    requested: dict[int, float] = field(default_factory=dict)  # seq -> time of the last request
    next_seq: int = 0  # lowest seq never requested yet


class PlanReceiver:
    """One plan upload at a time; driven by the link's message handlers and :meth:`tick`."""

    def __init__(
        self,
        mav: Any,
        clock: Callable[[], float],
        results: Any,
        window: int = 64,
        item_timeout: float = 0.25,
        max_retries: int = 5,
    ) -> None:
        self._mav = mav  # the link's sending MAVLink object (generated dialect)
        self._clock = clock
        self._res = results  # the dialect module, for the MAV_MISSION_* constants
        self.window = max(1, window)
        self.item_timeout = item_timeout
        self.max_retries = max_retries
        self._transfer: _Transfer | None = None

    @property
    def active(self) -> bool:
        """True while a transfer is in progress."""
        return self._transfer is not None

    def partner(self) -> tuple[int, int] | None:
        """(system, component) of the ground station uploading, if any."""
        t = self._transfer
        return None if t is None else (t.system, t.component)

    @property
    def plan_id(self) -> int | None:
        """Plan identity of the running transfer, once its first item arrived (None before)."""
        return None if self._transfer is None else self._transfer.plan_id

    @property
    def count(self) -> int | None:
        """Knot count of the running transfer."""
        return None if self._transfer is None else self._transfer.count

    def start(self, system: int, component: int, count: int) -> None:
        """Handle MISSION_COUNT: begin a transfer (a repeat of the running one just re-requests)."""
        if count < 2:
            raise UploadError(self._res.MAV_MISSION_INVALID,
                              f"plan upload: count {count}, a plan needs >= 2 knots")
        if count > MAX_KNOTS:
            raise UploadError(self._res.MAV_MISSION_NO_SPACE,
                              f"plan upload: {count} knots > limit {MAX_KNOTS}")
        now = self._clock()
        t = self._transfer
        if t is not None and (t.system, t.component, t.count) == (system, component, count):
            # The ground re-sent MISSION_COUNT because it heard nothing: ask again for what is missing.
            for seq in list(t.requested):
                self._request(t, seq, now)
            return
        self._transfer = _Transfer(system, component, count, last_progress=now)
        self._fill_window(self._transfer, now)

    def cancel(self) -> None:
        """Drop the transfer (ground cancelled, or a new one replaced it)."""
        self._transfer = None

    def on_item(self, msg: Any, system: int, component: int) -> WirePlan | None:
        """Handle ODIN_PLAN_ITEM; return the complete content once the last missing knot is in."""
        t = self._transfer
        if t is None or (system, component) != (t.system, t.component):
            return None
        if msg.mission_type != PLAN_MISSION_TYPE:
            return None
        if t.plan_id is None:
            if msg.plan_id == 0:
                self._transfer = None
                raise UploadError(self._res.MAV_MISSION_INVALID,
                                  "plan upload: plan_id 0 (must be the plan identity)")
            t.plan_id = int(msg.plan_id)
        elif msg.plan_id != t.plan_id:
            return None  # a late item of an earlier transfer
        seq = int(msg.seq)
        if not 0 <= seq < t.count or seq in t.items:
            return None
        now = self._clock()
        t.items[seq] = msg
        t.requested.pop(seq, None)
        t.last_progress = now
        self._fill_window(t, now)
        if len(t.items) < t.count:
            return None
        self._transfer = None
        return self._assemble(t)

    def tick(self) -> None:
        """Re-request knots whose answer is overdue; raise :class:`UploadError` when the link stalled."""
        t = self._transfer
        if t is None:
            return
        now = self._clock()
        if now - t.last_progress > (self.max_retries + 1) * self.item_timeout:
            self._transfer = None
            raise UploadError(
                self._res.MAV_MISSION_OPERATION_CANCELLED,
                f"plan upload timed out with {len(t.items)}/{t.count} knots",
            )
        for seq, asked in list(t.requested.items()):
            if now - asked >= self.item_timeout:
                self._request(t, seq, now)

    # --- internals -------------------------------------------------------------------------------

    def _fill_window(self, t: _Transfer, now: float) -> None:
        while len(t.requested) < self.window and t.next_seq < t.count:
            if t.next_seq not in t.items:
                self._request(t, t.next_seq, now)
            t.next_seq += 1

    def _request(self, t: _Transfer, seq: int, now: float) -> None:
        t.requested[seq] = now
        self._mav.mission_request_int_send(t.system, t.component, seq, PLAN_MISSION_TYPE)

    def _assemble(self, t: _Transfer) -> WirePlan:
        items = [t.items[i] for i in range(t.count)]
        first = items[0]
        meta = (first.failed_mask, first.criterion, first.params_hash)
        for it in items[1:]:
            if (it.failed_mask, it.criterion, it.params_hash) != meta:
                raise UploadError(
                    self._res.MAV_MISSION_INVALID,
                    f"plan item {it.seq}: failed_mask/criterion/params_hash differ from item 0",
                )
        if first.criterion not in CRITERION_NAMES:
            raise UploadError(self._res.MAV_MISSION_INVALID,
                              f"plan item: unknown criterion {first.criterion}")
        if first.failed_mask >> N_THRUSTERS:
            raise UploadError(self._res.MAV_MISSION_INVALID,
                              f"plan item: bad failed_mask {first.failed_mask:#x}")
        times = np.array([it.time for it in items], dtype=np.float32).astype(np.float64)
        thrusts = np.array([list(it.thrust) for it in items], dtype=np.float32).astype(np.float64)
        wire = WirePlan(times, thrusts, failed_from_mask(first.failed_mask), CRITERION_NAMES[first.criterion],
                        int(first.params_hash))
        if wire.plan_id != t.plan_id:
            raise UploadError(
                self._res.MAV_MISSION_INVALID,
                f"plan upload: content hashes to {wire.plan_id:#010x}, items say {t.plan_id:#010x}",
            )
        return wire
