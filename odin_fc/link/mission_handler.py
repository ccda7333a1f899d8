"""The mission protocol for thrust plans (mission_type ODIN plan): upload, download, cancel, clear.

Upload: MISSION_COUNT, then ODIN_PLAN_ITEMs requested by :class:`odin_fc.link.plan_upload.PlanReceiver`;
the plan is acknowledged (MISSION_ACK ACCEPTED) only once it is on disk. Download: MISSION_REQUEST_LIST
and MISSION_REQUEST_INT answer from the stored plan. Every ack of our mission type is followed by
ODIN_PLAN_STATUS (our common.xml has no opaque_id), so the ground knows which plan is in force.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from odin_fc.link.context import Handler, LinkContext
from odin_fc.link.plan_store import PendingSave, PlanStore
from odin_fc.link.plan_upload import PlanReceiver, UploadError
from odin_fc.messages import Mode, OperatorCommand
from odin_fc.plan import PlanError
from odin_fc.protocol.mavlink.plan_items import (
    CRITERION_CODES,
    PLAN_MISSION_TYPE,
    WirePlan,
    failed_mask,
    params_hash,
    plan_from_wire,
    wire_plan,
)


class MissionHandler:
    """One plan transfer at a time, with one ground station; the plan store is the only state kept."""

    def __init__(self, ctx: LinkContext, plans: PlanStore, receiver: PlanReceiver,
                 blocking_saves: bool = False) -> None:
        self.ctx = ctx
        self.plans = plans
        self._receiver = receiver
        self.blocking_saves = blocking_saves  # lockstep: acknowledge within the tick (LinkConfig)
        self._saving: tuple[PendingSave, int, int] | None = None
        self._wire_cache: tuple[int, WirePlan] | None = None

    def handlers(self) -> dict[str, Handler]:
        """The messages this protocol answers."""
        return {
            "MISSION_COUNT": self._on_mission_count,
            "ODIN_PLAN_ITEM": self._on_odin_plan_item,
            "MISSION_ACK": self._on_mission_ack,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request_int,
            "MISSION_REQUEST": self._on_mission_request_int,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
        }

    def tick(self) -> None:
        """Time out / re-request items of a running upload; acknowledge a plan that reached the disk."""
        partner = self._receiver.partner()
        if partner is not None and self._playback_running():
            self._refuse_during_playback(*partner)
            return
        try:
            self._receiver.tick()
        except UploadError as exc:
            if partner is not None:
                self._upload_failed(*partner, exc)
        self._check_saving()

    def _mission_ack(self, system: int, component: int, result: int,
                     mission_type: int = PLAN_MISSION_TYPE) -> None:
        self.ctx.mav.mission_ack_send(system, component, result, mission_type)
        if mission_type == PLAN_MISSION_TYPE:
            # Our common.xml has no MISSION_ACK.opaque_id: the plan now in force follows at once.
            self.ctx.telemetry.send_plan_status(self.ctx.d.ODIN_PLAN_STATUS_TRIGGER_MISSION_ACK,
                                                (system, component), result)

    def _on_mission_count(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self.ctx.d
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.mission_type != PLAN_MISSION_TYPE:
            self._mission_ack(system, component, d.MAV_MISSION_UNSUPPORTED, msg.mission_type)
            return
        if self._playback_running():
            self.ctx.statustext(d.MAV_SEVERITY_WARNING, "plan upload refused: playback running")
            self._mission_ack(system, component, d.MAV_MISSION_DENIED)
            return
        saving = self._saving
        if saving is not None and (saving[1], saving[2]) == (system, component) \
                and saving[0].plan.n_knots == msg.count:
            return  # complete and being written (the ground re-sent its count): the ack follows
        partner = self._receiver.partner()
        if partner is not None and partner != (system, component):
            # One upload at a time: a second ground station is told so instead of replacing the
            # running transfer (two uploaders replacing each other would livelock).
            self.ctx.statustext(
                d.MAV_SEVERITY_WARNING,
                f"plan upload refused: busy with an upload from {partner[0]}/{partner[1]}")
            self._mission_ack(system, component, d.MAV_MISSION_DENIED)
            return
        try:
            self._receiver.start(system, component, int(msg.count))
        except UploadError as exc:
            self._upload_failed(system, component, exc)

    def _playback_running(self) -> bool:
        latest = self.ctx.telemetry.latest
        return latest is not None and latest.status.mode == Mode.PLAYBACK

    def _refuse_during_playback(self, system: int, component: int) -> None:
        """A transfer begun before playback must not complete during it (the rule MISSION_COUNT keeps)."""
        self._receiver.cancel()
        self._upload_failed(system, component, UploadError(
            self.ctx.d.MAV_MISSION_DENIED, "plan upload refused: playback started; previous plan kept"))

    def _on_odin_plan_item(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if self._receiver.partner() == (system, component) and self._playback_running():
            self._refuse_during_playback(system, component)
            return
        if self._already_have(msg, system, component):
            return
        try:
            wire = self._receiver.on_item(msg, system, component)
        except UploadError as exc:
            self._upload_failed(system, component, exc)
            return
        if wire is not None:
            self._store_upload(system, component, wire)

    def _already_have(self, msg: Any, system: int, component: int) -> bool:
        """First item of a transfer names a plan already on board or being written: end it early.

        (Typically our MISSION_ACK was lost and the ground uploads again.) The identity comes with
        the items, so this is decided at the first item rather than at MISSION_COUNT.
        """
        r = self._receiver
        if r.partner() != (system, component) or r.plan_id is not None:
            return False
        if msg.mission_type != PLAN_MISSION_TYPE:
            return False
        if self._saving is not None and self._saving[0].plan.plan_id == msg.plan_id:
            r.cancel()  # the ack follows when it is on disk
            return True
        stored = self._stored_wire()
        if stored is not None and stored.plan_id == msg.plan_id and stored.n_knots == r.count \
                and _item_matches(msg, stored):
            r.cancel()
            self.ctx.telemetry.last_upload_result = self.ctx.d.MAV_MISSION_ACCEPTED
            self._mission_ack(system, component, self.ctx.d.MAV_MISSION_ACCEPTED)
            return True
        return False

    def _store_upload(self, system: int, component: int, wire: WirePlan) -> None:
        d = self.ctx.d
        if wire.params_hash == 0:
            # 0 would mean "no parameters named" and skip the check that the plan was computed
            # for this vehicle's parameters: over the link every plan must name them.
            tag = params_hash(self.plans.params.sha256)
            self._upload_failed(system, component, UploadError(
                d.MAV_MISSION_DENIED, "plan rejected: params_hash 0 (the plan must name the vehicle "
                f"parameters it was computed for; this vehicle's tag is {tag:#010x})"))
            return
        plan = plan_from_wire(wire, self.plans.params, note=f"uploaded over MAVLink by {system}/{component}")
        if self._saving is not None:
            self._saving[0].wait()  # rare: two uploads back to back; keep the writes in order
            self._check_saving()
        try:
            job = self.plans.replace_in_background(plan)
        except PlanError as exc:
            result = d.MAV_MISSION_DENIED if "params_sha256" in str(exc) else d.MAV_MISSION_INVALID
            self._upload_failed(system, component, UploadError(result, f"plan rejected: {exc}"))
            return
        self._saving = (job, system, component)
        self._check_saving()

    def _check_saving(self) -> None:
        """Acknowledge the upload whose plan finished writing (ACCEPTED only once it is on disk)."""
        if self._saving is None:
            return
        if self.blocking_saves:
            self._saving[0].wait()
        if not self._saving[0].done():
            return
        job, system, component = self._saving
        self._saving = None
        d = self.ctx.d
        if job.error is not None:
            self._upload_failed(system, component,
                                UploadError(d.MAV_MISSION_ERROR, f"plan not saved: {job.error}"))
            return
        plan = job.plan
        self.ctx.statustext(
            d.MAV_SEVERITY_INFO,
            f"plan {plan.plan_id:08x} stored: {plan.n_knots} knots, {plan.duration:.1f} s",
        )
        self.ctx.telemetry.last_upload_result = d.MAV_MISSION_ACCEPTED
        self._mission_ack(system, component, d.MAV_MISSION_ACCEPTED)

    def _upload_failed(self, system: int, component: int, exc: UploadError) -> None:
        self.ctx.counters.uploads_failed += 1
        self.ctx.telemetry.last_upload_result = exc.result
        self.ctx.statustext(self.ctx.d.MAV_SEVERITY_WARNING, exc.reason)  # before the ack, as command replies
        self._mission_ack(system, component, exc.result)

    def _on_mission_ack(self, msg: Any, commands: list[OperatorCommand]) -> None:
        # During an upload, any MISSION_ACK from the uploader ends it (the spec's cancel is
        # MAV_MISSION_OPERATION_CANCELLED); the stored plan is untouched.
        partner = self._receiver.partner()
        if msg.mission_type == PLAN_MISSION_TYPE and partner == (msg.get_srcSystem(), msg.get_srcComponent()):
            self._receiver.cancel()
            self.ctx.statustext(self.ctx.d.MAV_SEVERITY_INFO, "plan upload cancelled; previous plan kept")

    def _on_mission_request_list(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        wire = self._stored_wire() if msg.mission_type == PLAN_MISSION_TYPE else None
        count = 0 if wire is None else wire.n_knots
        self.ctx.mav.mission_count_send(system, component, count, msg.mission_type)
        if msg.mission_type == PLAN_MISSION_TYPE:
            # No MISSION_COUNT.opaque_id in our common.xml: the identity to check follows at once.
            self.ctx.telemetry.send_plan_status(self.ctx.d.ODIN_PLAN_STATUS_TRIGGER_MISSION_COUNT,
                                                (system, component))

    def _on_mission_request_int(self, msg: Any, commands: list[OperatorCommand]) -> None:
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        wire = self._stored_wire() if msg.mission_type == PLAN_MISSION_TYPE else None
        seq = int(msg.seq)
        if wire is None or not 0 <= seq < wire.n_knots:
            self._mission_ack(system, component, self.ctx.d.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)
            return
        self.ctx.mav.odin_plan_item_send(
            system, component, seq, PLAN_MISSION_TYPE, wire.plan_id, float(wire.times[seq]),
            [float(x) for x in wire.thrusts[seq]], wire.failed_mask, CRITERION_CODES[wire.criterion],
            wire.params_hash,
        )

    def _on_mission_clear_all(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self.ctx.d
        # Clearing the thrust plan over the link is not offered: a new upload replaces it.
        ours = msg.mission_type == PLAN_MISSION_TYPE
        result = d.MAV_MISSION_UNSUPPORTED if ours else d.MAV_MISSION_ACCEPTED
        self._mission_ack(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type)

    def _stored_wire(self) -> WirePlan | None:
        plan = self.plans.current()
        if plan is None:
            return None
        if self._wire_cache is None or self._wire_cache[0] != id(plan):
            self._wire_cache = (id(plan), wire_plan(plan))
        return self._wire_cache[1]


def _item_matches(msg: Any, wire: WirePlan) -> bool:
    """An ODIN_PLAN_ITEM agrees with the stored plan in everything it carries (not just plan_id)."""
    seq = int(msg.seq)
    if not 0 <= seq < wire.n_knots:
        return False
    thrust = np.asarray(list(msg.thrust), dtype=np.float32).astype(np.float64)
    return (
        CRITERION_CODES[wire.criterion] == msg.criterion
        and wire.params_hash == msg.params_hash
        and failed_mask(wire.failed) == msg.failed_mask
        and float(np.float32(wire.times[seq])) == float(np.float32(msg.time))
        and thrust.shape == (wire.thrusts.shape[1],)
        and bool(np.array_equal(thrust, wire.thrusts[seq]))
    )
