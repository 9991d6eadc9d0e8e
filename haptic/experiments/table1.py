"""``haptic table1``: the Table 1 spiral benchmark (paper Sect. 6, Table 1, Figs. 24-25).

The operator model (``haptic.operator``) moves the master along the spatial spiral with force
control off, with PD force control, and with PD + sliding-mode compensation, through the control
spine (``haptic.loop``) in its bilateral configuration (``haptic.bilateral.BilateralLoop``), the
slave in free space. Reported per axis: max |F_o| (the paper's "maximum sensed force"), p99 and
RMS beside it, the rotational torques, the reduction ratios, motor peaks and tracking errors, and
the acceptance bands of the issue.

The gains are the default design (``haptic.design.default_design``: PD gain from the grip-mode
margin, K_d on the rendered grip mode, the sliding-mode rule from each axis' breakaway force and
the envelope's equivalent-control rate), never fitted to the paper's PD or PD + SM rows; the Y
and Z masses are the ones ``haptic calibrate`` fitted on the "no controller" row only. See
``haptic/design.py`` for the rules and their reasons.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from haptic.bilateral import FREE_SPACE, BilateralLoop, BilateralParams, default_params
from haptic.design import compensator_rule as default_compensator
from haptic.loop import RunRecord
from haptic.operator import FreehandSpiral, SpiralPath, Trajectory
from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S

__all__ = [
    "PAPER_TABLE1_N",
    "CONFIGS",
    "default_params",
    "spiral_trajectory",
    "run_config",
    "run_table1",
    "evaluate_bands",
    "register",
]

#: Table 1 of the paper: maximum sensed force [N] per axis X, Y, Z.
PAPER_TABLE1_N: dict[str, tuple[float, float, float]] = {
    "none": (10.0, 32.0, 14.0),
    "pd": (1.2, 1.9, 2.8),
    "pd_sm": (0.07, 0.14, 0.09),
}
CONFIGS: tuple[str, ...] = ("none", "pd", "pd_sm")
_LABEL = {"none": "no controller", "pd": "PD without compensation", "pd_sm": "PD with SM compensation"}

#: Spiral speed factors and switching-gain factors of ``--sweep``.
SWEEP_SPEEDS: tuple[float, ...] = (0.8, 1.0, 1.2)
SWEEP_GAINS: tuple[float, ...] = (0.5, 0.71, 1.0, 1.41, 2.0)


def spiral_trajectory(speed_scale: float = 1.0, *, freehand_seed: int | None = None) -> Trajectory:
    """The Table 1 spiral (notes section 10) at ``speed_scale`` x 1.2 Hz; optionally freehand."""
    if not (speed_scale > 0 and math.isfinite(speed_scale)):
        raise ValueError(f"spiral speed scale must be > 0 and finite, got {speed_scale!r}")
    base = SpiralPath(frequency_hz=1.2 * speed_scale)
    path = base if freehand_seed is None else FreehandSpiral(base=base, seed=freehand_seed)
    return path.sample(CONTROL_PERIOD_S)


def _metrics(log: RunRecord, motor_limit: np.ndarray) -> dict:
    f = np.abs(log.operator_force)
    err = np.abs(log.master_pos - log.intended_pos)
    return {
        "max": f.max(axis=0).tolist(),
        "p99": np.percentile(f, 99, axis=0).tolist(),
        "rms": np.sqrt(np.mean(log.operator_force**2, axis=0)).tolist(),
        "motor_peak": np.abs(log.motor_force).max(axis=0).tolist(),
        "motor_within_limits": bool((np.abs(log.motor_force).max(axis=0) < motor_limit * (1 - 1e-9)).all()),
        "tracking_error_max_m": err[:, :3].max(axis=0).tolist(),
        "slave_tracking_error_max_m": np.abs(log.slave_pos - log.slave_ref)[:, :3].max(axis=0).tolist(),
        "slave_clamps": log.slave_clamps,
    }


def run_config(mode: str, trajectory: Trajectory, params: BilateralParams | None = None) -> tuple[dict, RunRecord]:
    """Run one configuration on ``trajectory`` in free space; return (metrics, record)."""
    p = params if params is not None else default_params(mode)
    loop = BilateralLoop(p.replace(mode=mode), trajectory, environment=FREE_SPACE)
    log = loop.run()
    return _metrics(log, loop.sim.motor_limit), log


def evaluate_bands(configs: dict) -> dict[str, bool]:
    """The issue's acceptance bands from ``{"none"|"pd"|"pd_sm": {"max": [6 floats], ...}}``."""
    b: dict[str, bool] = {}
    paper = PAPER_TABLE1_N
    for i, ax in enumerate("xyz"):
        n, p, s = (configs[c]["max"][i] for c in CONFIGS)
        b[f"order_{ax}"] = n > p > s
        b[f"none_over_pd_4_30_{ax}"] = 4.0 <= n / p <= 30.0
        b[f"pd_over_pdsm_5_50_{ax}"] = 5.0 <= p / s <= 50.0
        b[f"none_over_pdsm_ge_50_{ax}"] = n / s >= 50.0
        b[f"none_within_30pct_{ax}"] = abs(n / paper["none"][i] - 1.0) <= 0.30
        b[f"pd_within_x2_{ax}"] = 0.5 <= p / paper["pd"][i] <= 2.0
        b[f"pdsm_le_0.2N_{ax}"] = s <= 0.2
    b["motor_within_limits"] = all(configs[c].get("motor_within_limits", True) for c in CONFIGS)
    b["tracking_le_10mm_pd_pdsm"] = all(
        max(configs[c].get("tracking_error_max_m", [0.0])) <= 0.010 for c in ("pd", "pd_sm")
    )
    return b


