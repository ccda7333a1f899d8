"""Joining chunked STATUSTEXT (MAVLink 2: same ``id``, 50-character chunks, a shorter one ends the text).

One assembler for every reader on the ground (the connection's text log, the mission monitor), with
bounded memory whatever a broken or hostile vehicle sends: a text that never ends is cut at
:data:`MAX_TEXT_CHUNKS` chunks (``chunk_seq`` is a uint8), and at most
:data:`MAX_PENDING_TEXT_CHUNKS` texts are pending (the oldest is completed as it stands).
"""

from __future__ import annotations

#: A chunked text longer than this many chunks is cut and kept.
MAX_TEXT_CHUNKS = 256
#: Unfinished chunked texts kept at once.
MAX_PENDING_TEXT_CHUNKS = 16
CHUNK = 50


class TextAssembler:
    """Feed each STATUSTEXT's (id, text); get back the texts that are complete."""

    def __init__(self) -> None:
        self.pending: dict[int, str] = {}

    def add(self, ident: int, text: str) -> list[str]:
        """The texts completed by this chunk (none, this one, or an evicted one and this one).

        pymavlink decodes the char[50] as ASCII with one replacement character per bad byte, so the
        length in characters is the length on the wire."""
        if not ident:
            return [text]
        joined = self.pending.pop(ident, "") + text
        if len(text) < CHUNK or len(joined) >= MAX_TEXT_CHUNKS * CHUNK:
            return [joined]
        done = []
        if len(self.pending) >= MAX_PENDING_TEXT_CHUNKS:
            done.append(self.pending.pop(next(iter(self.pending))))
        self.pending[ident] = joined
        return done
