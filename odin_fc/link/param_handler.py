"""The parameter protocol: PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE."""

from __future__ import annotations

from typing import Any

from odin_fc.ground_link import ParameterSource
from odin_fc.link.context import Handler, LinkContext, text_field
from odin_fc.messages import Mode, OperatorCommand
from odin_fc.parameters import locked_when_armed

#: PARAM_VALUEs sent per poll while answering PARAM_REQUEST_LIST (so a list never stalls a tick).
PARAMS_PER_POLL = 20


class ParamHandler:
    """Answers the parameter protocol from a :class:`ParameterSource` (none: an empty list)."""

    def __init__(self, ctx: LinkContext, parameters: ParameterSource | None) -> None:
        self.ctx = ctx
        self.parameters = parameters
        self._queue: list[int] = []

    def handlers(self) -> dict[str, Handler]:
        """The messages this protocol answers."""
        return {"PARAM_REQUEST_LIST": self._on_request_list, "PARAM_REQUEST_READ": self._on_request_read,
                "PARAM_SET": self._on_set}

    def tick(self) -> None:
        """Send the next batch of a requested list."""
        if not self._queue:
            return
        names = self._names()
        batch, self._queue = self._queue[:PARAMS_PER_POLL], self._queue[PARAMS_PER_POLL:]
        for index in batch:
            if index < len(names):
                self._send(index, names)

    def _names(self) -> list[str]:
        return self.parameters.names() if self.parameters is not None else []

    def _send(self, index: int, names: list[str]) -> None:
        assert self.parameters is not None
        name = names[index]
        self.ctx.mav.param_value_send(name.encode("ascii"), float(self.parameters.get(name)),
                                      self.ctx.d.MAV_PARAM_TYPE_REAL32, len(names), index)

    def _on_request_list(self, msg: Any, commands: list[OperatorCommand]) -> None:
        self._queue = list(range(len(self._names())))

    def _on_request_read(self, msg: Any, commands: list[OperatorCommand]) -> None:
        names = self._names()
        index = int(msg.param_index)
        if index < 0:
            name = text_field(msg.param_id)
            if name not in names:
                return
            index = names.index(name)
        if 0 <= index < len(names):
            self._send(index, names)

    def _on_set(self, msg: Any, commands: list[OperatorCommand]) -> None:
        d = self.ctx.d
        names = self._names()
        name = text_field(msg.param_id)
        if name not in names or self.parameters is None:
            self.ctx.statustext(d.MAV_SEVERITY_WARNING, f"param set: unknown parameter {name}")
            return
        latest = self.ctx.telemetry.latest
        mode = latest.status.mode if latest is not None else Mode.DISARMED
        if locked_when_armed(name) and mode not in (Mode.DISARMED, Mode.ABORT):
            self.ctx.statustext(
                d.MAV_SEVERITY_WARNING,
                f"param set refused: {name} cannot change while armed ({mode.name}); disarm first")
            self._send(names.index(name), names)
            return
        try:
            self.parameters.set(name, float(msg.param_value))
        except (ValueError, KeyError) as exc:
            self.ctx.statustext(d.MAV_SEVERITY_WARNING, f"param set rejected: {exc}")
        # Always answer with the value now in force, so the ground sees whether it took.
        self._send(names.index(name), names)
