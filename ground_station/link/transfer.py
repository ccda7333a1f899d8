"""Plan upload and download over the MAVLink mission protocol (ground side).

Upload: MISSION_COUNT → the vehicle requests each knot (MISSION_REQUEST_INT) → ODIN_PLAN_ITEM
(each carries the plan identity of the float32 knots) → … → MISSION_ACK, followed at once by
ODIN_PLAN_STATUS naming the plan now on board (pymavlink's common.xml has no
MISSION_ACK.opaque_id): the upload succeeded when that status says ACCEPTED with our identity.
The ground answers every request it gets, in any order and as often as asked; when it hears
nothing for 1.5 s it sends MISSION_COUNT again (5 retries); only requests for knots of the plan
count as hearing the vehicle, and one attempt never outlasts :func:`attempt_deadline`, so a
broken vehicle that keeps asking (or acknowledges another plan) cannot hold it. A transfer the
vehicle gave up on (lossy link) is started again, up to ``attempts`` times; the vehicle keeps its
old plan until a complete, valid one is in, so a retry is always safe.

Download: MISSION_REQUEST_LIST → MISSION_COUNT (+ ODIN_PLAN_STATUS with the identity) →
MISSION_REQUEST_INT for each knot (pipelined, 250 ms re-requests) → MISSION_ACK. The items carry
the identity too; the downloaded content must hash to it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ground_station.link.connection import GroundConnection, LinkError
from odin_fc.model.params import VehicleParams, default_params
from odin_fc.plan import Plan, PlanError, validate_plan
from odin_fc.protocol.mavlink.plan_items import (
    CRITERION_CODES,
    CRITERION_NAMES,
    PLAN_MISSION_TYPE,
    WirePlan,
    failed_from_mask,
    plan_from_wire,
    wire_plan,
)

OVERALL_TIMEOUT = 1.5
ITEM_TIMEOUT = 0.25
MAX_RETRIES = 5
DOWNLOAD_WINDOW = 64
#: A download gives up after this many item timeouts without any new item (3 s). With 30 % loss
#: each way one request/answer gets through with p = 0.49, so a knot that is still missing at
#: the end fails 6 retries in a row with p ≈ 1.8 % (seen in CI with 6) and 12 with p ≈ 3·10⁻⁴.
DOWNLOAD_STALL_RETRIES = 12


class PlanRejectedError(LinkError):
    """The vehicle answered the upload with an error result (it kept its previous plan)."""

    def __init__(self, result: int, name: str, reason: str) -> None:
        super().__init__(f"vehicle rejected the plan: {name}" + (f" ({reason})" if reason else ""))
        self.result = result
        self.result_name = name
        self.reason = reason


@dataclass(frozen=True)
class UploadResult:
    """What an upload achieved."""

    plan_id: int
    n_knots: int
    seconds: float
    attempts: int
    items_sent: int  # including resends


def prepare_upload(plan: Plan, params: VehicleParams | None = None) -> WirePlan:
    """The float32 content to send, validated as the vehicle will validate it (PlanError if not)."""
    wire = wire_plan(plan)
    local = plan_from_wire(wire, params or default_params())
    if plan.thrust_bounds is not None:
        # The bounds do not travel: the vehicle checks the knots against its own identification.
        lo, hi = plan.thrust_bounds
        slack = 1e-5 * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))  # float32 rounding
        par = params or default_params()
        local = replace(local, thrust_bounds=(np.maximum(np.asarray(lo) - slack, par.thrust_min),
                                              np.minimum(np.asarray(hi) + slack, par.thrust_max)))
    try:
        validate_plan(local, params, check_params_hash=False)
    except PlanError as exc:
        raise PlanError(f"after rounding to float32 for MAVLink: {exc}") from exc
    return wire


def attempt_deadline(n_knots: int, retries: int = MAX_RETRIES) -> float:
    """Longest one upload attempt of ``n_knots`` may take (s): the vehicle gives a transfer up when no
    new knot reached it for OVERALL_TIMEOUT, so a live one needs at most that per knot, plus the
    silences the ``retries`` cover. Past it the vehicle is not following the protocol."""
    return (n_knots + max(retries, 0) + 1) * OVERALL_TIMEOUT


def _result_name(d: Any, result: int) -> str:
    entry = d.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def _send_item(gc: GroundConnection, wire: WirePlan, seq: int) -> None:
    gc.mav.odin_plan_item_send(
        gc.target_system, gc.target_component, seq, PLAN_MISSION_TYPE, wire.plan_id,
        float(wire.times[seq]), [float(x) for x in wire.thrusts[seq]], wire.failed_mask,
        CRITERION_CODES[wire.criterion], wire.params_hash,
    )


def upload_plan(
    gc: GroundConnection,
    plan: Plan | WirePlan,
    *,
    attempts: int = 3,
    retries: int = MAX_RETRIES,
    progress: Callable[[int, int], bool] | None = None,
) -> UploadResult:
    """Upload ``plan``; return when the vehicle acknowledged it with the same identity.

    ``progress(knots_sent, count)`` is called after each item; returning False cancels the upload
    (MISSION_ACK MAV_MISSION_OPERATION_CANCELLED) and raises :class:`LinkError`. ``retries`` is how
    often MISSION_COUNT is re-sent after 1.5 s of silence.
    Raises :class:`PlanRejectedError` when the vehicle refuses the plan, :class:`LinkError` on silence.
    """
    wire = plan if isinstance(plan, WirePlan) else prepare_upload(plan)
    d = gc.d
    start = gc.clock.now()
    sent = 0
    last_error: LinkError | None = None
    for attempt in range(1, max(attempts, 1) + 1):
        try:
            sent += _upload_once(gc, wire, progress, retries)
            return UploadResult(wire.plan_id, wire.n_knots, gc.clock.now() - start, attempt, sent)
        except PlanRejectedError as exc:
            if exc.result != d.MAV_MISSION_OPERATION_CANCELLED:
                raise  # the plan itself was refused: retrying cannot help
            last_error = exc  # the vehicle timed out on a lossy link: start again
    assert last_error is not None
    raise LinkError(f"plan upload failed after {attempts} attempts: {last_error}")


def _upload_once(gc: GroundConnection, wire: WirePlan, progress: Callable[[int, int], bool] | None,
                 max_retries: int) -> int:
    d = gc.d
    began = gc.clock.stamp()

    def send_count() -> None:
        gc.mav.mission_count_send(gc.target_system, gc.target_component, wire.n_knots, PLAN_MISSION_TYPE)

    def for_us(m: Any) -> bool:
        if m.mission_type != PLAN_MISSION_TYPE:
            return False
        if m.get_type() != "ODIN_PLAN_STATUS":
            # The vehicle sends to every ground station it hears: skip answers meant for another.
            return (m.target_system in (0, gc.mav.srcSystem)
                    and m.target_component in (0, gc.mav.srcComponent))
        # Only the status that follows a MISSION_ACK addressed to us, not the periodic stream.
        acked = m.trigger == d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK
        return bool(acked and m.target_system in (0, gc.mav.srcSystem))

    send_count()
    retries = 0
    sent = 0
    answered: set[int] = set()
    other_plan: int | None = None  # an ACCEPTED status naming a plan that is not ours
    last_heard = gc.clock.now()
    deadline = last_heard + attempt_deadline(wire.n_knots, max_retries)

    def failure(what: str) -> LinkError:
        other = "" if other_plan is None else \
            f"; the vehicle acknowledged plan {other_plan:#010x}, not ours {wire.plan_id:#010x}"
        return LinkError(f"plan upload: {what} ({len(answered)}/{wire.n_knots} knots asked for{other})")

    while True:
        msg = gc.wait(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "ODIN_PLAN_STATUS"), 0.05,
                      for_us)
        now = gc.clock.now()
        if now > deadline:
            raise failure(f"not acknowledged within {attempt_deadline(wire.n_knots, max_retries):g} s")
        if msg is None:
            if now - last_heard > OVERALL_TIMEOUT:
                retries += 1
                if retries > max_retries:
                    raise failure(f"no answer from the vehicle ({max_retries} retries)")
                send_count()
                last_heard = now
            continue
        if msg.get_type() == "ODIN_PLAN_STATUS":
            # Sent right after the vehicle's MISSION_ACK: it names the plan the ack is about. If it
            # is lost, the count is re-sent after 1.5 s and the vehicle acks again at the first item.
            if msg.result == d.MAV_MISSION_ACCEPTED and msg.plan_id == wire.plan_id:
                return sent
            if msg.result == d.MAV_MISSION_ACCEPTED:
                other_plan = int(msg.plan_id)
            continue  # an error result comes with the MISSION_ACK; otherwise a late status
        if msg.get_type() == "MISSION_ACK":
            if msg.type == d.MAV_MISSION_ACCEPTED:
                continue  # success is confirmed by the ODIN_PLAN_STATUS that follows (identity)
            raise PlanRejectedError(int(msg.type), _result_name(d, int(msg.type)), gc.last_text(began))
        seq = int(msg.seq)
        if not 0 <= seq < wire.n_knots:
            continue  # not a knot of this plan: not an answer either
        last_heard = now
        _send_item(gc, wire, seq)
        sent += 1
        answered.add(seq)
        if progress is not None and not progress(len(answered), wire.n_knots):
            cancel_upload(gc)
            raise LinkError(f"plan upload cancelled after {len(answered)}/{wire.n_knots} knots")


def cancel_upload(gc: GroundConnection) -> None:
    """Tell the vehicle to drop the upload in progress (it keeps its previous plan)."""
    gc.mav.mission_ack_send(gc.target_system, gc.target_component, gc.d.MAV_MISSION_OPERATION_CANCELLED,
                            PLAN_MISSION_TYPE)


def download_plan(gc: GroundConnection, *, window: int = DOWNLOAD_WINDOW) -> WirePlan | None:
    """Read the vehicle's stored plan back (None if it has none); its identity is verified."""
    d = gc.d
    count_msg = None
    for _ in range(MAX_RETRIES + 1):
        gc.mav.mission_request_list_send(gc.target_system, gc.target_component, PLAN_MISSION_TYPE)
        count_msg = gc.wait("MISSION_COUNT", OVERALL_TIMEOUT, lambda m: m.mission_type == PLAN_MISSION_TYPE)
        if count_msg is not None:
            break
    if count_msg is None:
        raise LinkError("plan download: no MISSION_COUNT from the vehicle")
    count = int(count_msg.count)
    if count == 0:
        return None
    # The identity: from the ODIN_PLAN_STATUS that follows the count, else from the first item.
    plan_id: int | None = None
    items: dict[int, Any] = {}
    asked: dict[int, float] = {}
    next_seq = 0
    last_progress = gc.clock.now()
    while len(items) < count:
        now = gc.clock.now()
        while len(asked) < window and next_seq < count:
            _request(gc, next_seq)
            asked[next_seq] = now
            next_seq += 1
        for seq, at in list(asked.items()):
            if now - at >= ITEM_TIMEOUT:
                _request(gc, seq)
                asked[seq] = now
        if now - last_progress > DOWNLOAD_STALL_RETRIES * ITEM_TIMEOUT:
            raise LinkError(f"plan download stalled at {len(items)}/{count} knots")
        msg = gc.wait(("ODIN_PLAN_ITEM", "MISSION_ACK", "ODIN_PLAN_STATUS"), 0.05)
        if msg is None:
            continue
        if msg.get_type() == "ODIN_PLAN_STATUS":
            for_us = msg.target_system in (0, gc.mav.srcSystem)
            if msg.trigger == d.ODIN_PLAN_STATUS_TRIGGER_MISSION_COUNT and for_us and msg.plan_id != plan_id:
                plan_id = int(msg.plan_id)
                for seq in [k for k, v in items.items() if v.plan_id != plan_id]:
                    del items[seq]
                    asked[seq] = 0.0  # items of another plan: ask again at once
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.mission_type == PLAN_MISSION_TYPE and msg.type != d.MAV_MISSION_ACCEPTED:
                raise LinkError(f"plan download: vehicle answered {_result_name(d, int(msg.type))}")
            continue
        seq = int(msg.seq)
        if plan_id is None:
            plan_id = int(msg.plan_id)
        if msg.plan_id != plan_id or not 0 <= seq < count or seq in items:
            continue
        items[seq] = msg
        asked.pop(seq, None)
        last_progress = gc.clock.now()
    gc.mav.mission_ack_send(gc.target_system, gc.target_component, d.MAV_MISSION_ACCEPTED, PLAN_MISSION_TYPE)
    assert plan_id is not None  # set with the first item
    return _assemble(items, count, plan_id)


