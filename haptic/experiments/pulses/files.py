"""What ``haptic pulses`` writes besides the table: the CSV/npz export (``export_runs``) and the
rerun recording (``save_rrd``, ``PulseRecording``)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from haptic.experiments.pulses.run import PulseRun


def _json_safe(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def export_runs(runs: list[PulseRun], out_dir: Path) -> list[Path]:
    """``--export DIR``: every run's full-rate signals as ``.npz`` and ``.csv`` (one pair per run).

    File names: ``pulses_<plant>_<A>N_<compensator>_Ts<ms>ms`` (dots as ``p``); the CSV has one
    column per signal with its unit in the name, the npz the same arrays plus the run's metrics.
    """
    out_dir.mkdir(exist_ok=True)
    out: list[Path] = []
    seen: dict[str, int] = {}
    for r in runs:
        if not r.signals:
            continue
        stem = f"pulses_{_rrd_prefix(r)}_Ts{r.control_period_s * 1e3:g}ms".replace(".", "p")
        seen[stem] = seen.get(stem, 0) + 1
        if seen[stem] > 1:
            stem = f"{stem}_{seen[stem]}"
        names = list(r.signals)
        npz = out_dir / f"{stem}.npz"
        np.savez_compressed(npz, **r.signals, metrics_json=np.array(json.dumps(_json_safe(r.summary()))))
        csv = out_dir / f"{stem}.csv"
        cols = np.column_stack([np.asarray(r.signals[k], dtype=np.float64) for k in names])
        np.savetxt(csv, cols, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
        out += [npz, csv]
    return out


#: Pulse signal names -> the names ``haptic.recording`` lays out like the paper's figures.
RRD_NAMES = {"velocity_m_per_s": "v", "reference_velocity_m_per_s": "v_hat", "f_in_n": "f_in",
             "f_sys_n": "f_sys", "f_comp_n": "f_comp", "sliding_variable_m_per_s": "s",
             "position_m": "x_m", "sliding": "sliding_flag"}


#: Line colours of the uncompensated runs in a pulse recording (the compensated runs keep the
#: recording's colours: velocity blue, F_sys red, ...), so the two runs of an amplitude differ.
RRD_UNCOMPENSATED_COLOURS = {"v": (127, 127, 127), "v_hat": (188, 189, 34),
                             "f_in": (23, 190, 207), "f_sys": (140, 86, 75), "f_comp": (140, 86, 75),
                             "s": (227, 119, 194), "x_m": (188, 189, 34), "sliding_flag": (127, 127, 127)}


def _rrd_prefix(r: PulseRun) -> str:
    return f"{r.plant}_{r.amplitude_n:g}N_{r.compensator}".replace(".", "p")


class PulseRecording:
    """``haptic pulses --save``: each run goes to its file as soon as it completes.

    One file per control period (one file has one time base per entity set): the runs at the first
    run's control period go to ``path``, opened at once so that an interrupted command always leaves
    a file; runs at another period (the Ts-comparison reruns) go to ``<stem>_Ts<ms>ms.rrd`` beside it,
    opened when its first run arrives.

    Args:
        path: the main .rrd file.
        guard: the command's ``haptic.interrupts.InterruptGuard``; default: one of its own from
            opening to :meth:`close` (which then re-raises a held-back Ctrl-C).
        announce: print a line on stderr per run written (the command's progress report).

    Attributes:
        written: ``(run, file, prefix, samples)`` of every run written, in order.
        partial: an interrupted run's completed part was written.
    """

    def __init__(self, path: str | Path, *, guard=None, announce: bool = False) -> None:
        from haptic.interrupts import InterruptGuard
        from haptic.recording import RunFileWriter, views_for_names

        self.path = Path(path)
        self.announce = announce
        self._writer_cls = RunFileWriter
        self._views = views_for_names(RRD_NAMES.values())
        self._own_guard = guard is None
        self._guard = InterruptGuard(reraise=True) if guard is None else guard
        self._main_dt: float | None = None
        self._files: dict[float, object] = {}
        self.written: list[tuple[PulseRun, Path, str, int]] = []
        self.partial = False
        self._guard_open = self._own_guard
        if self._own_guard:
            self._guard.__enter__()
        try:
            self._main = self._open(self.path)
        except BaseException:
            if self._own_guard:
                self._guard_open = False
                self._guard.__exit__(BaseException, None, None)
            raise

    def _open(self, path: Path):
        params = {"experiment": "square pulses (Sect. 5-6, Figs. 10-23)",
                  "files": f"one per control period; others beside it as {self.path.stem}_Ts<ms>ms{self.path.suffix}"}
        # one-axis runs: no 3-D views (they stayed empty)
        return self._writer_cls(path, params=params, views=self._views, guard=self._guard, spatial=False)

    def _writer(self, dt: float):
        if self._main_dt is None:
            self._main_dt = dt
            self._files[dt] = self._main
        if dt not in self._files:
            self._files[dt] = self._open(self.path.with_name(f"{self.path.stem}_Ts{dt * 1e3:g}ms{self.path.suffix}"))
        return self._files[dt]

    def add(self, r: PulseRun) -> None:
        """Write one run (complete or the completed part of an interrupted one) and say so on stderr."""
        if not r.signals:
            raise ValueError(f"run {_rrd_prefix(r)!r} kept no signals (keep_signals=False); nothing to record")
        with self._guard.deferred():
            w = self._writer(r.control_period_s)
            prefix = base = _rrd_prefix(r)
            k = 1
            while prefix in w.runs:  # the same amplitude twice on the command line
                k += 1
                prefix = f"{base}_{k}"
            params = {"plant": r.plant, "friction": r.friction, "compensator": r.compensator,
                      "F_in [N]": f"{r.amplitude_n:g}", "Ts [ms]": f"{r.control_period_s * 1e3:g}"}
            if r.interrupted:
                params["interrupted"] = f"after {len(r.signals['time_s'])} steps"
            n = w.add_run(prefix, {name: r.signals[key] for key, name in RRD_NAMES.items()},
                          r.signals["time_s"], params=params, label=prefix,
                          colors=RRD_UNCOMPENSATED_COLOURS if r.compensator == "none" else None)
            self.written.append((r, w.path, prefix, n))
            self.partial = self.partial or r.interrupted
            if self.announce:
                state = "interrupted run, the part that ran" if r.interrupted else "complete run"
                print(f"haptic: recorded {prefix} ({state}, {n} samples) to {w.path}", file=sys.stderr, flush=True)

    def close(self) -> list[Path]:
        """Finalise every file (main first; idempotent); returns their paths."""
        out = []
        try:
            if self._own_guard:
                self._guard.hold()
            for w in [self._main] + [w for w in self._files.values() if w is not self._main]:
                out.append(w.close())
        finally:
            if self._guard_open:
                self._guard_open = False
                self._guard.__exit__(None, None, None)
        return out


def save_rrd(path: str | Path, runs: list[PulseRun]) -> list[Path]:
    """Record every signal of ``runs`` at full rate to rerun files (one per control period).

    The runs at the first run's control period go to ``path``; runs at another period (the
    Ts-comparison reruns) to ``<stem>_Ts<ms>ms.rrd`` beside it, since one file has one time base
    per entity set. Every run keeps all its samples (an interrupted one the part that ran).
    ``haptic pulses --save`` writes the same files run by run (:class:`PulseRecording`).
    """
    rec = PulseRecording(path)
    try:
        for r in runs:
            if r.signals:
                rec.add(r)
    finally:
        files = rec.close()
    return files
