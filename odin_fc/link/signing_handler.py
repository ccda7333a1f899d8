"""Signing on the link: stamp what we send, refuse what is not signed with our key, say so periodically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from odin_fc.link.context import LinkContext
from odin_fc.link.signing import LinkSigning, Verdict

#: Seconds (link clock) between STATUSTEXT reports of rejected packets (only when the counts grew).
SIGNING_REPORT_PERIOD = 10.0


class SigningHandler:
    """The link's one signing state (streams by sysid/compid/link id, not by address), when signing is on."""

    def __init__(self, ctx: LinkContext, key: bytes | None, state: Path | None,
                 wall_clock: Any, new_stream_window: float) -> None:
        self.ctx = ctx
        self.signing: LinkSigning | None = None
        if key is not None:
            self.signing = LinkSigning(key, state, wall_clock, new_stream_window)
            self.signing.setup_sender(ctx.mav)
        self._reported = (0, 0, 0)
        self._report_at = ctx.clock()

    def stamp_outgoing(self) -> None:
        """Bring the outgoing signature timestamp up to date (before sending)."""
        if self.signing is not None:
            self.signing.stamp_outgoing(self.ctx.mav)

    def accepts(self, msg: Any) -> bool:
        """Signing (when on) accepts ``msg``; counts rejections by kind."""
        if self.signing is None:
            return True
        verdict = self.signing.check(msg.get_msgbuf())
        if verdict is Verdict.OK:
            return True
        c = self.ctx.counters
        if verdict is Verdict.UNSIGNED:
            c.rejected_unsigned += 1
        elif verdict is Verdict.BAD_SIGNATURE:
            c.rejected_bad_signature += 1
        else:
            c.rejected_replay += 1
        return False

    def tick(self) -> None:
        """Report new rejections, at most once per :data:`SIGNING_REPORT_PERIOD`."""
        now = self.ctx.clock()
        c = self.ctx.counters
        counts = (c.rejected_unsigned, c.rejected_bad_signature, c.rejected_replay)
        if counts != self._reported and now - self._report_at >= SIGNING_REPORT_PERIOD:
            self._reported, self._report_at = counts, now
            self.ctx.statustext(
                self.ctx.d.MAV_SEVERITY_WARNING,
                f"signing: rejected {counts[0]} unsigned, {counts[1]} badly signed, "
                f"{counts[2]} replayed packets",
            )

    def close(self) -> None:
        """Save the signing state (timestamp and streams) for the next start."""
        if self.signing is not None:
            self.signing.save()
