"""The vehicle's UDP endpoint: listen on one port, answer every ground station heard from.

Like mavutil's ``udpin`` but with one MAVLink parser per peer (a garbage datagram from one peer
cannot corrupt another's stream), no protocol auto-switching, no blocking, and socket errors
(ICMP "port unreachable" after a ground station quits) swallowed instead of raised.
"""

from __future__ import annotations

import contextlib
import errno
import socket
import time
from collections.abc import Callable
from typing import Any

#: A peer not heard from for this long (s) gets no more telemetry.
PEER_TIMEOUT = 30.0
MAX_PEERS = 8
#: Upper bound of datagrams handled per poll, so a flood cannot stall the control loop.
MAX_DATAGRAMS_PER_POLL = 4000


def parse_endpoint(spec: str) -> tuple[str, int]:
    """'udpin:127.0.0.1:14550', '127.0.0.1:14550' or ':14550' -> (host, port); ValueError names the spec."""
    text = spec.removeprefix("udpin:").removeprefix("udp:")
    host, sep, port_text = text.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"MAVLink endpoint '{spec}': expected [udpin:]HOST:PORT")
    return host or "127.0.0.1", int(port_text)


class UdpEndpoint:
    """Non-blocking UDP socket with a peer table; ``write`` sends to all live peers."""

    def __init__(
        self, bind: str, make_parser: Callable[[], Any], clock: Callable[[], float] = time.monotonic
    ) -> None:
        host, port = parse_endpoint(bind)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(exc.errno, f"cannot listen on {host}:{port}: {exc.strerror}") from exc
        self._sock.setblocking(False)
        self._make_parser = make_parser
        self._clock = clock
        self._peers: dict[tuple[str, int], tuple[float, Any]] = {}  # addr -> (last heard, parser)
        #: Set when a new peer was heard; the link answers with a heartbeat at once.
        self.new_peer = False

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        return self._sock.getsockname()

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Addresses heard from recently."""
        now = self._clock()
        return [a for a, (seen, _) in self._peers.items() if now - seen <= PEER_TIMEOUT]

    def receive(self) -> list[tuple[Any, bytes]]:
        """Drain the socket: [(parser of the sending peer, datagram)], at most MAX_DATAGRAMS_PER_POLL."""
        out = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue  # an ICMP error for an earlier send to a peer that went away
                raise
            out.append((self._parser_for(addr), data))
        return out

    def write(self, buf: bytes) -> None:
        """Send one packet to every live peer (the file interface pymavlink's MAVLink.send uses)."""
        for addr in self.peers:
            # A full buffer or an unreachable peer must not stop the flight controller.
            with contextlib.suppress(OSError):
                self._sock.sendto(buf, addr)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def _parser_for(self, addr: tuple[str, int]) -> Any:
        now = self._clock()
        entry = self._peers.get(addr)
        parser = entry[1] if entry is not None else None
        if parser is None:
            if len(self._peers) >= MAX_PEERS:
                oldest = min(self._peers, key=lambda a: self._peers[a][0])
                del self._peers[oldest]
            parser = self._make_parser()
            self.new_peer = True
        self._peers[addr] = (now, parser)
        return parser
