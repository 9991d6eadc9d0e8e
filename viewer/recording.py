"""rerun recordings of haptic runs: full-rate signals, sent in columns, with a paper-like layout.

Two entry points share one entity layout and one blueprint:

* :func:`save_run` writes a finished log (``haptic pulses --save``, ``haptic table1 --save``) in
  one go.
* :class:`Recorder` records a live session (``haptic serve --save``): the simulation thread
  appends rows to a ring buffer (:meth:`Recorder.append`, ~1 us, no rerun call), and a flusher
  thread sends what arrived with ``send_columns`` at ~30 Hz. :meth:`Recorder.close` (also on
  Ctrl-C and at interpreter exit) flushes the tail and closes the file.

The signals dict
----------------
``signals: dict[str, np.ndarray]`` maps a key to an array sampled at ``times_s`` (N,) [s]:
shape (N,) for one axis or (N, k) for k axes (columns named by ``axis_names``, default
``x, y, z, roll, pitch, yaw``). A key is ``"[prefix/]name"``; the optional prefix (e.g. a run or
configuration, ``"pd_sm/f_felt_n"``) becomes part of the entity path, so several runs go in one
file. The name picks the view:

=================  =====================================  ================================
name               meaning                                view
=================  =====================================  ================================
``v_m_per_s``      measured velocity v [m/s]              Velocity vs reference (Figs. 10-19)
``v_ref_m_per_s``  reference-model velocity v_hat [m/s]   Velocity vs reference
``f_in_n``         operator-side input force F_in [N]     F_sys vs F_in (Figs. 20-23)
``f_sys_n``        mechanism input F_sys [N]              F_sys vs F_in
``f_comp_n``       compensation force F_comp [N]          F_sys vs F_in
``f_felt_n``       force felt by the operator [N]         Force felt per axis (Table 1), with
                                                          the 0.01 N perception threshold; with
                                                          >= 3 columns also the 3-D force space
                                                          (Fig. 25)
``s_m_per_s``      sliding variable s = v - v_hat [m/s]   Sliding variable
``pos_m``          handle position [m], world frame       Position; with >= 3 columns also the
                                                          3-D trajectory trail (Fig. 24)
anything else      any unit (say it in the name)          Other signals
=================  =====================================  ================================

Entities: ``/plots/<view>/<prefix>/<name>`` (``Scalars``, one line per column, ``MinMax``
aggregation so sliding-mode chattering stays visible when zoomed out), ``/world/<prefix>/handle``
and ``/force_space/<prefix>/f_felt`` (``Points3D``), ``/params`` (a markdown table of the run's
parameters). Timeline: ``sim_time`` (a duration, seconds from the start of the run).
"""

from __future__ import annotations

import atexit
import threading
import time
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from viewer.ring import SignalRing

__all__ = [
    "PERCEPTION_THRESHOLD_N",
    "SIGNAL_VIEWS",
    "TIMELINE",
    "Recorder",
    "entity_path",
    "paper_blueprint",
    "runlog_signals",
    "save_run",
]

#: Timeline name used in every recording.
TIMELINE = "sim_time"

#: "A force of less than 0.01 N is already so small that it is hardly perceived" (Sect. 6).
PERCEPTION_THRESHOLD_N = 0.01

_DEFAULT_AXES = ("x", "y", "z", "roll", "pitch", "yaw")

#: Signal name -> view key (see the module docstring).
SIGNAL_VIEWS: dict[str, str] = {
    "v_m_per_s": "velocity",
    "v_ref_m_per_s": "velocity",
    "f_in_n": "force",
    "f_sys_n": "force",
    "f_comp_n": "force",
    "f_felt_n": "felt",
    "s_m_per_s": "sliding",
    "pos_m": "position",
}

_VIEW_TITLES = {
    "velocity": "Velocity vs reference (Figs. 10-19) [m/s]",
    "force": "F_sys vs F_in (Figs. 20-23) [N]",
    "felt": "Force felt per axis (Table 1) [N]",
    "sliding": "Sliding variable s = v - v_hat [m/s]",
    "position": "Handle position [m]",
    "other": "Other signals",
}

# One colour per signal name; columns of one signal are shaded from it.
_COLORS = {
    "v_m_per_s": (31, 119, 180),
    "v_ref_m_per_s": (255, 127, 14),
    "f_in_n": (31, 119, 180),
    "f_sys_n": (214, 39, 40),
    "f_comp_n": (255, 160, 40),
    "f_felt_n": (214, 39, 40),
    "s_m_per_s": (44, 160, 44),
    "pos_m": (148, 103, 189),
}
_AXIS_COLORS = [(214, 39, 40), (44, 160, 44), (31, 119, 180), (148, 103, 189), (140, 86, 75), (227, 119, 194)]


