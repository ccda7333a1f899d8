"""The vehicle link's transports, in the endpoint forms ArduPilot/MAVProxy users know.

===============================  =======================================================
``udpin:HOST:PORT``              listen on UDP, answer every ground station heard (udp.py)
``udpout:HOST:PORT``             send to HOST:PORT (QGroundControl/MAVProxy listen on 14550; udp.py)
``tcpin:HOST:PORT``              TCP server (ArduPilot SITL serves 5760), several clients
``tcp:HOST:PORT``                TCP client, reconnecting
``serial:/dev/ttyX[:BAUD]``      a serial line (raw, 8N1, default 57600 baud)
===============================  =======================================================

Several at once, comma-separated: ``udpout:127.0.0.1:14550,tcpin:127.0.0.1:5760``. Every
transport keeps one MAVLink parser per peer (framing only: signing is checked once for the whole
link), never blocks, and swallows I/O errors of a peer instead of raising into the control loop.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import termios
import time
from collections.abc import Callable
from typing import Any

from odin_fc.link.udp import UdpEndpoint, UdpOutEndpoint, parse_endpoint

DEFAULT_BAUD = 57600
MAX_TCP_CLIENTS = 8
RECONNECT_PERIOD_S = 1.0
_READ_SIZE = 65536
_BAUDS = {b: getattr(termios, f"B{b}") for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
          if hasattr(termios, f"B{b}")}

Parser = Any
Received = list[tuple[Parser, bytes]]


def _host_port(spec: str, prefix: str) -> tuple[str, int]:
    host, _, port = spec.removeprefix(prefix).rpartition(":")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"MAVLink endpoint '{spec}': expected {prefix}HOST:PORT")
    return host or "127.0.0.1", int(port)


class _Stream:
    """One byte-stream peer (a TCP connection or a serial line) with its parser."""

    def __init__(self, fd_read: Callable[[], bytes], fd_write: Callable[[bytes], int],
                 parser: Parser) -> None:
        self.read, self._write, self.parser = fd_read, fd_write, parser
        self.pending = b""  # what a full kernel buffer did not take

    def send(self, buf: bytes) -> None:
        data = self.pending + buf
        n = self._write(data)
        # Keep at most one second of a slow line; beyond that telemetry is dropped, never the loop.
        self.pending = data[n:][-65536:]


class TcpInEndpoint:
    """A TCP server: every client gets all telemetry; each has its own parser."""

    def __init__(self, spec: str, make_parser: Callable[[], Parser], clock: Callable[[], float]) -> None:
        host, port = _host_port(spec, "tcpin:")
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._server.bind((host, port))
        except OSError as exc:
            self._server.close()
            raise OSError(exc.errno, f"cannot listen on tcp {host}:{port}: {exc.strerror}") from exc
        self._server.listen(MAX_TCP_CLIENTS)
        self._server.setblocking(False)
        self._make_parser = make_parser
        self._clients: dict[socket.socket, _Stream] = {}
        self.new_peer = False

    @property
    def address(self) -> tuple[str, int]:
        """The listening (host, port)."""
        return self._server.getsockname()

    def receive(self) -> Received:
        self._accept()
        out: Received = []
        for sock, stream in list(self._clients.items()):
            try:
                data = sock.recv(_READ_SIZE)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(sock)
                continue
            out.append((stream.parser, data))
        return out

    def _accept(self) -> None:
        while True:
            try:
                sock, _addr = self._server.accept()
            except (BlockingIOError, OSError):
                return
            if len(self._clients) >= MAX_TCP_CLIENTS:
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients[sock] = _Stream(_reader(sock), _nonblocking_send(sock), self._make_parser())
            self.new_peer = True

    def write(self, buf: bytes) -> None:
        for sock, stream in list(self._clients.items()):
            try:
                stream.send(buf)
            except OSError:
                self._drop(sock)

    def _drop(self, sock: socket.socket) -> None:
        self._clients.pop(sock, None)
        with contextlib.suppress(OSError):
            sock.close()

    def close(self) -> None:
        for sock in list(self._clients):
            self._drop(sock)
        self._server.close()


class TcpOutEndpoint:
    """A TCP client to a ground station, reconnecting every second while the connection is down."""

    def __init__(self, spec: str, make_parser: Callable[[], Parser], clock: Callable[[], float]) -> None:
        self.target = _host_port(spec.replace("tcpout:", "tcp:", 1), "tcp:")
        self._make_parser = make_parser
        self._sock: socket.socket | None = None
        self._stream: _Stream | None = None
        self._connected = False
        self._next_try = 0.0
        self.new_peer = False

    @property
    def address(self) -> tuple[str, int]:
        """The local (host, port) of the connection (0 while not connected)."""
        return self._sock.getsockname() if self._sock is not None else ("0.0.0.0", 0)

    def _connect(self) -> None:
        now = time.monotonic()
        if self._sock is not None or now < self._next_try:
            return
        self._next_try = now + RECONNECT_PERIOD_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        err = sock.connect_ex(self.target)
        if err not in (0, errno.EINPROGRESS):
            sock.close()
            return
        self._sock, self._connected = sock, False

    def _check_connected(self) -> bool:
        sock = self._sock
        if sock is None:
            return False
        if not self._connected:
            err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err not in (0, errno.EINPROGRESS):
                self._reset()
                return False
            try:
                sock.getpeername()
            except OSError:
                return False  # still connecting
            self._connected = True
            self._stream = _Stream(_reader(sock), _nonblocking_send(sock), self._make_parser())
            self.new_peer = True
        return True

    def receive(self) -> Received:
        self._connect()
        if not self._check_connected() or self._stream is None:
            return []
        try:
            data = self._stream.read()
        except BlockingIOError:
            return []
        except OSError:
            data = b""
        if not data:
            self._reset()
            return []
        return [(self._stream.parser, data)]

    def write(self, buf: bytes) -> None:
        if self._stream is None or not self._connected:
            return
        try:
            self._stream.send(buf)
        except OSError:
            self._reset()

    def _reset(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.close()
        self._sock, self._stream, self._connected = None, None, False

    def close(self) -> None:
        self._reset()


class SerialEndpoint:
    """A serial line (or a pty), raw 8N1, non-blocking."""

    def __init__(self, spec: str, make_parser: Callable[[], Parser], clock: Callable[[], float]) -> None:
        text = spec.removeprefix("serial:")
        device, _, baud_text = text.partition(":")
        baud = int(baud_text) if baud_text else DEFAULT_BAUD
        if not device or baud not in _BAUDS:
            raise ValueError(f"MAVLink endpoint '{spec}': expected serial:/dev/ttyX[:BAUD], "
                             f"BAUD one of {sorted(_BAUDS)}")
        try:
            self._fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot open serial {device}: {exc.strerror}") from exc
        self.device = device
        attrs = termios.tcgetattr(self._fd)
        attrs[0] = 0  # iflag: no translation, no flow control
        attrs[1] = 0  # oflag: raw output
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL  # 8N1, no modem control
        attrs[3] = 0  # lflag: no echo, no canonical mode, no signals
        attrs[4] = attrs[5] = _BAUDS[baud]
        attrs[6][termios.VMIN] = 0
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        self._stream = _Stream(lambda: os.read(self._fd, _READ_SIZE), lambda b: os.write(self._fd, b),
                               make_parser())
        self.new_peer = True

    @property
    def address(self) -> tuple[str, int]:
        """(device, 0)."""
        return self.device, 0

    def receive(self) -> Received:
        try:
            data = self._stream.read()
        except (BlockingIOError, OSError):
            return []
        return [(self._stream.parser, data)] if data else []

    def write(self, buf: bytes) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            self._stream.send(buf)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._fd)


def _reader(sock: socket.socket) -> Callable[[], bytes]:
    def read() -> bytes:
        return sock.recv(_READ_SIZE)
    return read


def _nonblocking_send(sock: socket.socket) -> Callable[[bytes], int]:
    def send(data: bytes) -> int:
        try:
            return sock.send(data)
        except BlockingIOError:
            return 0
    return send


class MultiEndpoint:
    """Several transports as one: receive from all, write to all."""

    def __init__(self, parts: list[Any]) -> None:
        self.parts = parts

    @property
    def address(self) -> tuple[str, int]:
        """The first transport's address."""
        return self.parts[0].address

    @property
    def new_peer(self) -> bool:
        """A new peer appeared on any transport."""
        return any(p.new_peer for p in self.parts)

    @new_peer.setter
    def new_peer(self, value: bool) -> None:
        for p in self.parts:
            p.new_peer = value

    def receive(self) -> Received:
        out: Received = []
        for p in self.parts:
            out += p.receive()
        return out

    def write(self, buf: bytes) -> None:
        for p in self.parts:
            p.write(buf)

    def close(self) -> None:
        for p in self.parts:
            with contextlib.suppress(OSError):
                p.close()


_TRANSPORTS: dict[str, Callable[[str, Callable[[], Parser], Callable[[], float]], Any]] = {
    "udpin:": UdpEndpoint, "udp:": UdpEndpoint, "udpout:": UdpOutEndpoint, "tcpin:": TcpInEndpoint,
    "tcp:": TcpOutEndpoint, "tcpout:": TcpOutEndpoint, "serial:": SerialEndpoint,
}


def open_endpoint(spec: str, make_parser: Callable[[], Parser], clock: Callable[[], float]) -> Any:
    """The transport(s) ``spec`` names (comma-separated for several); ValueError names a bad one."""
    parts: list[Any] = []
    try:
        for item in (s.strip() for s in spec.split(",")):
            prefix = next((p for p in _TRANSPORTS if item.startswith(p)), None)
            if prefix is None:
                parse_endpoint(item)  # a bare HOST:PORT is udpin (ValueError if not even that)
                prefix = "udpin:"
            parts.append(_TRANSPORTS[prefix](item, make_parser, clock))
    except BaseException:
        for p in parts:
            p.close()
        raise
    return parts[0] if len(parts) == 1 else MultiEndpoint(parts)
