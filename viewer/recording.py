"""The live rerun recorder of ``haptic serve --save`` (:class:`Recorder`): the simulation thread
appends rows to a ring buffer (:meth:`Recorder.append`, ~1 us, no rerun call), and a flusher
thread sends what arrived with ``send_columns`` at ~30 Hz. :meth:`Recorder.close` (also on Ctrl-C
and at interpreter exit) flushes the tail and closes the file.

The entity layout, the blueprint, the signals dict and the file writers (:func:`save_run`,
:class:`RunFileWriter`) are ``haptic.recording``'s, the signal guard ``haptic.interrupts``'s; both
are re-exported here under their old names.
"""

from __future__ import annotations

import atexit
import threading
import time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from haptic.interrupts import InterruptGuard, SignalInterrupt
from haptic.recording import (
    AXIS_COLOR_KEY,
    PERCEPTION_THRESHOLD_N,
    LEGACY_NAMES,
    RECORD_SIGNALS,
    SIGNAL_VIEWS,
    TIMELINE,
    VIEWS,
    RunFileWriter,
    _channels,
    _log_static,
    _open_stream,
    _params_markdown,
    _send,
    _send_threshold,
    _views_for,
    entity_path,
    paper_blueprint,
    record_signals,
    save_run,
    views_for_names,
)
from viewer.ring import SignalRing

__all__ = [
    "AXIS_COLOR_KEY",
    "PERCEPTION_THRESHOLD_N",
    "SIGNAL_VIEWS",
    "TIMELINE",
    "VIEWS",
    "InterruptGuard",
    "LEGACY_NAMES",
    "RECORD_SIGNALS",
    "Recorder",
    "RunFileWriter",
    "SignalInterrupt",
    "entity_path",
    "paper_blueprint",
    "record_signals",
    "save_run",
    "views_for_names",
]


class Recorder:
    """Live full-rate recorder: ring buffer on the producer side, ``send_columns`` on a thread.

    Args:
        path: output .rrd file.
        signals: ordered key -> number of columns; a row passed to :meth:`append` is these columns
            concatenated in this order (keys as in the module docstring).
        ring: an existing ring to drain (e.g. the one the viewer also reads); its width must equal
            the total columns. Default: a private ring of ``capacity`` rows.
        capacity: rows in the private ring (default 4 s at 2.5 kHz; the flusher drains every
            ``1/flush_hz`` s, so it only overflows if the flusher stalls for seconds).
        flush_hz: how often the flusher sends.
        axis_names, params, application_id, recording_id: as in :func:`save_run`.

    Use as a context manager or call :meth:`close`; both flush what was buffered.
    """

    def __init__(
        self,
        path: str | Path,
        signals: Mapping[str, int],
        *,
        ring: SignalRing | None = None,
        capacity: int = 10_000,
        flush_hz: float = 30.0,
        axis_names: Sequence[str] | None = None,
        params: Mapping[str, object] | None = None,
        application_id: str = "haptic",
        recording_id: str | None = None,
    ) -> None:
        self.channels = _channels(signals, axis_names)
        width = sum(ch.width for ch in self.channels)
        if ring is not None and ring.width != width:
            raise ValueError(f"ring width {ring.width} does not match the signals' {width} columns")
        self.ring = ring if ring is not None else SignalRing(width, capacity)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_period_s = 1.0 / flush_hz
        self.samples_written = 0
        """Rows sent so far."""
        self.samples_lost = 0
        """Rows overwritten in the ring before the flusher read them."""
        self._views = _views_for(self.channels)
        self._rec = _open_stream(self.path, application_id, recording_id)
        self._rec.send_blueprint(paper_blueprint(self._views))
        _log_static(self._rec, self.channels, params, self._views)
        self._next = self.ring.count
        self._t_first: float | None = None
        self._t_last = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="rerun-recorder", daemon=True)
        self._thread.start()
        ref = weakref.ref(self)
        atexit.register(lambda: (r := ref()) is not None and r.close())

    def append(self, t_s: float, row: np.ndarray) -> None:
        """Producer side (the sim thread): one row (width,) at time ``t_s`` [s]. Never blocks."""
        self.ring.append(t_s, row)

    def log_params(self, params: Mapping[str, object]) -> None:
        """Replace the ``/params`` panel (e.g. after a mode change), stamped at the last sample."""
        import rerun as rr

        with self._lock:
            if self._closed:
                return
            self._rec.set_time(TIMELINE, duration=self._t_last)
            self._rec.log("/params", rr.TextDocument(_params_markdown(params), media_type="text/markdown"))

    def flush(self) -> int:
        """Send every row buffered since the last flush; returns how many."""
        with self._lock:
            if self._closed:
                return 0
            t, rows, self._next, lost = self.ring.read_since(self._next)
            self.samples_lost += lost
            if t.shape[0] == 0:
                return 0
            _send(self._rec, self.channels, t, rows)
            if self._t_first is None:
                self._t_first = float(t[0])
            self._t_last = float(t[-1])
            self.samples_written += t.shape[0]
            return t.shape[0]

    def _run(self) -> None:
        while not self._stop.wait(self.flush_period_s):
            try:
                self.flush()
            except Exception:  # noqa: BLE001 - a recorder must never kill the session
                time.sleep(self.flush_period_s)

    def close(self) -> None:
        """Flush the buffered tail, write the threshold lines and close the file (idempotent)."""
        if self._closed:
            return
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self.flush()
        with self._lock:
            self._closed = True
            if "felt" in self._views and self._t_first is not None:
                _send_threshold(self._rec, self._t_first, self._t_last)
            self._rec.flush()
            self._rec.disconnect()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
