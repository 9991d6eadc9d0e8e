"""rerun recordings of haptic runs: full-rate signals, sent in columns, with a paper-like layout.

Three entry points share one entity layout and one blueprint (the third, live one is
``viewer.recording.Recorder``; the signal guard is ``haptic.interrupts``):

* :func:`save_run` writes a finished log in one go (a :class:`RunFileWriter` with one run).
* :class:`RunFileWriter` writes a file run by run (``haptic pulses --save``, ``haptic table1
  --save``): every :meth:`RunFileWriter.add_run` is complete on disk when it returns, and the file
  is finalised (rerun's footer) when the writer closes, so a command that stops on SIGINT or
  SIGTERM keeps every run that completed. :class:`InterruptGuard` turns both signals into one
  ``KeyboardInterrupt`` that never lands inside a write.
* :class:`Recorder` records a live session (``haptic serve --save``): the simulation thread
  appends rows to a ring buffer (:meth:`Recorder.append`, ~1 us, no rerun call), and a flusher
  thread sends what arrived with ``send_columns`` at ~30 Hz. :meth:`Recorder.close` (also on
  Ctrl-C and at interpreter exit) flushes the tail and closes the file.

The signals dict
----------------
``signals: dict[str, np.ndarray]`` maps a key to an array sampled at ``times_s`` (N,) [s]:
shape (N,) for one axis or (N, k) for k axes (columns named by ``axis_names``, default
``x, y, z, roll, pitch, yaw``). A key is ``"[prefix/]name"``; the optional prefix (e.g. a run or
configuration, ``"pd_sm/f_o"``) becomes part of the entity path, so several runs go in one file.
The name is a ``haptic.loop.SIGNALS`` name (meanings in ``haptic.loop.SIGNAL_DOCS``) and picks the
view; any other name goes to "Other signals" (say its unit in the name):

===========  =====================================  ======================================
name         meaning (SI units)                     view
===========  =====================================  ======================================
``v``        measured velocity v                    Velocity vs reference (Figs. 10-19)
``v_hat``    reference-model velocity v_hat         Velocity vs reference
``f_in``     operator-side input force F_in         F_sys vs F_in (Figs. 20-23)
``f_sys``    mechanism input F_sys                  F_sys vs F_in
``f_comp``   compensation force F_comp              F_sys vs F_in
``f_o``      force felt by the operator (grip F/T)  Force felt per axis (Table 1), with the
                                                    0.01 N perception threshold; with >= 3
                                                    columns also the 3-D force space (Fig. 25)
``s``        sliding variable s = v - v_hat         Sliding variable
``x_m``      handle position, world frame           Position; with >= 3 columns also the 3-D
                                                    trajectory trail (Fig. 24)
``x_d``      the hand's intended position           Position (lighter colours)
``f_mot``    the force law's motor command          Motor force per axis
``f_act``    what the actuators applied             Motor force per axis
``x_s``      slave position                         Slave position vs reference
``x_s_ref``  slave reference alpha_p x_m            Slave position vs reference (lighter)
``f_r``      environment force on the slave         Slave force and scaled force
``f_rm``     alpha_f F_r, reflected to the master   Slave force and scaled force (lighter)
===========  =====================================  ======================================

Files written before these names were the signals' own (``LEGACY_NAMES``) still open in rerun with
the blueprint they carry; a script that selects their entities by path must use the old names.

Entities: ``/plots/<view>/<prefix>/<name>`` (``Scalars``, one line per column, ``MinMax``
aggregation so sliding-mode chattering stays visible when zoomed out), ``/world/<prefix>/handle``
and ``/force_space/<prefix>/f_o`` (``Points3D``), ``/params`` (a markdown table of the run's
parameters). Timeline: ``sim_time`` (a duration, seconds from the start of the run).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from haptic.interrupts import InterruptGuard

__all__ = [
    "AXIS_COLOR_KEY",
    "PERCEPTION_THRESHOLD_N",
    "SIGNAL_VIEWS",
    "TIMELINE",
    "VIEWS",
    "RunFileWriter",
    "entity_path",
    "paper_blueprint",
    "LEGACY_NAMES",
    "RECORD_SIGNALS",
    "record_signals",
    "save_run",
    "views_for_names",
]

#: Timeline name used in every recording.
TIMELINE = "sim_time"

#: "A force of less than 0.01 N is already so small that it is hardly perceived" (Sect. 6).
PERCEPTION_THRESHOLD_N = 0.01

_DEFAULT_AXES = ("x", "y", "z", "roll", "pitch", "yaw")

#: Signal name -> view key (see the module docstring).
SIGNAL_VIEWS: dict[str, str] = {
    "v": "velocity",
    "v_hat": "velocity",
    "f_in": "force",
    "f_sys": "force",
    "f_comp": "force",
    "f_o": "felt",
    "s": "sliding",
    "x_m": "position",
    "x_d": "position",
    "f_mot": "motor",
    "f_act": "motor",
    "x_s": "slave",
    "x_s_ref": "slave",
    "f_r": "slave_force",
    "f_rm": "slave_force",
}

#: The names recordings used before they took the signals' own (entity paths of older files) ->
#: the signal. ``f_mot_n`` meant ``f_mot`` in ``haptic serve`` recordings and ``f_act`` in
#: ``haptic table1`` / ``haptic bilateral`` ones.
LEGACY_NAMES: dict[str, str] = {
    "v_m_per_s": "v", "v_ref_m_per_s": "v_hat", "f_in_n": "f_in", "f_sys_n": "f_sys", "f_comp_n": "f_comp",
    "f_felt_n": "f_o", "s_m_per_s": "s", "pos_m": "x_m", "intended_pos_m": "x_d", "f_mot_n": "f_mot or f_act",
    "slave_pos_m": "x_s", "slave_ref_m": "x_s_ref", "slave_force_n": "f_r", "scaled_force_n": "f_rm",
}

_VIEW_TITLES = {
    "velocity": "Velocity vs reference (Figs. 10-19) [m/s]",
    "force": "F_sys vs F_in (Figs. 20-23) [N]",
    "felt": "Force felt per axis (Table 1) [N]",
    "sliding": "Sliding variable s = v - v_hat [m/s]",
    "position": "Handle position [m] (light: the hand's intended one)",
    "motor": "Motor force per axis [N, N m]",
    "slave": "Slave position [m] (light: its reference)",
    "slave_force": "Slave force [N] (light: scaled to the master)",
    "other": "Other signals",
}

# One colour per signal name; columns of one signal are shaded from it.
_COLORS = {
    "v": (31, 119, 180),
    "v_hat": (255, 127, 14),
    "f_in": (31, 119, 180),
    "f_sys": (214, 39, 40),
    "f_comp": (255, 160, 40),
    "f_o": (214, 39, 40),
    "s": (44, 160, 44),
    "x_m": (148, 103, 189),
}
_AXIS_COLORS = [(214, 39, 40), (44, 160, 44), (31, 119, 180), (148, 103, 189), (140, 86, 75), (227, 119, 194)]
#: ``_AXIS_COLORS`` in words (the colour key of a view without a legend).
AXIS_COLOR_KEY = "x red, y green, z blue, roll purple, pitch brown, yaw pink"
#: Signals drawn in lighter axis colours beside the measured one of their view.
_SECONDARY = frozenset({"x_d", "x_s_ref", "f_rm"})


def _split(key: str) -> tuple[str, str]:
    prefix, _, name = key.rpartition("/")
    return prefix.strip("/"), name


def entity_path(key: str) -> str:
    """Entity path of a signals-dict key: ``"pd_sm/f_o"`` -> ``"/plots/felt/pd_sm/f_o"``."""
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
    cols = [_AXIS_COLORS[i % len(_AXIS_COLORS)] for i in range(width)]
    if name in _SECONDARY:  # halfway to white: the reference beside the measured signal
        cols = [tuple((c + 255) // 2 for c in col) for col in cols]
    return cols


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


def paper_blueprint(views: Sequence[str] = ("velocity", "force", "felt", "sliding"), *, trail: bool = True,
                    spatial: bool = True, runs: Sequence[str] | None = None,
                    run_labels: Mapping[str, str] | None = None):
    """The paper-like layout: 3-D trajectory and force space on the left, time series on the right.

    Args:
        views: view keys (``SIGNAL_VIEWS`` values or ``"other"``) to show, top to bottom.
        trail: show the whole history in the 3-D views (Figs. 24-25), else only the cursor time.
        spatial: the two 3-D views (off for one-axis runs, which have nothing to show there).
        runs: run prefixes that get a column of views each (``haptic table1``: none / PD / PD +
            SM side by side, each on its own scale); their legends are hidden (a legend over 9-36
            lines covered the start of every plot), the colours are ``AXIS_COLOR_KEY``, said in the
            parameters panel, and hovering names each line.
        run_labels: a column's title per run prefix (default: the prefix).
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
    params = rrb.TextDocumentView(origin="/params", name="Parameters")
    if runs:
        labels = dict(run_labels or {})
        series = rrb.Horizontal(*[
            rrb.Vertical(*[rrb.TimeSeriesView(origin=f"/plots/{v}/{run}", name=f"{labels.get(run, run)}: "
                                              f"{_VIEW_TITLES.get(v, v)}", plot_legend=rrb.PlotLegend(visible=False),
                                              contents=[f"/plots/{v}/{run}/**"]
                                              + (["/plots/felt/perception_threshold"] if v == "felt" else []))
                           for v in views])
            for run in runs])
    else:
        series = rrb.Vertical(
            *[rrb.TimeSeriesView(origin=f"/plots/{v}", name=_VIEW_TITLES.get(v, v)) for v in views]
        )
    del rr
    if not spatial:
        return rrb.Blueprint(rrb.Horizontal(params, series, column_shares=[1, 4]), collapse_panels=True)
    space = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="Handle trajectory (Fig. 24)", time_ranges=time_ranges),
        rrb.Spatial3DView(origin="/force_space", name="Force felt, 3-D (Fig. 25)", time_ranges=time_ranges),
        params,
        row_shares=[3, 3, 1],
    )
    return rrb.Blueprint(rrb.Horizontal(space, series, column_shares=[2, 3 * max(1, len(runs or ()))]),
                         collapse_panels=True)