def _split(key: str) -> tuple[str, str]:
    prefix, _, name = key.rpartition("/")
    return prefix.strip("/"), name


def entity_path(key: str) -> str:
    """Entity path of a signals-dict key: ``"pd_sm/f_felt_n"`` -> ``"/plots/felt/pd_sm/f_felt_n"``."""
    prefix, name = _split(key)
    view = SIGNAL_VIEWS.get(name, "other")
    return "/".join(p for p in ("/plots", view, prefix, name) if p)


def _column_names(name: str, width: int, axis_names: Sequence[str] | None) -> list[str]:
    axes = list(axis_names) if axis_names is not None else list(_DEFAULT_AXES)
    if width == 1:
        return [name]
    if len(axes) < width:
        axes = axes + [f"c{i}" for i in range(len(axes), width)]
    return [f"{name}[{a}]" for a in axes[:width]]


def _colors(name: str, width: int) -> list[tuple[int, int, int]]:
    if width == 1:
        return [_COLORS.get(name, (100, 100, 100))]
    return [_AXIS_COLORS[i % len(_AXIS_COLORS)] for i in range(width)]


@dataclass(frozen=True, slots=True)
class _Channel:
    key: str
    width: int
    start: int  # first column in the row
    path: str
    names: tuple[str, ...]


def _channels(widths: Mapping[str, int], axis_names: Sequence[str] | None) -> list[_Channel]:
    out, col = [], 0
    for key, width in widths.items():
        if width < 1:
            raise ValueError(f"signal {key!r} has no columns")
        _, name = _split(key)
        out.append(_Channel(key, int(width), col, entity_path(key), tuple(_column_names(name, width, axis_names))))
        col += int(width)
    return out


def paper_blueprint(views: Sequence[str] = ("velocity", "force", "felt", "sliding"), *, trail: bool = True):
    """The paper-like layout: 3-D trajectory and force space on the left, time series on the right.

    Args:
        views: view keys (``SIGNAL_VIEWS`` values or ``"other"``) to show, top to bottom.
        trail: show the whole history in the 3-D views (Figs. 24-25), else only the cursor time.
    """
    import rerun as rr
    import rerun.blueprint as rrb

    time_ranges = None
    if trail:
        time_ranges = [
            rrb.VisibleTimeRange(
                TIMELINE,
                start=rrb.TimeRangeBoundary.infinite(),
                end=rrb.TimeRangeBoundary.cursor_relative(),
            )
        ]
    space = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="Handle trajectory (Fig. 24)", time_ranges=time_ranges),
        rrb.Spatial3DView(origin="/force_space", name="Force felt, 3-D (Fig. 25)", time_ranges=time_ranges),
        rrb.TextDocumentView(origin="/params", name="Parameters"),
        row_shares=[3, 3, 1],
    )
    series = rrb.Vertical(
        *[rrb.TimeSeriesView(origin=f"/plots/{v}", name=_VIEW_TITLES.get(v, v)) for v in views]
    )
    del rr
    return rrb.Blueprint(rrb.Horizontal(space, series, column_shares=[2, 3]), collapse_panels=True)


