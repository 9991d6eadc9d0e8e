"""The paper-style PNG of each plant, amplitude and control period (``plot_runs``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from haptic.experiments.pulses.run import PulseRun, STEADY_SHARE


#: One colour per signal in every pulse figure (a Ts = 0.1 ms figure has no uncompensated run, and
#: its compensated run keeps the colour it has everywhere else).
PLOT_COLOURS = {"none": "tab:red", "compensated": "tab:blue", "v_ref": "black", "f_sys": "tab:orange",
                "f_in": "black", "f_comp": "tab:green", "s": "tab:purple", "steady": "0.88"}


def steady_windows(time_s: np.ndarray, f_in: np.ndarray) -> list[tuple[float, float]]:
    """The windows the metrics average over: the last ``STEADY_SHARE`` of every half-period after the first period.

    The half-period is read off the signal (the first sign change of F_in), as ``_metrics`` uses it.
    """
    if len(time_s) < 3:
        return []
    flips = np.flatnonzero(np.diff(np.sign(f_in)) != 0)
    if not len(flips):
        return []
    half = float(time_s[flips[0] + 1] - time_s[0])
    t_end = float(time_s[-1])
    out = []
    k = 2  # the first period (two half-periods) is skipped
    while k * half < t_end:
        a, b = (k + 1 - STEADY_SHARE) * half, min((k + 1) * half, t_end)
        if a < b:
            out.append((a, b))
        k += 1
    return out


def plot_runs(runs: list[PulseRun], plot_dir: Path) -> list[Path]:
    """Paper-style figures per plant, amplitude and control period (cf. Figs. 10-23).

    Panels: velocity against the reference model (the uncompensated run on top, in red); F_sys and
    F_in on one axis with their steady ratio printed; the compensator's output F_comp; the sliding
    variable s = v - v_hat; and a 50 ms zoom of the tracking error inside the last steady window
    (the chatter). The steady windows the metrics average over are shaded; legends sit outside the
    axes; colours are fixed per signal (``PLOT_COLOURS``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    c = PLOT_COLOURS
    plot_dir.mkdir(parents=True, exist_ok=True)
    out = []
    keys = sorted({(r.plant, r.amplitude_n, r.control_period_s) for r in runs if r.signals},
                  key=lambda k: (k[0], -k[1], -k[2]))
    for plant, amp, dt in keys:
        group = [r for r in runs if (r.plant, r.amplitude_n, r.control_period_s) == (plant, amp, dt) and r.signals]
        comp = next((r for r in group if r.compensator != "none"), None)
        fig = plt.figure(figsize=(10, 11))
        gs = fig.add_gridspec(5, 1, height_ratios=[3, 2.5, 1.6, 1.6, 1.6], hspace=0.45)
        ax_v = fig.add_subplot(gs[0])
        ax_f = fig.add_subplot(gs[1], sharex=ax_v)
        ax_c = fig.add_subplot(gs[2], sharex=ax_v)
        ax_s = fig.add_subplot(gs[3], sharex=ax_v)
        ax_z = fig.add_subplot(gs[4])
        ref = group[0].signals
        windows = steady_windows(ref["time_s"], ref["f_in_n"])
        for ax in (ax_v, ax_f, ax_c, ax_s):
            for a, b in windows:
                ax.axvspan(a, b, color=c["steady"], lw=0, zorder=0)
            ax.axhline(0.0, color="0.75", lw=0.5, ls=":", zorder=1)
        for r in group:
            sig = r.signals
            kind = "compensated" if r.compensator != "none" else "none"
            label = (f"v (compensated, {r.compensator})" if kind == "compensated" else
                     f"v (no compensation{': stuck' if not r.moved else ''})")
            # the uncompensated trace is drawn over the others (and the zero line) in its own colour:
            # a stuck handle's velocity lies on zero, where a thin grey line disappeared
            ax_v.plot(sig["time_s"], sig["velocity_m_per_s"], lw=1.4 if kind == "none" else 0.8, color=c[kind],
                      label=label, zorder=3 if kind == "none" else 2)
        if comp is not None:
            sig = comp.signals
            t = sig["time_s"]
            ax_v.plot(t, sig["reference_velocity_m_per_s"], "--", lw=1.0, color=c["v_ref"], label="v_ref (reference model)")
            # One axis for both: F_sys is 10-1000 x F_in (the point of the compensator), which a
            # second axis scaled to F_in hid; the ratio is printed on the panel too.
            ax_f.plot(t, sig["f_sys_n"], lw=0.6, color=c["f_sys"], label="F_sys = F_in + F_comp")
            ax_f.plot(t, sig["f_in_n"], lw=1.4, color=c["f_in"], label="F_in (operator side)", zorder=3)
            f_lim = 1.1 * max(float(np.max(np.abs(sig["f_sys_n"]))), 2.5 * amp)
            ax_f.set_ylim(-f_lim, f_lim)
            ratio = comp.f_sys_over_f_in
            ratio_text = f"{ratio:.0f}" if ratio >= 100 else f"{ratio:.3g}"
            ax_f.set_title(f"F_sys is {ratio_text} x F_in = ±{amp:g} N in steady state "
                           "(the compensation the operator does not have to push)", fontsize=8)
            ax_f.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            ax_c.plot(t, sig["f_comp_n"], lw=0.6, color=c["f_comp"], label="F_comp (compensator)")
            ax_s.plot(t, sig["sliding_variable_m_per_s"], lw=0.6, color=c["s"], label="s = v - v_hat")
            if windows:
                a, b = windows[-1]
                z0 = max(a, b - 0.05)
                m = (t >= z0) & (t <= b)
                err = sig["velocity_m_per_s"][m] - sig["reference_velocity_m_per_s"][m]
                ax_z.plot((t[m] - z0) * 1e3, err * 1e3, lw=0.8, color=c["compensated"], marker=".", ms=2,
                          label="v - v_ref (compensated)")
                ax_z.axhline(0.0, color="0.6", lw=0.5)
                ax_z.set_title(f"chatter: the last 50 ms of the last steady window (t = {z0:.2f}-{b:.2f} s); "
                               f"RMS {comp.chatter_rms_m_per_s * 1e3:.3g} mm/s over all windows", fontsize=8)
                ax_z.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            ax_c.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            ax_s.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        else:
            ax_f.plot(ref["time_s"], ref["f_sys_n"], lw=0.6, color=c["f_sys"], label="F_sys = F_in")
            ax_f.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        handles, labels = ax_v.get_legend_handles_labels()
        handles.append(Patch(color=c["steady"], label="steady windows (metrics)"))
        ax_v.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        ax_v.set_ylabel("velocity [m/s]")
        ax_v.set_title(f"{plant}: alternating {amp:g} N pulses, Ts = {dt * 1e3:g} ms (cf. Figs. 10-23)")
        ax_f.set_ylabel("F_sys [N]")
        ax_c.set_ylabel("F_comp [N]")
        ax_s.set_ylabel("s [m/s]")
        ax_s.set_xlabel("time [s]")
        ax_z.set_xlabel("time in the window [ms]")
        ax_z.set_ylabel("v - v_ref [mm/s]")
        for ax in (ax_v, ax_f, ax_c):
            ax.tick_params(labelbottom=False)
        fig.subplots_adjust(left=0.12, right=0.72, top=0.96, bottom=0.05)
        p = plot_dir / f"pulses_{plant}_{amp:g}N_Ts{dt * 1e3:g}ms.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        out.append(p)
    return out
