"""A lossy UDP relay for link tests: sits between a ground station and a vehicle and drops packets.

The ground station connects to the relay's port (``udpout:127.0.0.1:<relay port>``); the relay
forwards to the vehicle from its own socket and sends the vehicle's answers back to the last
ground address it heard. Each datagram is dropped with probability ``loss`` (per direction),
from a seeded random generator, so a test run is reproducible up to thread timing.
"""

from __future__ import annotations

import random
import select
import socket
import threading


class LossyRelay:
    """Loopback UDP relay with independent random loss in both directions; a context manager."""

    def __init__(self, vehicle: tuple[str, int], loss: float = 0.3, seed: int = 0,
                 host: str = "127.0.0.1") -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss: {loss} is not a probability in [0, 1)")
        self.vehicle = vehicle
        self.loss = loss
        self._rng = random.Random(seed)
        self._ground_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._ground_side.bind((host, 0))
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind((host, 0))
        self._ground_addr: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-relay", daemon=True)
        self.forwarded = {"up": 0, "down": 0}
        self.dropped = {"up": 0, "down": 0}

    @property
    def port(self) -> int:
        """The port a ground station connects to."""
        return int(self._ground_side.getsockname()[1])

    def start(self) -> LossyRelay:
        """Start relaying in a background thread."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop and close the sockets."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._ground_side.close()
        self._vehicle_side.close()

    def __enter__(self) -> LossyRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _drop(self, direction: str) -> bool:
        if self._rng.random() < self.loss:
            self.dropped[direction] += 1
            return True
        self.forwarded[direction] += 1
        return False

    def _run(self) -> None:
        socks = [self._ground_side, self._vehicle_side]
        while not self._stop.is_set():
            readable, _, _ = select.select(socks, [], [], 0.05)
            for sock in readable:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue  # ICMP errors from a peer that went away
                try:
                    if sock is self._ground_side:
                        self._ground_addr = addr
                        if not self._drop("up"):
                            self._vehicle_side.sendto(data, self.vehicle)
                    elif self._ground_addr is not None and not self._drop("down"):
                        self._ground_side.sendto(data, self._ground_addr)
                except OSError:
                    pass  # a peer not listening (yet): the packet is lost, as on a real link
