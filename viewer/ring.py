"""Single-producer ring buffer of fixed-width sample rows (sim thread -> viewer / recorder threads).

The simulation thread appends one row per control period with :meth:`SignalRing.append`, a single
numpy row copy and an integer store (no locks, no allocation). Readers keep their own absolute
sample counter and call :meth:`SignalRing.read_since` (every sample, for the recorder) or
:meth:`SignalRing.latest` (a window, for the live plots). Under CPython a reader sees the counter
only after the row it counts was written, because the producer writes the row first; a reader
that falls more than ``capacity`` rows behind loses the overwritten rows and is told how many.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SignalRing", "minmax_decimate"]


class SignalRing:
    """Ring of ``capacity`` rows of ``width`` float64 values plus a time column.

    Args:
        width: number of values per row.
        capacity: number of rows kept.
    """

    __slots__ = ("width", "capacity", "_t", "_rows", "_count")

    def __init__(self, width: int, capacity: int, *, buffer=None) -> None:
        if width < 1 or capacity < 2:
            raise ValueError(f"SignalRing needs width >= 1 and capacity >= 2, got {width}, {capacity}")
        self.width = int(width)
        self.capacity = int(capacity)
        if buffer is None:
            buffer = bytearray(self.nbytes(width, capacity))
        # Layout: count (int64), t (capacity,), rows (capacity, width): one block, so it can live in
        # shared memory and be read by another process (aligned int64 stores are atomic on x86-64
        # and aarch64, and the row is stored before the count).
        self._count = np.frombuffer(buffer, dtype=np.int64, count=1, offset=0)
        self._t = np.frombuffer(buffer, dtype=np.float64, count=self.capacity, offset=8)
        self._rows = np.frombuffer(
            buffer, dtype=np.float64, count=self.capacity * self.width, offset=8 + 8 * self.capacity
        ).reshape(self.capacity, self.width)

    @staticmethod
    def nbytes(width: int, capacity: int) -> int:
        """Bytes of the block a ring of this size needs (for ``buffer=``)."""
        return 8 + 8 * capacity * (1 + width)

    @property
    def count(self) -> int:
        """Number of rows ever appended (absolute sample counter)."""
        return int(self._count[0])

    def append(self, t_s: float, row: np.ndarray) -> None:
        """Append one sample: time ``t_s`` [s] and ``row`` (width,)."""
        c = self._count
        n = int(c[0])
        i = n % self.capacity
        self._t[i] = t_s
        self._rows[i] = row
        c[0] = n + 1  # published last: readers never see a half-written row

    def clear(self) -> None:
        """Forget every row (call from the producer thread, or while it is paused)."""
        self._count[0] = 0

    def read_since(self, start: int) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Rows appended since absolute index ``start``.

        Returns:
            ``(t_s (n,), rows (n, width), next_start, lost)``: copies of the rows, the counter
            to pass next time, and how many rows were overwritten before this read.
        """
        end = self.count
        lost = 0
        if end - start > self.capacity:
            lost = end - start - self.capacity
            start = end - self.capacity
        if start > end:  # ring was cleared
            start = 0
            end = self.count
        idx = np.arange(start, end) % self.capacity
        return self._t[idx], self._rows[idx], end, lost

    def latest(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The last ``min(n, available)`` rows as copies ``(t_s (m,), rows (m, width))``."""
        end = self.count
        n = min(int(n), end, self.capacity)
        idx = np.arange(end - n, end) % self.capacity
        return self._t[idx], self._rows[idx]


def minmax_decimate(t: np.ndarray, y: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Reduce ``(t (n,), y (n, k))`` to at most ``max_points`` rows keeping each bin's min and max.

    A plain stride would alias the sliding-mode chattering away; min/max per bin keeps the band
    visible, like rerun's ``MinMax`` aggregation. Each bin contributes two rows (its min and its
    max per column, at the bin's first and last time).
    """
    n = t.shape[0]
    if n <= max_points or max_points < 4:
        return t, y
    bins = max_points // 2
    per = n // bins
    m = bins * per
    start = n - m  # keep the newest samples whole
    yb = y[start:].reshape(bins, per, -1)
    tb = t[start:].reshape(bins, per)
    out_y = np.empty((bins, 2, y.shape[1]))
    out_y[:, 0] = yb.min(axis=1)
    out_y[:, 1] = yb.max(axis=1)
    out_t = np.empty((bins, 2))
    out_t[:, 0] = tb[:, 0]
    out_t[:, 1] = tb[:, -1]
    return out_t.reshape(-1), out_y.reshape(-1, y.shape[1])