def _params_markdown(params: Mapping[str, object]) -> str:
    lines = ["| parameter | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in params.items()]
    return "\n".join(lines)


def _log_common_static(rec, params_md: str, views: Sequence[str]) -> None:
    """The static entities every file has: the 3-D frames, the threshold style, ``/params``."""
    import rerun as rr

    rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("/force_space", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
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
    rec.log("/params", rr.TextDocument(params_md, media_type="text/markdown"), static=True)


def _log_series_styles(rec, channels: Sequence[_Channel], colors: Mapping[str, tuple] | None = None) -> None:
    """Static line names, colours (``colors``: one-column overrides by name) and MinMax aggregation."""
    import rerun as rr

    for ch in channels:
        _, name = _split(ch.key)
        cols = [colors[name]] if colors and name in colors and ch.width == 1 else _colors(name, ch.width)
        rec.log(
            ch.path,
            rr.SeriesLines(names=list(ch.names), colors=cols, aggregation_policy="MinMax"),
            static=True,
        )


def _log_static(rec, channels: Sequence[_Channel], params: Mapping[str, object] | None, views: Sequence[str]) -> None:
    _log_common_static(rec, _params_markdown(params or {}), views)
    _log_series_styles(rec, channels)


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
        if ch.width >= 3 and name in ("x_m", "f_o"):
            root = "/world" if name == "x_m" else "/force_space"
            leaf = "handle" if name == "x_m" else "f_o"
            path = "/".join(p for p in (root, prefix, leaf) if p)
            color = (148, 103, 189) if name == "x_m" else (214, 39, 40)
            n = t_s.shape[0]
            rec.send_columns(
                path,
                indexes=index,
                columns=rr.Points3D.columns(
                    positions=np.ascontiguousarray(block[:, :3]),
                    radii=np.full(n, 0.002 if name == "x_m" else 0.0005),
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


#: Every view key, in the blueprint's top-to-bottom order.
VIEWS: tuple[str, ...] = ("velocity", "force", "felt", "motor", "sliding", "position", "slave", "slave_force",
                          "other")


def _views_for(channels: Sequence[_Channel]) -> list[str]:
    present = {ch.path.split("/")[2] for ch in channels}
    return [v for v in VIEWS if v in present]


def views_for_names(names: Iterable[str]) -> list[str]:
    """The views (blueprint order) that signals with these names (``"f_o"``, ...) appear in."""
    present = {SIGNAL_VIEWS.get(_split(n)[1], "other") for n in names}
    return [v for v in VIEWS if v in present]


def _open_stream(path: str | Path, application_id: str, recording_id: str | None):
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.set_sinks(rr.FileSink(str(path)))
    return rec


def _as_columns(signals: Mapping[str, np.ndarray], t: np.ndarray) -> dict[str, np.ndarray]:
    if not signals:
        raise ValueError("a run needs at least one signal, got an empty signals dict")
    arrays: dict[str, np.ndarray] = {}
    for key, value in signals.items():
        a = np.asarray(value, dtype=np.float64)
        a = a.reshape(-1, 1) if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[0] != t.shape[0]:
            raise ValueError(f"signal {key!r} has shape {np.shape(value)}, expected ({t.shape[0]},) or ({t.shape[0]}, k)")
        arrays[key] = a
    return arrays


class RunFileWriter:
    """One .rrd file written run by run; each run is complete on disk when :meth:`add_run` returns.

    Opening writes the blueprint (the paper-like layout with ``views``) and the static entities;
    :meth:`add_run` sends one run's columns under its prefix and flushes the stream to the file;
    :meth:`close` writes rerun's footer (``rerun rrd verify`` checks it). A signal that arrives
    while a run is being written is held back until that run is flushed (:class:`InterruptGuard`).

    A process killed by SIGKILL (no handler can run) leaves the runs flushed so far but no footer:
    ``rerun rrd verify --check-footers false`` accepts such a file and the viewer loads it.

    Args:
        path: output file; parent folders are created.
        params: file-wide parameters for the ``/params`` panel; each run adds a row there.
        views: view keys of the blueprint, top to bottom (``VIEWS``; :func:`views_for_names`).
        axis_names: column names for (N, k) arrays (default ``x, y, z, roll, pitch, yaw``).
        application_id: rerun application id.
        recording_id: rerun recording id (default: random).
        guard: the :class:`InterruptGuard` of the command (it may span several files); default: the
            writer installs its own (``reraise=True``) from opening to closing.
        spatial, runs, run_labels: the layout (:func:`paper_blueprint`): no 3-D views, or a column
            of views per run prefix.

    Use as a context manager or call :meth:`close`, from the thread that opened it.

    Raises:
        ValueError: an unknown view key.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        params: Mapping[str, object] | None = None,
        views: Sequence[str] = VIEWS,
        axis_names: Sequence[str] | None = None,
        application_id: str = "haptic",
        recording_id: str | None = None,
        guard: InterruptGuard | None = None,
        spatial: bool = True,
        runs: Sequence[str] | None = None,
        run_labels: Mapping[str, str] | None = None,
    ) -> None:
        for v in views:
            if v not in _VIEW_TITLES:
                raise ValueError(f"unknown view {v!r}; choose from {', '.join(VIEWS)}")
        self.path = Path(path)
        self.params = dict(params or {})
        if runs:
            self.params.setdefault("line colours", f"{AXIS_COLOR_KEY}; lighter: the reference or intended signal")
        self.views = list(views)
        self._layout = {"spatial": spatial, "runs": runs, "run_labels": run_labels}
        self.axis_names = axis_names
        self.runs: dict[str, int] = {}
        """Prefix -> samples of every run written, in order."""
        self._run_rows: list[str] = []
        self._threshold_s: tuple[float, float] | None = None
        self._closed = True
        self._own_guard = guard is None
        self.guard = InterruptGuard(reraise=True) if guard is None else guard
        self._guard_installed = self._own_guard
        if self._own_guard:
            self.guard.__enter__()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # Not self.guard.deferred(): a signal here must not raise before the caller holds the
            # writer (it could not close the file); the next add_run or close raises it.
            self.guard._depth += 1
            try:
                self._rec = _open_stream(self.path, application_id, recording_id)
                self._closed = False
                self._rec.send_blueprint(paper_blueprint(self.views, **self._layout))
                _log_common_static(self._rec, self._params_md(), self.views)
                self._rec.flush()
            finally:
                self.guard._depth -= 1
        except BaseException:
            if not self._closed:
                self._finalise()
            if self._own_guard:
                self._guard_installed = False
                self.guard.__exit__(BaseException, None, None)
            raise

    def _params_md(self) -> str:
        md = _params_markdown(self.params)
        if self._run_rows:
            md += "\n\n| run | samples | duration [s] | parameters |\n|---|---|---|---|\n" + "\n".join(self._run_rows)
        return md

    def add_run(
        self,
        prefix: str,
        signals: Mapping[str, np.ndarray],
        times_s: np.ndarray,
        *,
        params: Mapping[str, object] | None = None,
        colors: Mapping[str, tuple[int, int, int]] | None = None,
        label: str | None = None,
    ) -> int:
        """Send one run and flush it to the file; returns its number of samples.

        Args:
            prefix: the run's entity prefix (``"pd_sm"`` -> ``/plots/felt/pd_sm/f_o``); unique
                in the file; ``""`` puts the signals at the top level.
            signals: name (or ``"sub/name"``) -> (N,) or (N, k) array sampled at ``times_s``.
            times_s: (N,) [s] sample times, from the start of the run.
            params: the run's parameters, one row of the ``/params`` panel.
            colors: signal name -> colour of this run's one-column signals (e.g. the uncompensated
                runs of ``haptic pulses`` in other colours than the compensated ones).
            label: put before each line name of this run (its legend entry and hover text).

        Raises:
            ValueError: an array's length differs from ``times_s``, the dict is empty, or the
                prefix is already in the file.
            RuntimeError: the writer is closed.
        """
        if self._closed:
            raise RuntimeError(f"{self.path} is closed; cannot add run {prefix!r}")
        prefix = prefix.strip("/")
        if prefix in self.runs:
            raise ValueError(f"run {prefix!r} is already in {self.path}")
        t = np.asarray(times_s, dtype=np.float64).reshape(-1)
        pre = f"{prefix}/" if prefix else ""
        arrays = {f"{pre}{k}": a for k, a in _as_columns(signals, t).items()}
        channels = _channels({k: a.shape[1] for k, a in arrays.items()}, self.axis_names)
        if label:
            channels = [_Channel(ch.key, ch.width, ch.start, ch.path, tuple(f"{label} {n}" for n in ch.names))
                        for ch in channels]
        rows = np.concatenate([arrays[ch.key] for ch in channels], axis=1)
        n = int(t.shape[0])
        with self.guard.deferred():
            _log_series_styles(self._rec, channels, colors)
            _send(self._rec, channels, t, rows)
            if n and "felt" in self.views and any(ch.path.startswith("/plots/felt/") for ch in channels):
                lo, hi = float(t[0]), float(t[-1])
                if self._threshold_s is None or lo < self._threshold_s[0] or hi > self._threshold_s[1]:
                    if self._threshold_s is not None:
                        lo, hi = min(lo, self._threshold_s[0]), max(hi, self._threshold_s[1])
                    _send_threshold(self._rec, lo, hi)
                    self._threshold_s = (lo, hi)
            run_params = "; ".join(f"{k}: {v}" for k, v in (params or {}).items())
            duration = float(t[-1] - t[0]) if n else 0.0
            self._run_rows.append(f"| {prefix or '(top level)'} | {n} | {duration:g} | {run_params} |")
            self._log_params()
            self._rec.flush()
            self.runs[prefix] = n
        return n

    def _log_params(self) -> None:
        import rerun as rr

        self._rec.log("/params", rr.TextDocument(self._params_md(), media_type="text/markdown"), static=True)

    def _finalise(self) -> None:
        self._closed = True
        try:
            self._rec.flush()
        finally:
            self._rec.disconnect()  # writes the footer

    def close(self) -> Path:
        """Flush and finalise the file (idempotent); returns its path.

        With its own guard, a signal that arrived while the writer was open is raised here as
        ``KeyboardInterrupt`` once the file is complete.
        """
        self._close(None)
        return self.path

    def _close(self, exc_type) -> None:
        if not self._closed:
            if self._own_guard:
                self.guard.hold()
            with self.guard.deferred():
                self._finalise()
        if self._own_guard and self._guard_installed:
            self._guard_installed = False
            self.guard.__exit__(exc_type, None, None)

    def __enter__(self) -> "RunFileWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._close(exc_type)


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
    arrays = _as_columns(signals, t)
    views = _views_for(_channels({k: a.shape[1] for k, a in arrays.items()}, axis_names))
    with RunFileWriter(path, params=params, views=views, axis_names=axis_names,
                       application_id=application_id, recording_id=recording_id) as writer:
        writer.add_run("", arrays, t)
    return Path(path)


#: The signals of a bilateral run that ``haptic table1 --save`` records (``record_signals``).
RECORD_SIGNALS: tuple[str, ...] = ("f_o", "x_m", "x_d", "f_act", "x_s", "x_s_ref", "f_r", "f_rm")


def record_signals(record, prefix: str = "", names: Sequence[str] = RECORD_SIGNALS
                   ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Signals dict and times of a ``haptic.loop.RunRecord`` (all its axes per signal).

    For ``haptic table1 --save``: ``save_run(path, {**record_signals(rec_none, "none")[0], ...},
    times_s)``, one prefix per configuration.

    Returns:
        ``(signals, times_s)`` with ``times_s = k * record.dt_s``.
    """
    n = int(record.n_ticks)
    pre = f"{prefix.strip('/')}/" if prefix else ""
    signals = {f"{pre}{name}": np.asarray(record.signal(name))[:n] for name in names}
    return signals, np.arange(n) * float(record.dt_s)
