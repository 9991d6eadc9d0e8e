"""What ``haptic table1`` writes: the printed tables, the CSV/npz export, the plots and the
rerun recording."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from haptic.loop import RunRecord
from haptic.params import AXIS_NAMES
from haptic.experiments.table1.run import CONFIGS, PAPER_TABLE1_N, SWEEP_GAINS, SWEEP_SPEEDS, _LABEL


# ------------------------------------------------------------------------------ export
#: What ``--export DIR`` writes per configuration: these ``haptic.loop.SIGNALS`` (npz keys and CSV
#: column stems; the CSV has one column per axis), with their units (translation, rotation).
EXPORT_SIGNALS: dict[str, tuple[str, str]] = {
    "f_o": ("N", "N m"), "f_act": ("N", "N m"), "x_m": ("m", "rad"), "x_d": ("m", "rad")}


def export_runs(logs: dict[str, RunRecord], out_dir: Path, *, csv: bool = True) -> list[Path]:
    """Write ``DIR/<config>.npz`` (``t_s`` (n,), ``f_o`` / ``f_act`` / ``x_m`` / ``x_d`` (n, 6) in SI
    units, ``AXIS_NAMES`` order, plus ``axis_names``) and, with ``csv``, ``DIR/<config>.csv`` (one
    row per 0.4 ms tick, a header naming each column with its unit: ``f_o_x_N`` ... ``x_d_yaw_rad``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(exist_ok=True)
    files = []
    for mode, log in logs.items():
        arrays = {"t_s": log.t_s} | {name: np.ascontiguousarray(log.signal(name)) for name in EXPORT_SIGNALS}
        p = out_dir / f"{mode}.npz"
        np.savez(p, **arrays, axis_names=np.array(AXIS_NAMES))
        files.append(p)
        if csv:
            cols = ["t_s"] + [f"{name}_{ax}_{units[0 if i < 3 else 1].replace(' ', '_')}"
                              for name, units in EXPORT_SIGNALS.items() for i, ax in enumerate(AXIS_NAMES)]
            table = np.column_stack([arrays["t_s"]] + [arrays[name] for name in EXPORT_SIGNALS])
            c = out_dir / f"{mode}.csv"
            np.savetxt(c, table, delimiter=",", header=",".join(cols), comments="", fmt="%.9g")
            files.append(c)
    return files


# ------------------------------------------------------------------------------ reports
def _f3(v, fmt="{:.3f}") -> str:
    return "/".join(fmt.format(x) for x in v)


def _print_table(res: dict, out=None) -> None:
    out = sys.stdout if out is None else out

    def say(s=""):
        print(s, file=out)

    dname = res.get("compensator", "boundary")
    say(f"Table 1 ({res.get('path', {}).get('label', 'spiral')}; compensator {dname}, Gamma x "
        f"{res['switching_scale']:g}): max |F_o| [N] (p99 / RMS), simulation vs paper")
    say(f"{'configuration':26s} " + " ".join(f"{ax.upper():>26s}" for ax in "xyz") + "   paper X/Y/Z")
    for m, c in res["configs"].items():
        cells = " ".join(f"{c['max'][i]:8.3f} ({c['p99'][i]:7.3f}/{c['rms'][i]:6.3f})" for i in range(3))
        say(f"{_LABEL[m]:26s} {cells}   {_f3(PAPER_TABLE1_N[m], '{:g}')}")
    say("chatter, RMS above 50 Hz [N]:  felt X/Y/Z            motor X/Y/Z")
    for m, c in res["configs"].items():
        say(f"  {_LABEL[m]:26s} {_f3(c['chatter_felt_rms_n'][:3], '{:.4f}'):22s} "
            f"{_f3(c['chatter_motor_rms_n'][:3], '{:.3f}')}")
    say("beyond the paper (it reports X/Y/Z only): felt torque max [N m] roll/pitch/yaw (p99), "
        "torque chatter RMS > 50 Hz felt | motor [N m], motor torque peak [N m]")
    for m, c in res["configs"].items():
        say(f"  {_LABEL[m]:26s} {_f3(c['max'][3:], '{:.4f}')} ({_f3(c['p99'][3:], '{:.4f}')})   "
            f"{_f3(c['chatter_felt_rms_n'][3:], '{:.5f}')} | {_f3(c['chatter_motor_rms_n'][3:], '{:.4f}')}   "
            f"{_f3(c['motor_peak'][3:], '{:.3f}')}")
    if not res.get("path", {}).get("wrist_deg") and res.get("path", {}).get("freehand_seed") is None:
        say("  (the grip does not turn on this path: give --wrist-deg A for the rotations)")
    cf = res["configs"]
    if res.get("path", {}).get("wrist_only"):
        say("  (wrist only: the hand holds the handle at home, the paper's X/Y/Z rows and bands do not apply)")
    elif set(cf) == set(CONFIGS):
        for a, b_ in (("none", "pd"), ("pd", "pd_sm"), ("none", "pd_sm")):
            sim = [cf[a]["max"][i] / cf[b_]["max"][i] for i in range(3)]
            pap = [PAPER_TABLE1_N[a][i] / PAPER_TABLE1_N[b_][i] for i in range(3)]
            say(f"ratio {a}/{b_}: " + " / ".join(f"{v:.1f}" for v in sim) + "   (paper " + " / ".join(f"{v:.1f}" for v in pap) + ")")
    for m, c in cf.items():
        lc = ("limit cycle " + ("YES" if c["limit_cycle"] else "no")
              + (f" (largest peak {c['limit_cycle_amp_n']:.3f} N at {c['limit_cycle_freq_hz']:.1f} Hz)"
                 if c.get("limit_cycle_amp_n") is not None else "")) if "limit_cycle" in c else ""
        say(f"{m}: motor peak [N] " + _f3(c["motor_peak"][:3], "{:.1f}")
            + f" ({'SATURATED' if c['motor_saturated'] else 'not saturated'}), tracking error max [mm] "
            + _f3([v * 1e3 for v in c["tracking_error_max_m"]], "{:.1f}")
            + f", slave clamps {c['slave_clamps']}" + (f", {lc}" if lc else ""))
    if res["bands"]:
        held = [k for k, v in res["bands"].items() if v]
        failed = [k for k, v in res["bands"].items() if not v]
        say(f"bands held ({len(held)}/{len(res['bands'])}): {', '.join(held)}")
        say(f"bands FAILED: {', '.join(failed) if failed else 'none'}")
    if res.get("targets"):
        t = res["targets"]
        failed = [k for k, v in t.items() if not v]
        say(f"design targets held ({len(t) - len(failed)}/{len(t)}); FAILED: {', '.join(failed) if failed else 'none'}")
    rig = res.get("rig")
    if rig is not None:
        from haptic.rig import RigParams

        r = RigParams(**{k: (math.inf if v is None else v) for k, v in rig.items()})
        say(f"{r.describe()}; design for rig {res.get('design_rig', r.name)}"
            + (f" and grips to x{res['design_grip_max']:g}" if res.get("design_grip_max", 1.0) != 1.0 else "")
            + f"; grip damping x"
            f"{res.get('grip_damping_scale', 1.0):g}, stiffness x{res.get('grip_stiffness_scale', 1.0):g}")
    if not res.get("net_enabled", True):
        say("safety net: OFF (--no-net)")
    for m, c in cf.items():
        n = c.get("net")
        if n is None:
            continue
        if n["fell_back"]:
            axes = [f"{AXIS_NAMES[i]} {n['trips'][i]}x ({n['last_cause'][i]}, now {n['level'][i]})"
                    for i in range(6) if n["trips"][i]]
            say(f"safety net {m}: FELL BACK on " + "; ".join(axes))
        else:
            say(f"safety net {m}: never tripped")
    say(f"wall time {res['wall_s']:.1f} s")


def _print_compare(cmp: dict, out) -> None:
    def say(s=""):
        print(s, file=out)

    say(f"\nCompensators on {cmp['path']['label']} (PD + SM row; the none and PD rows are the default design's):")
    hdr = (f"{'compensator':16s} {'felt max X/Y/Z [N]':22s} {'felt >50 Hz X/Y/Z':20s} {'motor >50 Hz X/Y/Z':20s} "
           f"{'motor peak X/Y/Z':18s} {'sat':4s} limit cycle")
    say(hdr)
    say(f"{'paper Table 1':16s} {_f3(PAPER_TABLE1_N['pd_sm'], '{:.2f}'):22s} {'-':20s} {'-':20s} {'-':18s} {'-':4s} -")
    for name, c in cmp["compensators"].items():
        if c.get("error"):
            say(f"{name:16s} unstable: {c['error']}")
            continue
        say(f"{name:16s} {_f3(c['max'][:3]):22s} {_f3(c['chatter_felt_rms_n'][:3]):20s} "
            f"{_f3(c['chatter_motor_rms_n'][:3]):20s} {_f3(c['motor_peak'][:3], '{:.1f}'):18s} "
            f"{'yes' if c['motor_saturated'] else 'no':4s} {'YES' if c.get('limit_cycle') else 'no'}")
    for m in ("none", "pd"):
        c = cmp[m]
        say(f"({_LABEL[m]}: felt max {_f3(c['max'][:3])} N, motor peak {_f3(c['motor_peak'][:3], '{:.1f}')} N)")
    if not cmp.get("net_enabled", False):
        say("(the PD + SM rows with the safety net off: each law unguarded; with the net, a law that limit-cycles "
            "falls back to the PD row: haptic table1 --compensator NAME)")


def _print_envelope(env: dict, out) -> None:
    def say(s=""):
        print(s, file=out)

    say("\nDeclared operating envelope (haptic.design.DEFAULT_ENVELOPE):")
    for line in env["envelope"].splitlines():
        say(f"  {line}")
    say(f"Default design ({env['compensator']}), no retuning per path. PASS: {env['criterion']}.")
    say(f"{'path':42s} {'PD felt X/Y/Z [N]':19s} {'PD+SM felt X/Y/Z [N]':21s} {'torque PD | PD+SM [mN m]':31s} "
        f"{'felt>50Hz max':13s} {'motor>50Hz max':14s} {'motor peak':10s} sat  l.c.  verdict")
    for r in env["rows"]:
        pd, sm = r["pd"], r["pd_sm"]
        if "error" in pd or "error" in sm:
            say(f"{r['label']:42s} FAIL: {'; '.join(r['failed_because'])}")
            continue
        tq = (f"{_f3([v * 1e3 for v in pd['max'][3:]], '{:.2f}')} | {_f3([v * 1e3 for v in sm['max'][3:]], '{:.2f}')}"
              if r["rotates"] else "-")
        verdict = "PASS" if r["pass"] else "FAIL (" + "; ".join(r["failed_because"]) + ")"
        say(f"{r['label']:42s} {_f3(pd['max'][:3]):19s} {_f3(sm['max'][:3]):21s} {tq:31s} "
            f"{max(sm['chatter_felt_rms_n'][:3]):13.4f} {max(sm['chatter_motor_rms_n'][:3]):14.3f} "
            f"{max(sm['motor_peak'][:3]):10.1f} {'yes' if sm['motor_saturated'] else 'no':4s} "
            f"{'YES' if sm.get('limit_cycle') else 'no':5s} {verdict}")
    n_pass = sum(r["pass"] for r in env["rows"])
    say(f"envelope: {n_pass}/{len(env['rows'])} paths PASS" + ("" if env["all_pass"] else
        "; FAILED: " + ", ".join(r["label"] for r in env["rows"] if not r["pass"])))


# ------------------------------------------------------------------------------ plots
def _plots(res: dict, plot_dir: Path) -> list[Path]:
    """Fig. 24-style trajectories, Fig. 25-style force curves, and force vs time per axis.

    Fig. 24: the intent (dashed, drawn last) over the master. Fig. 25: each configuration on its
    own scale (stated in the title; equal axes so the shape reads), few ticks. ``force_time_<axis>``:
    the three configurations stacked on one shared, symmetric-log scale (linear below 10 mN / 0.1
    mN m), so 30 N and 0.05 N can be compared on the same axis.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    plot_dir.mkdir(exist_ok=True)
    files = []
    logs = res["_logs"]
    for mode, log in logs.items():
        for kind in ("trajectory", "force"):
            fig = plt.figure(figsize=(6.4, 5.4))
            ax = fig.add_subplot(projection="3d")
            if kind == "trajectory":
                d = log.x_m[:, :3] * 1e3
                ax.plot(*d.T, lw=2.2, color="tab:orange", alpha=0.55, label="master", zorder=1)
                ax.plot(*log.x_d[:, :3].T * 1e3, lw=0.9, ls="--", color="k", label="intent", zorder=2)
                unit, fig_no, title = "mm", 24, ""
                ax.legend(loc="upper left")
            else:
                d = log.f_o[:, :3]
                ax.plot(*d.T, lw=0.35, color="tab:blue", alpha=0.8)
                lim = float(np.abs(d).max()) * 1.05 or 1e-3
                for set_lim in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
                    set_lim(-lim, lim)
                unit, fig_no, title = "N", 25, f"\n(own scale: +-{lim:.3g} N on every axis)"
            for a in (ax.xaxis, ax.yaxis, ax.zaxis):
                a.set_major_locator(MaxNLocator(4))
            ax.tick_params(labelsize=7)
            ax.set_xlabel(f"X [{unit}]")
            ax.set_ylabel(f"Y [{unit}]")
            ax.set_zlabel(f"Z [{unit}]")
            ax.set_title(f"Fig. {fig_no}-style {kind}: {_LABEL.get(mode, mode)}{title}", fontsize=9)
            path = plot_dir / f"fig{fig_no}_{kind}_{mode}.png"
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(path)
    rot = any(np.abs(log.x_d[:, 3:]).max() > 0 for log in logs.values())  # the grip turns
    for i, axn in enumerate(AXIS_NAMES if rot else AXIS_NAMES[:3]):
        unit, lin = ("N", 1e-2) if i < 3 else ("N m", 1e-4)
        fig, axes = plt.subplots(len(logs), 1, sharex=True, sharey=True, figsize=(8, 1.9 * len(logs) + 0.8),
                                 squeeze=False)
        for a, (mode, log) in zip(axes[:, 0], logs.items()):
            a.plot(log.t_s, log.f_o[:, i], lw=0.5)
            a.set_yscale("symlog", linthresh=lin)
            a.set_ylabel(f"F_o {axn} [{unit}]", fontsize=8)
            a.set_title(f"{_LABEL.get(mode, mode)}: max |F_o| {np.abs(log.f_o[:, i]).max():.3g} {unit}",
                        fontsize=8)
            a.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(f"Felt force {axn} vs time, shared scale (symlog, linear below {lin:g} {unit})", fontsize=9)
        fig.tight_layout()
        path = plot_dir / f"force_time_{axn}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


def _rrd_params(speed_scale: float, switching_scale: float) -> dict:
    return {"experiment": "Table 1 spiral (Sect. 6, Figs. 24-25)", "speed_scale": speed_scale,
            "switching_scale": switching_scale}


def save_rrd(path: str | Path, res: dict) -> Path:
    """Record every configuration's full-rate signals (one prefix per configuration) to ``path``.

    Each configuration keeps all its steps. ``haptic table1 --save`` writes the same file
    configuration by configuration, as each completes.
    """
    from haptic.recording import RECORD_SIGNALS, RunFileWriter, record_signals, views_for_names

    with RunFileWriter(path, params=_rrd_params(res["speed_scale"], res["switching_scale"]),
                       views=views_for_names(RECORD_SIGNALS), runs=CONFIGS, run_labels=_LABEL) as writer:
        for mode, log in res["_logs"].items():
            sig, t = record_signals(log)
            writer.add_run(mode, sig, t, params={"configuration": _LABEL.get(mode, mode)})
    return Path(path)


#: ``args`` entries that shape a run: the ``config.params`` of a JSON record (what ``--config`` reruns).


def _print_sweep(sw: dict, out) -> None:
    n = len(sw["runs"])
    print(f"\nsweep: speed x {SWEEP_SPEEDS} x Gamma x {SWEEP_GAINS} ({n} runs); fraction of runs in which each band holds:",
          file=out)
    for k, v in sw["band_frequency"].items():
        print(f"  {k:28s} {v * 100:5.0f} %   at the sweep median: {'holds' if sw['median_bands'].get(k, v == 1.0) else 'fails'}"
              if k in sw["median_bands"] else f"  {k:28s} {v * 100:5.0f} %", file=out)
    print("sweep median max |F| [N]: " + "; ".join(
        f"{m}: " + "/".join(f"{v:.3f}" for v in sw["median"][m]["max"]) for m in CONFIGS), file=out)
    print("PD+SM max |F| per run [N] (speed, Gamma scale: X/Y/Z): " + "; ".join(
        f"({r['speed_scale']:g}, {r['switching_scale']:g}): " + "/".join(f"{v:.3f}" for v in r["max"]["pd_sm"])
        for r in sw["runs"]), file=out)