def run_table1(
    *,
    speed_scale: float = 1.0,
    switching_scale: float = 1.0,
    freehand_seed: int | None = None,
    configs: tuple[str, ...] = CONFIGS,
    keep_logs: bool = False,
    on_config=None,
) -> dict:
    """Run the three configurations on the spiral; return the JSON-ready result.

    ``on_config(mode, log)`` (optional) is called with each configuration's record as soon as it
    has completed, e.g. to flush it to a recording; a ``KeyboardInterrupt`` it raises (a deferred
    Ctrl-C) ends the loop like one during the run, with this configuration kept.

    Returns:
        ``{"configs": {mode: {"x","y","z", "max", "p99", "rms", ...}}, "p99": {mode: {"x","y","z"}},
        "rms": {...}, "torques": {...}, "paper": {...}, "bands": {name: bool}, "wall_s", ...}``;
        with ``keep_logs`` also ``"_logs"`` (RunLog per mode, not JSON).
    """
    t0 = time.perf_counter()
    traj = spiral_trajectory(speed_scale, freehand_seed=freehand_seed)
    out_cfg, logs = {}, {}
    interrupted = False
    for mode in configs:
        try:
            met, log = run_config(mode, traj, default_params(mode, switching_scale=switching_scale))
        except KeyboardInterrupt:  # Ctrl-C: keep the configurations that completed
            interrupted = True
            break
        met.update({ax: met["max"][i] for i, ax in enumerate("xyz")})
        out_cfg[mode] = met
        if keep_logs:
            logs[mode] = log
        if on_config is not None:
            try:
                on_config(mode, log)
            except KeyboardInterrupt:
                interrupted = True
                break
    result = {
        "configs": out_cfg,
        "p99": {m: dict(zip("xyz", c["p99"][:3])) for m, c in out_cfg.items()},
        "rms": {m: dict(zip("xyz", c["rms"][:3])) for m, c in out_cfg.items()},
        "torques": {m: dict(zip(AXIS_NAMES[3:], c["max"][3:])) for m, c in out_cfg.items()},
        "paper": {m: dict(zip("xyz", v)) for m, v in PAPER_TABLE1_N.items()},
        "bands": evaluate_bands(out_cfg) if set(out_cfg) == set(CONFIGS) else {},  # not after a Ctrl-C
        "speed_scale": speed_scale,
        "switching_scale": switching_scale,
        "spiral_duration_s": traj.duration_s,
        "wall_s": time.perf_counter() - t0,
        "interrupted": interrupted,
    }
    if keep_logs:
        result["_logs"] = logs
    return result


def _print_table(res: dict) -> None:
    print(f"Table 1 (spiral 1.2 Hz x {res['speed_scale']:g}, Gamma x {res['switching_scale']:g}): max |F_o| [N] "
          "(p99 / RMS), simulation vs paper")
    print(f"{'configuration':26s} " + " ".join(f"{ax.upper():>26s}" for ax in "xyz") + "   paper X/Y/Z")
    for m, c in res["configs"].items():
        cells = " ".join(f"{c['max'][i]:8.3f} ({c['p99'][i]:7.3f}/{c['rms'][i]:6.3f})" for i in range(3))
        pap = "/".join(f"{v:g}" for v in PAPER_TABLE1_N[m])
        print(f"{_LABEL[m]:26s} {cells}   {pap}")
    print("torques max [N m] (roll/pitch/yaw): " + "; ".join(
        f"{m}: " + "/".join(f"{v:.4f}" for v in c["max"][3:]) for m, c in res["configs"].items()))
    cf = res["configs"]
    if set(cf) == set(CONFIGS):
        for a, b_ in (("none", "pd"), ("pd", "pd_sm"), ("none", "pd_sm")):
            sim = [cf[a]["max"][i] / cf[b_]["max"][i] for i in range(3)]
            pap = [PAPER_TABLE1_N[a][i] / PAPER_TABLE1_N[b_][i] for i in range(3)]
            print(f"ratio {a}/{b_}: " + " / ".join(f"{v:.1f}" for v in sim) + "   (paper " + " / ".join(f"{v:.1f}" for v in pap) + ")")
    for m, c in cf.items():
        print(f"{m}: motor peak [N] " + "/".join(f"{v:.1f}" for v in c["motor_peak"][:3])
              + ", tracking error max [mm] " + "/".join(f"{v * 1e3:.1f}" for v in c["tracking_error_max_m"])
              + f", slave clamps {c['slave_clamps']}")
    if res["bands"]:
        held = [k for k, v in res["bands"].items() if v]
        failed = [k for k, v in res["bands"].items() if not v]
        print(f"bands held ({len(held)}/{len(res['bands'])}): {', '.join(held)}")
        print(f"bands FAILED: {', '.join(failed) if failed else 'none'}")
    print(f"wall time {res['wall_s']:.1f} s")