def _params_markdown(params: Mapping[str, object]) -> str:
    lines = ["| parameter | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in params.items()]
    return "\n".join(lines)


def _log_static(rec, channels: Sequence[_Channel], params: Mapping[str, object] | None, views: Sequence[str]) -> None:
    import rerun as rr

    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("/force_space", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for ch in channels:
        _, name = _split(ch.key)
        rec.log(
            ch.path,
            rr.SeriesLines(names=list(ch.names), colors=_colors(name, ch.width), aggregation_policy="MinMax"),
            static=True,
        )
    if "felt" in views:
        rec.log(
            "/plots/felt/perception_threshold",
            rr.SeriesLines(
                names=["+0.01 N threshold", "-0.01 N threshold"],
                colors=[(120, 120, 120), (120, 120, 120)],
                widths=[0.5, 0.5],
            ),
            static=True,
        )
    rec.log("/params", rr.TextDocument(_params_markdown(params or {}), media_type="text/markdown"), static=True)


def _send(rec, channels: Sequence[_Channel], t_s: np.ndarray, rows: np.ndarray) -> None:
    """Send rows (n, width) sampled at t_s (n,) as columns, one call per entity."""
    import rerun as rr

    if t_s.shape[0] == 0:
        return
    index = [rr.TimeColumn(TIMELINE, duration=t_s)]
    for ch in channels:
        block = rows[:, ch.start : ch.start + ch.width]
        rec.send_columns(ch.path, indexes=index, columns=rr.Scalars.columns(scalars=block))
        prefix, name = _split(ch.key)
        if ch.width >= 3 and name in ("pos_m", "f_felt_n"):
            root = "/world" if name == "pos_m" else "/force_space"
            leaf = "handle" if name == "pos_m" else "f_felt"
            path = "/".join(p for p in (root, prefix, leaf) if p)
            color = (148, 103, 189) if name == "pos_m" else (214, 39, 40)
            n = t_s.shape[0]
            rec.send_columns(
                path,
                indexes=index,
                columns=rr.Points3D.columns(
                    positions=np.ascontiguousarray(block[:, :3]),
                    radii=np.full(n, 0.002 if name == "pos_m" else 0.0005),
                    colors=np.tile(np.array(color, dtype=np.uint8), (n, 1)),
                ),
            )


def _send_threshold(rec, t0_s: float, t1_s: float) -> None:
    import rerun as rr

    t = np.array([t0_s, t1_s])
    rec.send_columns(
        "/plots/felt/perception_threshold",
        indexes=[rr.TimeColumn(TIMELINE, duration=t)],
        columns=rr.Scalars.columns(
            scalars=np.array([[PERCEPTION_THRESHOLD_N, -PERCEPTION_THRESHOLD_N]] * 2)
        ),
    )


def _views_for(channels: Sequence[_Channel]) -> list[str]:
    order = ["velocity", "force", "felt", "sliding", "position", "other"]
    present = {ch.path.split("/")[2] for ch in channels}
    return [v for v in order if v in present]


def _open_stream(path: str | Path, application_id: str, recording_id: str | None):
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_sinks(rr.FileSink(str(path)))
    return rec


def save_run(
    path: str | Path,
    signals: Mapping[str, np.ndarray],
    times_s: np.ndarray,
    *,
    axis_names: Sequence[str] | None = None,
    params: Mapping[str, object] | None = None,
    application_id: str = "haptic",
    recording_id: str | None = None,
) -> Path:
    """Write a finished run to ``path`` (.rrd) with the paper-like blueprint.

    Args:
        path: output file; parent folders are created.
        signals: key -> (N,) or (N, k) array sampled at ``times_s`` (see the module docstring).
        times_s: (N,) [s] sample times, from the start of the run.
        axis_names: column names for (N, k) arrays (default ``x, y, z, roll, pitch, yaw``).
        params: run parameters shown in the ``/params`` panel (mode, Gamma, friction law ...).
        application_id: rerun application id.
        recording_id: rerun recording id (default: random).

    Returns:
        The path written.

    Raises:
        ValueError: an array's length differs from ``times_s`` or the dict is empty.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if not signals:
        raise ValueError("save_run needs at least one signal")
    arrays: dict[str, np.ndarray] = {}
    for key, value in signals.items():
        a = np.asarray(value, dtype=np.float64)
        a = a.reshape(-1, 1) if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[0] != t.shape[0]:
            raise ValueError(f"signal {key!r} has shape {np.shape(value)}, expected ({t.shape[0]},) or ({t.shape[0]}, k)")
        arrays[key] = a
    channels = _channels({k: a.shape[1] for k, a in arrays.items()}, axis_names)
    rows = np.concatenate([arrays[ch.key] for ch in channels], axis=1)
    views = _views_for(channels)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = _open_stream(path, application_id, recording_id)
    try:
        rec.send_blueprint(paper_blueprint(views))
        _log_static(rec, channels, params, views)
        _send(rec, channels, t, rows)
        if "felt" in views and t.shape[0]:
            _send_threshold(rec, float(t[0]), float(t[-1]))
    finally:
        rec.flush()
        rec.disconnect()
    return path


#: ``haptic.bilateral.RunLog`` field -> signals-dict name (see the module docstring's table).
RUNLOG_NAMES = {
    "operator_force": "f_felt_n",
    "master_pos": "pos_m",
    "intended_pos": "intended_pos_m",
    "motor_force": "f_mot_n",
    "slave_pos": "slave_pos_m",
    "slave_ref": "slave_ref_m",
    "slave_force": "slave_force_n",
    "scaled_force": "scaled_force_n",
}


def runlog_signals(log, prefix: str = "") -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Signals dict and times of a ``haptic.bilateral.RunLog`` (all six axes per signal).

    For ``haptic table1 --save``: ``save_run(path, {**runlog_signals(log_none, "none")[0], ...},
    times_s)``, one prefix per configuration.

    Returns:
        ``(signals, times_s)`` with ``times_s = k * log.dt_s``.
    """
    n = int(log.n_steps) if getattr(log, "n_steps", 0) else int(np.asarray(log.operator_force).shape[0])
    pre = f"{prefix.strip('/')}/" if prefix else ""
    signals = {f"{pre}{name}": np.asarray(getattr(log, field))[:n] for field, name in RUNLOG_NAMES.items()}
    return signals, np.arange(n) * float(log.dt_s)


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
