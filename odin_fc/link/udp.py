"""MAVLink over UDP: the one implementation of a UDP endpoint with a peer table.

Like mavutil's ``udpin``/``udpout`` but with one MAVLink parser per peer (a garbage datagram from
one peer cannot corrupt another's stream), no protocol auto-switching, no blocking, and socket
errors (ICMP "port unreachable" after a ground station quits) swallowed instead of raised. Used by
the vehicle link (``udpin:`` / ``udpout:``, :mod:`odin_fc.link.endpoints`) and by the simulator's
fault endpoint (``sim_bridge.fault_endpoint``).
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import time
from collections.abc import Callable
from typing import Any

#: A peer not heard from for this long (s) gets no more telemetry.
PEER_TIMEOUT = 30.0
MAX_PEERS = 8
#: Upper bound of datagrams handled per poll, so a flood cannot stall the control loop.
MAX_DATAGRAMS_PER_POLL = 4000
_ICMP_ERRORS = (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH)


def parse_endpoint(spec: str) -> tuple[str, int]:
    """'udpin:127.0.0.1:14550', '127.0.0.1:14550' or ':14550' -> (host, port); ValueError names the spec."""
    text = spec.removeprefix("udpin:").removeprefix("udp:").removeprefix("udpout:")
    host, sep, port_text = text.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ValueError(f"MAVLink endpoint '{spec}': expected [udpin:]HOST:PORT")
    return host or "127.0.0.1", int(port_text)


class DatagramParser:
    """A pymavlink parser for one UDP peer: a datagram holds whole packets, so a partial packet left
    at its end is junk and is dropped. Otherwise one datagram of junk that starts a "packet" would
    swallow the peer's next datagrams (a valid heartbeat or command) as its payload."""

    def __init__(self, parser: Any) -> None:
        self.parser = parser
        self._initial_length = parser.expected_length  # a fresh parser's: waiting for a header
        #: Set by the link once this peer sent a message it accepted (signed with the key, when
        #: signing is on): such peers are the last evicted from a full peer table.
        self.trusted = False

    def parse_buffer(self, data: bytes) -> list[Any] | None:
        """The packets of one datagram (pymavlink's ``parse_buffer``), then a clean framing state."""
        try:
            return self.parser.parse_buffer(data)
        finally:
            p = self.parser
            p.buf, p.buf_index = bytearray(), 0
            p.expected_length = self._initial_length
            p.have_prefix_error = False


class UdpEndpoint:
    """``udpin``: a non-blocking UDP socket bound to ``bind``; ``write`` sends to all live peers.

    ``peer_timeout``: seconds (``clock``) a silent peer still gets what is written (inf: for ever).
    """

    def __init__(self, bind: str, make_parser: Callable[[], Any], clock: Callable[[], float] = time.monotonic,
                 peer_timeout: float = PEER_TIMEOUT) -> None:
        self._sock = _bound_socket(*parse_endpoint(bind))
        self._make_parser = make_parser
        self._clock = clock
        self._peer_timeout = peer_timeout
        self._peers: dict[tuple[str, int], tuple[float, Any]] = {}  # addr -> (last heard, parser)
        #: Set when a new peer was heard; the link answers with a heartbeat at once.
        self.new_peer = False

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port)."""
        host, port = self._sock.getsockname()
        return str(host), int(port)

    @property
    def peers(self) -> list[tuple[str, int]]:
        """Addresses heard from recently."""
        now = self._clock()
        # list() first: another thread may add a peer meanwhile (the fault endpoint's).
        return [a for a, (seen, _) in list(self._peers.items()) if now - seen <= self._peer_timeout]

    def wait(self, timeout: float) -> bool:
        """Block up to ``timeout`` s until a datagram is waiting (for a thread serving this endpoint)."""
        readable, _, _ = select.select([self._sock], [], [], timeout)
        return bool(readable)

    def receive(self) -> list[tuple[Any, bytes]]:
        """Drain the socket: [(parser of the sending peer, datagram)], at most MAX_DATAGRAMS_PER_POLL."""
        out = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self._sock.recvfrom(65535)
            except BlockingIOError:
                break
            except OSError as exc:
                if exc.errno in _ICMP_ERRORS:
                    continue  # an ICMP error for an earlier send to a peer that went away
                raise
            out.append((self._parser_for(addr), data))
        return out

    def write(self, buf: bytes) -> None:
        """Send one packet to every live peer (the file interface pymavlink's MAVLink.send uses)."""
        for addr in self.peers:
            self._send(buf, addr)

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def _send(self, buf: bytes, addr: tuple[str, int]) -> None:
        # A full buffer or an unreachable peer must not stop the flight controller (or the simulator).
        with contextlib.suppress(OSError):
            self._sock.sendto(buf, addr)

    def _parser_for(self, addr: tuple[str, int]) -> Any:
        now = self._clock()
        entry = self._peers.get(addr)
        parser = entry[1] if entry is not None else None
        if parser is None:
            if len(self._peers) >= MAX_PEERS:
                # Evict the oldest peer that never sent an accepted message (or went silent): a
                # flood of junk from many ports must not push the ground station out of the table
                # (it would lose its telemetry and command acks).
                def rank(a: tuple[str, int]) -> tuple[bool, float]:
                    seen, p = self._peers[a]
                    return bool(getattr(p, "trusted", False)) and now - seen <= self._peer_timeout, seen

                del self._peers[min(self._peers, key=rank)]
            parser = DatagramParser(self._make_parser())
            self.new_peer = True
        self._peers[addr] = (now, parser)
        return parser


class UdpOutEndpoint(UdpEndpoint):
    """``udpout``: send to one address (and answer whoever replies through it), like ArduPilot's udpclient."""

    def __init__(self, spec: str, make_parser: Callable[[], Any], clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.target = _target(spec)
        local = "127.0.0.1" if self.target[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        super().__init__(f"udpin:{local}:0", make_parser, clock)
        self.new_peer = True  # the target: greet it at once

    def write(self, buf: bytes) -> None:
        """Send one packet to the target."""
        self._send(buf, self.target)


def _target(spec: str) -> tuple[str, int]:
    if not spec.startswith("udpout:"):
        raise ValueError(f"MAVLink endpoint '{spec}': expected udpout:HOST:PORT")
    return parse_endpoint(spec)


def _bound_socket(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"cannot listen on {host}:{port}: {exc.strerror}") from exc
    sock.setblocking(False)
    return sock