def _plots(res: dict, plot_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plot_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for mode, log in res["_logs"].items():
        for kind in ("trajectory", "force"):
            fig = plt.figure(figsize=(6, 5))
            ax = fig.add_subplot(projection="3d")
            if kind == "trajectory":
                d = log.master_pos[:, :3] * 1e3
                ax.plot(*log.intended_pos[:, :3].T * 1e3, lw=0.6, color="0.6", label="intent")
                ax.plot(*d.T, lw=0.8, label="master")
                unit, fig_no = "mm", 24
                ax.legend(loc="upper left")
            else:
                d = log.operator_force[:, :3]
                ax.plot(*d.T, lw=0.5)
                unit, fig_no = "N", 25
            ax.set_xlabel(f"X [{unit}]")
            ax.set_ylabel(f"Y [{unit}]")
            ax.set_zlabel(f"Z [{unit}]")
            ax.set_title(f"Fig. {fig_no}-style {kind}: {_LABEL[mode]}")
            path = plot_dir / f"fig{fig_no}_{kind}_{mode}.png"
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(path)
    return files


def _sweep() -> dict:
    """Spiral speed x switching gain; none and PD do not depend on Gamma, so they run once per speed."""
    runs = []
    for sp in SWEEP_SPEEDS:
        base = run_table1(speed_scale=sp, configs=("none", "pd"))
        traj = spiral_trajectory(sp)
        for g in SWEEP_GAINS:
            met, _ = run_config("pd_sm", traj, default_params("pd_sm", switching_scale=g))
            cfg = dict(base["configs"])
            cfg["pd_sm"] = met
            runs.append({"speed_scale": sp, "switching_scale": g,
                         "max": {m: cfg[m]["max"][:3] for m in CONFIGS}, "bands": evaluate_bands(cfg)})
    names = list(runs[0]["bands"])
    freq = {n: sum(r["bands"][n] for r in runs) / len(runs) for n in names}
    median_cfg = {
        m: {"max": [statistics.median(r["max"][m][i] for r in runs) for i in range(3)]} for m in CONFIGS
    }
    median_bands = {k: v for k, v in evaluate_bands(median_cfg).items() if k not in ("motor_within_limits", "tracking_le_10mm_pd_pdsm")}
    return {"runs": runs, "band_frequency": freq, "median": median_cfg, "median_bands": median_bands}


def _rrd_params(speed_scale: float, switching_scale: float) -> dict:
    return {"experiment": "Table 1 spiral (Sect. 6, Figs. 24-25)", "speed_scale": speed_scale,
            "switching_scale": switching_scale}


def save_rrd(path: str | Path, res: dict) -> Path:
    """Record every configuration's full-rate signals (one prefix per configuration) to ``path``.

    Each configuration keeps all its steps. ``haptic table1 --save`` writes the same file
    configuration by configuration, as each completes.
    """
    from viewer.recording import RUNLOG_NAMES, RunFileWriter, runlog_signals, views_for_names  # composition root

    with RunFileWriter(path, params=_rrd_params(res["speed_scale"], res["switching_scale"]),
                       views=views_for_names(RUNLOG_NAMES.values())) as writer:
        for mode, log in res["_logs"].items():
            sig, t = runlog_signals(log)
            writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
    return Path(path)


def _cmd(args: argparse.Namespace) -> int:
    for name, v in (("--speed-scale", args.speed_scale), ("--gamma-scale", args.gamma_scale)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be > 0 and finite, got {v!r}")
    import contextlib
    import signal

    guard = writer = res = None
    recorded: list[str] = []
    interrupted = False
    if args.save:
        # Composition root (docs/architecture.md). SIGINT and SIGTERM -> one KeyboardInterrupt,
        # never inside the write of a configuration; each is flushed as it completes.
        from viewer.recording import RUNLOG_NAMES, InterruptGuard, RunFileWriter, runlog_signals, views_for_names

        guard = InterruptGuard(reraise=False)

        def open_writer():
            return RunFileWriter(args.save, params=_rrd_params(args.speed_scale, args.gamma_scale),
                                 views=views_for_names(RUNLOG_NAMES.values()), guard=guard)

        def on_config(mode: str, log) -> None:
            with guard.deferred():
                sig, t = runlog_signals(log)
                n = writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
                recorded.append(mode)
                print(f"haptic: recorded {mode} ({n} samples) to {writer.path}", file=sys.stderr, flush=True)

    with guard if guard is not None else contextlib.nullcontext():
        try:
            if args.save:
                with guard.deferred():  # a signal here is raised once ``writer`` is set (and closed)
                    writer = open_writer()
                    print(f"haptic: recording to {writer.path}; each configuration is written as it completes",
                          file=sys.stderr, flush=True)
            res = run_table1(speed_scale=args.speed_scale, switching_scale=args.gamma_scale,
                             freehand_seed=args.freehand_seed, keep_logs=bool(args.plot_dir),
                             on_config=on_config if args.save else None)
            interrupted = res["interrupted"]
            if guard is not None:
                guard.hold()  # from here on a signal only sets the exit status: the file gets closed
        except KeyboardInterrupt:  # outside a configuration's run (e.g. building the spiral)
            if guard is not None:
                guard.hold()
            interrupted = True
        finally:
            if guard is not None:
                guard.hold()
            if args.save and writer is None and interrupted:
                writer = open_writer()  # stopped before it opened: an empty file
            if writer is not None:
                print(f"wrote {writer.close()}")
        signum = guard.signum if guard is not None else None
        if interrupted or signum is not None:
            n_done = len(res["configs"]) if res is not None else len(recorded)
            how = f"interrupted ({signal.Signals(signum).name})" if signum is not None else "interrupted"
            saved = (f"the {len(recorded)} completed configuration(s) were written to {writer.path}"
                     if writer is not None else "nothing else was written")
            print(f"haptic: {how} after {n_done} configuration(s); {saved}", file=sys.stderr)
            return guard.exit_code if signum is not None else 130
    # The recording is closed and the default handlers are back (the sweep can take minutes).
    _print_table(res)
    if args.plot_dir:
        for p in _plots(res, Path(args.plot_dir)):
            print(f"wrote {p}")
    out = {k: v for k, v in res.items() if not k.startswith("_")}
    out["configs"] = {m: {ax: c[ax] for ax in "xyz"} | {k: c[k] for k in c if k not in "xyz"} for m, c in res["configs"].items()}
    if args.sweep:
        sw = _sweep()
        n = len(sw["runs"])
        print(f"\nsweep: speed x {SWEEP_SPEEDS} x Gamma x {SWEEP_GAINS} ({n} runs); fraction of runs in which each band holds:")
        for k, v in sw["band_frequency"].items():
            print(f"  {k:28s} {v * 100:5.0f} %   at the sweep median: {'holds' if sw['median_bands'].get(k, v == 1.0) else 'fails'}"
                  if k in sw["median_bands"] else f"  {k:28s} {v * 100:5.0f} %")
        print("sweep median max |F| [N]: " + "; ".join(
            f"{m}: " + "/".join(f"{v:.3f}" for v in sw["median"][m]["max"]) for m in CONFIGS))
        print("PD+SM max |F| per run [N] (speed, Gamma scale: X/Y/Z): " + "; ".join(
            f"({r['speed_scale']:g}, {r['switching_scale']:g}): " + "/".join(f"{v:.3f}" for v in r["max"]["pd_sm"])
            for r in sw["runs"]))
        out["sweep"] = sw
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
        print(f"wrote {args.json}")
    return 0


def register(subparsers) -> None:
    """Add ``haptic table1``."""
    p = subparsers.add_parser("table1", help="Table 1 spiral: max operator force with none / PD / PD+SM")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")
    p.add_argument("--plot-dir", metavar="DIR", help="write Fig. 24/25-style 3-D plots per configuration")
    p.add_argument("--save", metavar="FILE.rrd", help="record every configuration's signals at full rate (rerun)")
    p.add_argument("--sweep", action="store_true", help="repeat over spiral speed +-20%% and Gamma 0.5x-2x")
    p.add_argument("--speed-scale", type=float, default=1.0, help="spiral speed factor (default 1)")
    p.add_argument("--gamma-scale", type=float, default=1.0, help="switching-gain factor (default 1)")
    p.add_argument("--freehand-seed", type=int, default=None, help="use a freehand-like spiral with this seed")
    p.set_defaults(func=_cmd)