def _request(gc: GroundConnection, seq: int) -> None:
    gc.mav.mission_request_int_send(gc.target_system, gc.target_component, seq, PLAN_MISSION_TYPE)


def _assemble(items: dict[int, Any], count: int, plan_id: int) -> WirePlan:
    ordered = [items[i] for i in range(count)]
    first = ordered[0]
    if first.criterion not in CRITERION_NAMES:
        raise LinkError(f"plan download: unknown criterion code {first.criterion}")
    # As the vehicle checks an upload (and the dialect says): one failed set, criterion and
    # parameter tag for all knots; the identity hashes only the knots and the failed set.
    meta = (first.failed_mask, first.criterion, first.params_hash)
    odd = next((m.seq for m in ordered if (m.failed_mask, m.criterion, m.params_hash) != meta), None)
    if odd is not None:
        raise LinkError(f"plan download: item {odd}: failed_mask/criterion/params_hash differ from item 0")
    wire = WirePlan(
        times=np.array([m.time for m in ordered], dtype=np.float32).astype(np.float64),
        thrusts=np.array([list(m.thrust) for m in ordered], dtype=np.float32).astype(np.float64),
        failed=failed_from_mask(int(first.failed_mask)),
        criterion=CRITERION_NAMES[int(first.criterion)],
        params_hash=int(first.params_hash),
    )
    if wire.plan_id != plan_id:
        raise LinkError(
            f"plan download: content hashes to {wire.plan_id:#010x}, vehicle said {plan_id:#010x}"
        )
    return wire
