"""A ground-station MAVLink connection to one ODIN vehicle (or the simulator's fault endpoint).

Wraps ``mavutil`` with the ODIN dialect: sends a GCS heartbeat (so a ``udpin`` vehicle learns our
address) and keeps sending it while we wait, optionally signs everything (MAVLink 2, key =
SHA-256 of a passphrase, as MAVProxy), optionally logs both directions to a .tlog, and keeps the
latest message of each type and every STATUSTEXT for callers that want to show them.

Time is the connection's :mod:`clock <ground_station.link.clock>`: the wall clock for a real
vehicle, the SITL lockstep clock for a gated simulator (then every timeout, heartbeat period and
log stamp is vehicle time, and waiting for an answer means letting the vehicle run a tick).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from ground_station.link.clock import GroundClock, WallClock
from ground_station.link.statustext import TextAssembler
from ground_station.link.tlog import TlogWriter
from odin_fc.protocol.mavlink import dialect as load_dialect
from odin_fc.protocol.mavlink import mavlink_connection
from odin_fc.protocol.mavlink.signing import signing_timestamp

#: ``odin-sim vehicle``'s TCP server (ArduPilot SITL's 5760): a TCP client leaves UDP 14550, where the
#: vehicle sends too, free for QGroundControl or MAVProxy on the same host. ``udpin:127.0.0.1:14550``
#: is the other matching side (when nothing else listens there).
DEFAULT_VEHICLE_URL = "tcp:127.0.0.1:5760"
DEFAULT_FAULT_URL = "udpout:127.0.0.1:14560"
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER


class LinkError(Exception):
    """The vehicle did not answer, or answered with an error; the message says what and where."""


class GroundConnection:
    """One MAVLink connection from the ground; use as a context manager."""

    def __init__(
        self,
        url: str = DEFAULT_VEHICLE_URL,
        *,
        signing_key: bytes | None = None,
        tlog: str | Path | None = None,
        system_id: int = GCS_SYSTEM_ID,
        component_id: int = GCS_COMPONENT_ID,
        target_system: int = 1,
        target_component: int = 1,
        clock: GroundClock | None = None,
    ) -> None:
        self.d = load_dialect()
        self.clock: GroundClock = clock if clock is not None else WallClock()
        try:
            # A TCP client reconnects when the vehicle restarts (a console outlives its vehicle).
            self.conn = mavlink_connection(url, source_system=system_id, source_component=component_id,
                                           autoreconnect=url.startswith("tcp:"))
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open MAVLink connection '{url}': {exc}") from exc
        self.url = url
        self.target_system = target_system
        self.target_component = target_component
        self.latest: dict[str, Any] = {}
        self.texts: deque[tuple[float, int, str]] = deque(maxlen=200)
        self.text_count = 0  # texts completed so far (``texts`` keeps the newest 200)
        self._texts = TextAssembler()  # chunked STATUSTEXT being joined
        self._tlog: TlogWriter | None = None
        self._last_heartbeat = -float("inf")
        self._vehicle_time = 0.0  # s, from the target's time_boot_ms (the vehicle clock)
        self._heartbeat_vehicle_time = 0.0
        if signing_key is not None:
            if len(signing_key) != 32:
                raise LinkError(f"signing key: expected 32 bytes, got {len(signing_key)}")
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=None,
                                    initial_timestamp=signing_timestamp())
        if tlog is not None:
            self._tlog = TlogWriter(tlog)
            self.conn.message_hooks.append(self._log_received)
            self.conn.mav.set_send_callback(self._log_sent)
        self.send_heartbeat()

    # --- plumbing --------------------------------------------------------------------------------

    @property
    def mav(self) -> Any:
        """The pymavlink MAVLink object (``*_send`` methods)."""
        return self.conn.mav

    def _log_received(self, _conn: Any, msg: Any) -> None:
        if self._tlog is not None and msg.get_type() != "BAD_DATA":
            self._tlog.write(msg, self.clock.stamp())

    def _log_sent(self, msg: Any) -> None:
        if self._tlog is not None:
            self._tlog.write(msg, self.clock.stamp())

    def send_heartbeat(self) -> None:
        """GCS heartbeat (MAV_TYPE_GCS)."""
        d = self.d
        self.mav.heartbeat_send(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE)
        self._last_heartbeat = self.clock.now()
        self._heartbeat_vehicle_time = self._vehicle_time

    def heartbeat_if_due(self) -> None:
        """Send the 1 Hz GCS heartbeat when it is due (on the connection's clock)."""
        if self.clock.now() - self._last_heartbeat >= 1.0 - 1e-9:
            self.send_heartbeat()

    def _take(self) -> Any | None:
        """The next valid message already received (None if none), recorded in latest/texts."""
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return None
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            if not self.clock.lockstep:  # in the lockstep the clock itself is the vehicle's
                self._pace_heartbeat(msg)
            self.latest[kind] = msg
            if kind == "STATUSTEXT":
                self._add_text(msg)
            return msg

    def drain(self) -> int:
        """Read every message already received (hooks see each); returns how many."""
        self.heartbeat_if_due()
        n = 0
        while self._take() is not None:
            n += 1
        return n

    def recv(self, timeout: float) -> Any | None:
        """The next valid message within ``timeout`` seconds (None if none); keeps the heartbeat going."""
        deadline = self.clock.now() + max(timeout, 0.0)
        while True:
            self.heartbeat_if_due()
            msg = self._take()
            if msg is not None:
                return msg
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return None
            self.clock.idle(self.conn, min(remaining, 0.05))

    def _pace_heartbeat(self, msg: Any) -> None:
        """Also one heartbeat per second of *vehicle* time: the vehicle times its link-loss
        failsafe (FS_LINK_S) on its own clock, which a SITL vehicle runs faster than real time."""
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is None or msg.get_srcSystem() != self.target_system:
            return
        t = float(boot_ms) / 1000.0
        if t < self._vehicle_time:  # the vehicle restarted
            self._heartbeat_vehicle_time = t
        self._vehicle_time = t
        if t - self._heartbeat_vehicle_time >= 1.0:
            self.send_heartbeat()

    def _add_text(self, msg: Any) -> None:
        """Collect STATUSTEXT, joining MAVLink 2 chunks (same id; the last chunk is shorter than 50)."""
        for text in self._texts.add(int(getattr(msg, "id", 0)), str(msg.text)):
            self.texts.append((self.clock.stamp(), int(msg.severity), text))
            self.text_count += 1

    def wait(
        self,
        types: str | Iterable[str],
        timeout: float,
        condition: Callable[[Any], bool] | None = None,
        from_target: bool = True,
    ) -> Any | None:
        """The first message of ``types`` (from the target, matching ``condition``) within ``timeout``."""
        wanted = {types} if isinstance(types, str) else set(types)
        deadline = self.clock.now() + timeout
        while True:
            remaining = deadline - self.clock.now()
            if remaining <= 0:
                return None
            msg = self.recv(remaining)
            if msg is None:
                return None
            if msg.get_type() not in wanted:
                continue
            if from_target and self.target_system not in (0, msg.get_srcSystem()):
                continue
            if condition is None or condition(msg):
                return msg

    def wait_heartbeat(self, timeout: float = 5.0, adopt_target: bool = True) -> Any:
        """Wait for a heartbeat that is not from a GCS; adopt its system/component as target."""
        gcs = self.d.MAV_TYPE_GCS
        msg = self.wait("HEARTBEAT", timeout, lambda m: m.type != gcs, from_target=not adopt_target)
        if msg is None:
            raise LinkError(f"no heartbeat from a vehicle on {self.url} within {timeout:g} s")
        if adopt_target:
            self.target_system, self.target_component = msg.get_srcSystem(), msg.get_srcComponent()
        return msg

    def last_text(self, since: float = -float("inf")) -> str:
        """The most recent STATUSTEXT received at or after ``since`` (a ``clock.stamp()``; "" if none)."""
        for stamp, _sev, text in reversed(self.texts):
            if stamp >= since:
                return text
        return ""

    def new_texts(self, seen: int) -> list[tuple[float, int, str]]:
        """The texts completed after the first ``seen`` (compare with :attr:`text_count`)."""
        n = min(self.text_count - seen, len(self.texts))
        return list(self.texts)[len(self.texts) - n:] if n > 0 else []

    def signing_counts(self) -> dict[str, int]:
        """pymavlink's signing counters of this connection."""
        s = self.conn.mav.signing
        return {"good": s.goodsig_count, "bad": s.badsig_count, "unsigned_rejected": s.reject_count}

    def close(self) -> None:
        """Close the socket and the tlog."""
        try:
            self.conn.close()
        finally:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def __enter__(self) -> GroundConnection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
