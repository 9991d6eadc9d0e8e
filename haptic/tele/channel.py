"""The communication channel between master and slave: delay, jitter, loss, reordering, duplication.

A :class:`Channel` carries one direction of the tele link, one message per control period, in
ticks of the control period ``dt_s``. A message sent at tick ``k`` is due at time
``k dt + delay(k dt) + jitter`` and is handed to the receiver at the first tick at or after that
time (the receiver polls once per period, as a real loop does). ``delay(t) = delay_s +
delay_variation_s sin(2 pi delay_variation_hz t)`` is the time-varying part (a route that
changes, a congested switch); ``jitter_s`` is a uniform random extra in ``[0, jitter_s)``, which
reorders messages once it exceeds a period; ``loss`` and ``duplicate`` are probabilities per
message (a duplicate travels on its own jittered delay). All draws come from one seeded
``numpy.random.Generator``, so a run is repeatable.

The same parameters drive the UDP slave's fault injection (``haptic slave --delay-ms ...``), so an
in-process run and a run across loopback see the same channel.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ChannelParams", "Channel", "round_trip"]


@dataclass(frozen=True, slots=True, kw_only=True)
class ChannelParams:
    """One direction of the link (module docstring). All times in seconds."""

    delay_s: float = 0.0
    """Mean one-way delay [s]."""
    delay_variation_s: float = 0.0
    """Amplitude of the sinusoidal delay variation [s] (time-varying delay; must not exceed ``delay_s``)."""
    delay_variation_hz: float = 0.5
    """Frequency of the delay variation [Hz]."""
    jitter_s: float = 0.0
    """Uniform random extra delay in ``[0, jitter_s)`` per message [s]."""
    loss: float = 0.0
    """Probability that a message is lost, 0 to 1."""
    duplicate: float = 0.0
    """Probability that a message arrives twice, 0 to 1."""
    seed: int = 0
    """Seed of the channel's random draws."""

    def __post_init__(self) -> None:
        for name in ("delay_s", "delay_variation_s", "jitter_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"channel {name} must be a finite number >= 0 s, got {v!r}")
        if self.delay_variation_s > self.delay_s:
            raise ValueError(f"channel delay_variation_s {self.delay_variation_s!r} s exceeds delay_s "
                             f"{self.delay_s!r} s (the delay would go negative)")
        if not (math.isfinite(self.delay_variation_hz) and self.delay_variation_hz > 0.0):
            raise ValueError(f"channel delay_variation_hz must be finite and > 0, got {self.delay_variation_hz!r}")
        for name in ("loss", "duplicate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"channel {name} must be a probability from 0 to 1, got {v!r}")

    @property
    def ideal(self) -> bool:
        """True when the channel delivers every message at the tick it was sent."""
        return (self.delay_s == 0.0 and self.jitter_s == 0.0 and self.loss == 0.0 and self.duplicate == 0.0)

    def summary(self) -> dict:
        """JSON-ready record of the parameters."""
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


def round_trip(delay_ms: float = 0.0, loss: float = 0.0, *, jitter_ms: float = 0.0, variation_ms: float = 0.0,
               duplicate: float = 0.0, seed: int = 0) -> tuple[ChannelParams, ChannelParams]:
    """(master -> slave, slave -> master) channels for a round-trip delay split evenly in two.

    ``loss`` applies to each direction; the two directions draw from different seeds.
    """
    if not (math.isfinite(delay_ms) and delay_ms >= 0.0):
        raise ValueError(f"round-trip delay must be a finite number >= 0 ms, got {delay_ms!r}")
    one_way = 0.5e-3 * delay_ms
    common = dict(delay_s=one_way, delay_variation_s=0.5e-3 * variation_ms, jitter_s=0.5e-3 * jitter_ms,
                  loss=loss, duplicate=duplicate)
    return ChannelParams(**common, seed=2 * seed), ChannelParams(**common, seed=2 * seed + 1)


class Channel:
    """One direction of the link, in ticks (module docstring).

    ``send(k, msg)`` at tick ``k``; ``receive(k)`` returns the messages due by tick ``k`` in the
    order they arrive (ties in the order sent). Messages are copied on send.
    """

    def __init__(self, params: ChannelParams, dt_s: float) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"channel period must be > 0 s, got {dt_s!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.reset()

    def reset(self) -> None:
        """Empty, with the random draws restarted from the seed."""
        self._rng = np.random.default_rng(self.params.seed)
        self._queue: list[tuple[int, int, np.ndarray]] = []
        self._n = 0
        self.sent = 0
        self.lost = 0
        self.duplicated = 0
        self.delivered = 0

    def _due_tick(self, k: int) -> int:
        p = self.params
        d = p.delay_s
        if p.delay_variation_s:
            d += p.delay_variation_s * math.sin(2.0 * math.pi * p.delay_variation_hz * k * self.dt_s)
        if p.jitter_s:
            d += p.jitter_s * float(self._rng.random())
        # the first poll at or after the due time (a hair of tolerance for 0.4 ms x 5 = 2 ms in floats)
        return k + max(0, math.ceil(d / self.dt_s - 1e-9))

    def send(self, k: int, msg: np.ndarray) -> None:
        """Hand ``msg`` (copied) to the channel at tick ``k``."""
        p = self.params
        self.sent += 1
        if p.loss and float(self._rng.random()) < p.loss:
            self.lost += 1
            return
        copies = 1
        if p.duplicate and float(self._rng.random()) < p.duplicate:
            copies = 2
            self.duplicated += 1
        m = np.array(msg, dtype=float)
        for _ in range(copies):
            heapq.heappush(self._queue, (self._due_tick(k), self._n, m))
            self._n += 1

    def receive(self, k: int) -> list[np.ndarray]:
        """The messages due by tick ``k``, in arrival order (possibly none)."""
        q = self._queue
        out = []
        while q and q[0][0] <= k:
            out.append(heapq.heappop(q)[2])
        self.delivered += len(out)
        return out

    @property
    def in_flight(self) -> int:
        """Messages sent and not yet received."""
        return len(self._queue)

    def stats(self) -> dict:
        """Counters: sent, lost, duplicated, delivered, in flight."""
        return {"sent": self.sent, "lost": self.lost, "duplicated": self.duplicated, "delivered": self.delivered,
                "in_flight": self.in_flight}
