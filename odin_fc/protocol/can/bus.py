"""Open the ODIN CAN bus from one spec string: ``kind:where``.

===============================  ===============================================================
``virtual:<channel>``            python-can's in-process ``virtual`` bus (the default, ``virtual:odin``)
``local:<channel>``              a zero-copy in-process bus (:class:`LocalBus`), for fast SITL runs
``socketcan:<iface>``            Linux SocketCAN, e.g. ``socketcan:vcan0`` or ``socketcan:can0``
``remote:ws://127.0.0.1:PORT/``  a python-can-remote server (two OS processes, no SocketCAN needed)
===============================  ===============================================================

Every python-can bus keeps an unbounded receive queue, filled with every frame the others send
(software filters are applied only when ``recv`` is called): a bus that is opened must be read,
or it grows without limit.
"""

from __future__ import annotations

import os
import queue
import threading
from typing import Any, ClassVar
from urllib.parse import urlparse

import can

DEFAULT_SPEC = "virtual:odin"
BUS_KINDS = ("virtual", "local", "socketcan", "remote")


class BusSpecError(ValueError):
    """A bus spec is malformed, or the bus it names cannot be opened."""


class LocalBus(can.BusABC):
    """In-process bus like python-can's ``virtual``, without its per-receiver ``deepcopy``.

    ``virtual`` spends about 13 µs deep-copying each frame for each receiver; this bus hands
    the same :class:`can.Message` object to every receiver (receivers must not mutate frames)
    and keeps the sender's timestamp (the vehicle clock in SITL). Frames are delivered in send
    order to every other bus on the same channel (and to the sender if ``receive_own_messages``).
    """

    _channels: ClassVar[dict[str, list[LocalBus]]] = {}
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(
        self,
        channel: str = "odin",
        receive_own_messages: bool = False,
        can_filters: Any = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.channel_id = str(channel)
        self.channel_info = f"local in-process bus '{self.channel_id}'"
        self.receive_own_messages = receive_own_messages
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._peers: list[LocalBus] = []
        with LocalBus._lock:
            # Peer lists are replaced, never mutated, so a concurrent send iterates a stable list.
            peers = [*LocalBus._channels.get(self.channel_id, []), self]
            LocalBus._channels[self.channel_id] = peers
            for b in peers:
                b._peers = peers

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel (never blocks: queues are unbounded)."""
        if self._is_shutdown:
            raise can.CanOperationError("LocalBus is shut down")
        for peer in self._peers:
            if peer is not self or self.receive_own_messages:
                peer._queue.put(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, or None after ``timeout`` s (None: wait for ever; 0: do not wait).

        Without filters this skips ``BusABC.recv``'s generic loop (timer, filter test, debug log):
        a SITL tick receives ~25 frames, and that wrapper was a third of each one's cost.
        """
        if self._filters is not None:
            return super().recv(timeout)
        try:
            if timeout is not None and timeout <= 0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            if timeout is not None and timeout <= 0:
                return self._queue.get_nowait(), False
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        """Leave the channel."""
        if self._is_shutdown:
            return
        with LocalBus._lock:
            peers = [b for b in LocalBus._channels.get(self.channel_id, []) if b is not self]
            if peers:
                LocalBus._channels[self.channel_id] = peers
                for b in peers:
                    b._peers = peers
            else:
                LocalBus._channels.pop(self.channel_id, None)
        super().shutdown()


def parse_spec(spec: str) -> tuple[str, str]:
    """Split and check a bus spec; returns (kind, where). Raises :class:`BusSpecError`."""
    if not isinstance(spec, str) or ":" not in spec:
        raise BusSpecError(
            f"bad CAN bus spec {spec!r}: expected KIND:WHERE with KIND one of {', '.join(BUS_KINDS)} "
            "(e.g. virtual:odin, socketcan:vcan0, remote:ws://127.0.0.1:54701/)"
        )
    kind, _, where = spec.partition(":")
    kind = kind.strip().lower()
    where = where.strip()
    if kind not in BUS_KINDS:
        raise BusSpecError(f"bad CAN bus spec {spec!r}: unknown kind '{kind}' (use {', '.join(BUS_KINDS)})")
    if not where:
        raise BusSpecError(f"bad CAN bus spec {spec!r}: nothing after '{kind}:'")
    if kind == "remote":
        url = urlparse(where)
        if url.scheme not in ("ws", "wss") or not url.hostname or url.port is None:
            raise BusSpecError(
                f"bad CAN bus spec {spec!r}: remote needs a websocket URL like ws://127.0.0.1:54701/"
            )
    return kind, where


def socketcan_available(iface: str = "vcan0") -> bool:
    """True when this machine has a SocketCAN network interface named ``iface``."""
    return os.path.exists(f"/sys/class/net/{iface}")


def open_bus(
    spec: str = DEFAULT_SPEC,
    *,
    receive_own_messages: bool = False,
    can_filters: Any = None,
) -> can.BusABC:
    """Open the bus named by ``spec`` (see the module docstring). Raises :class:`BusSpecError`."""
    kind, where = parse_spec(spec)
    common: dict[str, Any] = {"receive_own_messages": receive_own_messages, "can_filters": can_filters}
    if kind == "local":
        return LocalBus(channel=where, **common)
    if kind == "virtual":
        # preserve_timestamps: frames carry the sender's (vehicle-clock) timestamp.
        return can.Bus(interface="virtual", channel=where, preserve_timestamps=True, **common)
    if kind == "socketcan":
        if not socketcan_available(where):
            raise BusSpecError(
                f"CAN bus {spec!r}: no SocketCAN interface '{where}' on this machine "
                f"(create a virtual one: sudo ip link add dev {where} type vcan && "
                f"sudo ip link set up {where})"
            )
        try:
            return can.Bus(interface="socketcan", channel=where, **common)
        except (OSError, can.CanError) as exc:
            raise BusSpecError(f"CAN bus {spec!r}: cannot open SocketCAN '{where}': {exc}") from exc
    try:
        return can.Bus(channel=where, interface="remote", **common)
    except Exception as exc:  # can_remote raises assorted errors (socket, RemoteError) when refused
        raise BusSpecError(
            f"CAN bus {spec!r}: no python-can-remote server answers at {where} ({exc}); start one with "
            "python -m can_remote -i virtual -c 0 -H 127.0.0.1 -p PORT"
        ) from exc
