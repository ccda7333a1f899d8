"""A scripted, hostile "vehicle" on loopback UDP: what the ground station meets when the vehicle is broken.

A thread owns a UDP socket; every MAVLink message the ground sends goes to ``behaviour.on_message``
and ``behaviour.tick`` runs every 20 ms, both with a :class:`Reply` to answer through (packets or
raw bytes, to whoever spoke last). A 1 Hz HEARTBEAT of a submarine is sent unless the behaviour
says ``heartbeat = False``. Used by tests/test_ground_fuzz.py; never by the vehicle's own tests
(those use the real link).
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

from odin_fc.protocol.mavlink import dialect as load_dialect

D = load_dialect()


class Reply:
    """How a behaviour answers: ``mav`` (a pymavlink sender, system 1/1) or :meth:`raw` bytes."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.peer: tuple[str, int] | None = None
        self.mav = D.MAVLink(self, 1, 1)
        self.sent = 0

    def write(self, buf: bytes) -> None:
        """The file interface pymavlink sends through."""
        self.raw(bytes(buf))

    def raw(self, data: bytes) -> None:
        """Send one datagram to the ground station (once it has spoken)."""
        if self.peer is None:
            return
        try:
            self._sock.sendto(data, self.peer)
            self.sent += 1
        except OSError:
            pass  # the ground station went away: the test will notice


class Behaviour:
    """Silent apart from its heartbeat; subclasses answer."""

    heartbeat = True

    def on_message(self, msg: Any, out: Reply) -> None:
        """A message from the ground station."""

    def tick(self, out: Reply, now: float) -> None:
        """Every 20 ms."""


class HostileVehicle:
    """Run ``behaviour`` on 127.0.0.1:<free port> in a thread; use as a context manager."""

    def __init__(self, behaviour: Behaviour) -> None:
        self.behaviour = behaviour
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.settimeout(0.02)
        self.port = int(self._sock.getsockname()[1])
        self.out = Reply(self._sock)
        self.errors: list[BaseException] = []  # a behaviour bug must fail the test, not hide
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hostile-vehicle", daemon=True)

    @property
    def url(self) -> str:
        """The ground station's URL for this vehicle."""
        return f"udpout:127.0.0.1:{self.port}"

    def __enter__(self) -> HostileVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self._sock.close()

    def _run(self) -> None:
        parser = D.MAVLink(None, 1, 1)
        parser.robust_parsing = True
        next_tick = next_heartbeat = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(65535)
            except TimeoutError:
                data, addr = b"", None
            except OSError:
                return
            try:
                if addr is not None:
                    self.out.peer = addr
                    for msg in parser.parse_buffer(data) or []:
                        if msg.get_type() != "BAD_DATA":
                            self.received += 1
                            self.behaviour.on_message(msg, self.out)
                now = time.monotonic()
                if now >= next_heartbeat and self.behaviour.heartbeat:
                    next_heartbeat = now + 1.0
                    self.out.mav.heartbeat_send(D.MAV_TYPE_SUBMARINE, D.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                D.MAV_STATE_STANDBY)
                if now >= next_tick:
                    next_tick = now + 0.02
                    self.behaviour.tick(self.out, now)
            except Exception as exc:
                self.errors.append(exc)
                return
