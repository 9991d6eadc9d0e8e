"""Seeded link-fault injection for UDP sockets (tests and ``--inject-loss`` / ``--inject-delay-ms``).

``FaultyLink`` sits in front of ``socket.sendto``: each datagram may be dropped, delayed, duplicated,
reordered (held back one extra delay slot) or corrupted (one byte flipped) with the given
probabilities. Delayed datagrams wait in a heap and leave on ``pump()``, which the sender calls
every tick (and ``sendto`` calls too), so no thread is needed.
"""

from __future__ import annotations

import heapq
import math
import random
import time
from dataclasses import dataclass

__all__ = ["LinkFaults", "FaultyLink"]


@dataclass(frozen=True, slots=True, kw_only=True)
class LinkFaults:
    """What to do to outgoing datagrams."""

    loss: float = 0.0
    """Probability of dropping a datagram, 0..1."""
    delay_s: float = 0.0
    """Added one-way delay [s]."""
    jitter_s: float = 0.0
    """Uniform extra delay in [0, jitter_s] [s] (reorders datagrams when larger than their spacing)."""
    duplicate: float = 0.0
    """Probability of sending a datagram twice."""
    corrupt: float = 0.0
    """Probability of flipping one random byte."""
    seed: int = 0
    """RNG seed (runs are repeatable)."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "corrupt"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")

    @property
    def active(self) -> bool:
        """Whether any fault is configured."""
        return bool(self.loss or self.delay_s or self.jitter_s or self.duplicate or self.corrupt)


class FaultyLink:
    """Wraps a UDP socket's ``sendto`` with ``LinkFaults``.

    Args:
        sock: a bound UDP socket.
        faults: what to inject.
        clock: seconds clock (default ``time.monotonic``).
    """

    def __init__(self, sock, faults: LinkFaults, clock=time.monotonic) -> None:
        self.sock = sock
        self.faults = faults
        self.clock = clock
        self._rng = random.Random(faults.seed)
        self._heap: list[tuple[float, int, bytes, object]] = []
        self._n = 0
        self.dropped = 0
        """Datagrams dropped by injection."""
        self.duplicated = 0
        """Datagrams sent twice by injection."""
        self.corrupted = 0
        """Datagrams corrupted by injection."""

    def sendto(self, data: bytes, addr) -> None:
        """Send (or drop / delay / duplicate / corrupt) one datagram."""
        f = self.faults
        rng = self._rng
        if f.loss and rng.random() < f.loss:
            self.dropped += 1
            self.pump()
            return
        if f.corrupt and rng.random() < f.corrupt and data:
            b = bytearray(data)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            data = bytes(b)
            self.corrupted += 1
        copies = 2 if (f.duplicate and rng.random() < f.duplicate) else 1
        self.duplicated += copies - 1
        for _ in range(copies):
            delay = f.delay_s + (rng.random() * f.jitter_s if f.jitter_s else 0.0)
            if delay <= 0.0:
                self._send(data, addr)
            else:
                self._n += 1
                heapq.heappush(self._heap, (self.clock() + delay, self._n, data, addr))
        self.pump()

    def pump(self) -> None:
        """Send every delayed datagram whose time has come."""
        heap = self._heap
        if not heap:
            return
        now = self.clock()
        while heap and heap[0][0] <= now:
            _, _, data, addr = heapq.heappop(heap)
            self._send(data, addr)

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass  # a full buffer or an unreachable peer is a lost datagram, as on a real link

    @property
    def queued(self) -> int:
        """Datagrams waiting in the delay line."""
        return len(self._heap)
