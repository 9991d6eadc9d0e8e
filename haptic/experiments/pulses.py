"""Square-pulse experiments of the paper (Sect. 5-6, Figs. 10-23).

The operator-side force F_in is a square wave of +/-A (default period 2 s, so 1 s = 8 reference
time constants per sign, 3 periods); F_in feeds the reference model 20/(s+8) and the sliding-mode
compensator produces F_sys = F_in + F_comp for the mechanism (Fig. 7). Without compensation the
mechanism gets F_sys = F_in.

Metrics (per run):
    ``steady_velocity_m_per_s``: mean of v*sign(F_in) over the last 40 % of every half-period after
        the first period (the "steady velocity" of Figs. 10-19).
    ``reference_velocity_m_per_s``: the same statistic of the reference model's velocity.
    ``tracking_error_rms_rel``: RMS(v - v_hat) over t > one period, divided by 2.5 A (the reference
        model's steady velocity), so 1.0 means an error as large as the signal.
    ``f_sys_peak_n``: max |F_sys| after the first period; ``f_sys_steady_pos_n``/``_neg_n``: mean
        F_sys over the steady windows of the +A and -A half-periods.
    ``chatter_rms_m_per_s``: RMS of v - v_hat inside the steady windows (the limit cycle).
    ``sliding_fraction``: share of control steps in sliding mode (``controllers.SLIDING_WINDOW_STEPS``).
    ``moved``: the handle travelled more than 1 mm peak to peak.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers import COMPENSATOR_VARIANTS, CompensatorParams
from haptic.design import PULSE_PLANT_DEFAULTS as PLANT_DEFAULTS
from haptic.friction import FRICTION_LAWS
from haptic.inputs import square_wave
from haptic.loop import FLAG_SLIDING, DeviceMaster
from haptic.params import (
    COMPENSATOR_PRESETS,
    CONTROL_PERIOD_S,
    REFERENCE_TRANSLATION,
    X_AXIS_IDENTIFIED,
    X_MOTOR_LIMIT_N,
    ReferenceModelParams,
    check_positive,
)
from haptic.pulse import pulse_loop

__all__ = [
    "PulseRun",
    "PULSE_AMPLITUDES_N",
    "square_wave",
    "run_pulse",
    "make_plant",
    "run_pulse_suite",
    "register",
]

#: Amplitudes of Figs. 10-23 [N].
PULSE_AMPLITUDES_N: tuple[float, ...] = (0.1, 0.01, 0.005, 0.001)
#: Share of each half-period (at its end) treated as steady state.
STEADY_SHARE: float = 0.4
#: MuJoCo timestep of the pulse runs with the implicit laws (stiction, none): one physics step per
#: 0.4 ms control period. Their results do not depend on h (tracking errors at 0.1 / 0.01 / 0.005 /
#: 0.001 N: 3.2 / 4.1 / 5.2 / 12.6 % at h = 0.1 ms vs 3.1 / 3.7 / 4.3 / 10.0 % at 0.4 ms; the notes
#: measured breakaway and creep of this frictionloss set-up at 0.4 ms), and it makes the loop ~2.5x
#: cheaper. The smooth law keeps MasterSim's 40 us. ``--physics-dt-s`` overrides.
MUJOCO_IMPLICIT_TIMESTEP_S: float = 4.0e-4
#: Largest pulse amplitude ``haptic pulses`` accepts [N]: the X motor's limit. Beyond it the MuJoCo
#: plant cannot apply F_sys and the 1-DOF model's numbers stop meaning anything.
MAX_AMPLITUDE_N: float = X_MOTOR_LIMIT_N
#: Amplitudes below this are rerun at ``--compare-ts-s`` (the sampling-rate comparison) [N].
COMPARE_BELOW_N: float = 0.0075
#: Control periods ``--ts-s`` / ``--compare-ts-s`` accept [s]: 10 us (100 kHz) to 10 ms (25x the
#: paper's 0.4 ms, already longer than every filter and relay time constant of the compensators).
TS_RANGE_S: tuple[float, float] = (1.0e-5, 1.0e-2)
#: Most control steps of one run (periods x period / Ts): its nine float64 signals are kept in memory
#: (72 B a step, 144 MB at the bound); the default suite's longest run is 60 000 steps.
MAX_RUN_STEPS: int = 2_000_000


@dataclass(slots=True)
class PulseRun:
    """One pulse run: settings, metrics and (optionally) the full-rate signals."""

    plant: str
    compensator: str
    friction: str
    amplitude_n: float
    control_period_s: float
    steady_velocity_m_per_s: float
    reference_velocity_m_per_s: float
    ideal_velocity_m_per_s: float
    tracking_error_rms_rel: float
    chatter_rms_m_per_s: float
    f_sys_peak_n: float
    f_sys_steady_pos_n: float
    f_sys_steady_neg_n: float
    f_sys_over_f_in: float
    sliding_fraction: float
    moved: bool
    follows: bool
    travel_m: float
    f_sys_hf_rms_n: float
    """Chatter: RMS above 50 Hz of F_sys (the motor force: no hand holds the grip) after the first period [N]."""
    wall_s: float
    note: str = ""
    interrupted: bool = False
    fault: str = ""
    """A device fault that ended the run early, in words ("" when none)."""
    signals: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("signals")
        return d


def _as_master(plant):
    """A pulse plant as the spine's ``MasterSide`` (a device behind ``DevicePulsePlant`` is wrapped)."""
    if hasattr(plant, "sense") and hasattr(plant, "actuate"):
        return plant
    device = getattr(plant, "device", None)
    if device is not None:
        return DeviceMaster(device, use_sensor=False, ramp_in_on_reset=True, name=getattr(plant, "name", "device"))
    raise ValueError(f"{type(plant).__name__} is not a master the control loop can drive")


def run_pulse(
    plant,
    amplitude_n: float,
    *,
    compensator: CompensatorParams | None,
    reference: ReferenceModelParams = REFERENCE_TRANSLATION,
    period_s: float = 2.0,
    n_periods: int = 3,
    friction: str = "",
    keep_signals: bool = True,
    rig=None,
) -> PulseRun:
    """Run one square-pulse experiment on ``plant`` through the control spine (``pulse_loop``).

    Args:
        plant: a master (``OneDofPlant``, a ``MasterSim`` from ``make_plant``, or a device plant
            from ``haptic.drivers.pulse_plant_from_url``).
        amplitude_n: pulse amplitude A [N], > 0.
        compensator: sliding-mode settings, or None for "no compensation" (F_sys = F_in).
        reference: reference model (default Eq. 1).
        period_s: square-wave period [s].
        n_periods: number of periods (>= 2: the first is skipped by the metrics).
        friction: label of the plant's friction law, for the report.
        keep_signals: keep the full-rate arrays in ``PulseRun.signals``.
        rig: the realism model between master and law (``haptic.rig``; None/ideal: none).
    """
    check_positive("amplitude_n", amplitude_n)
    check_positive("period_s", period_s)
    if n_periods < 2:
        raise ValueError(f"n_periods must be >= 2 (the first period is skipped), got {n_periods!r}")
    master = _as_master(plant)
    dt = master.dt_s
    n = int(round(n_periods * period_s / dt))
    loop = pulse_loop(master, amplitude_n, compensator=compensator, reference=reference, period_s=period_s, rig=rig)
    rec = loop.run(n, catch_interrupt=True)
    n = rec.n_ticks
    master.sense()
    t = rec.t_s
    x_log = rec.x_m[:, 0].copy()
    f_in = rec.f_in[:, 0].copy()
    f_sys = rec.f_sys[:, 0].copy()
    f_comp = rec.f_comp[:, 0].copy()
    s_log = rec.s[:, 0].copy()
    sliding = (rec.flags[:, 0].astype(np.int64) & int(FLAG_SLIDING)) != 0
    v_hat = rec.v_hat[:, 0]
    # Velocity after each tick (v at t_{k+1}) against the reference at the same instant.
    v = np.append(rec.v[1:, 0], master.vel_l[0]) if n else np.empty(0)
    v_ref_next = np.append(v_hat[1:], v_hat[-1]) if n else np.empty(0)
    metrics = _metrics(t, v, v_ref_next, f_in, f_sys, sliding, x_log, amplitude_n, period_s, reference, dt)
    run = PulseRun(
        plant=getattr(plant, "name", "plant"),
        compensator=compensator.variant if compensator is not None else "none",
        friction=friction,
        amplitude_n=amplitude_n,
        control_period_s=dt,
        wall_s=rec.wall_s,
        interrupted=rec.interrupted,
        fault=rec.fault,
        **metrics,
    )
    if keep_signals:
        run.signals = {
            "time_s": t, "velocity_m_per_s": v, "reference_velocity_m_per_s": v_ref_next,
            "position_m": x_log, "f_in_n": f_in, "f_sys_n": f_sys, "f_comp_n": f_comp,
            "sliding_variable_m_per_s": s_log, "sliding": sliding.astype(np.float64),
        }
    return run


def _metrics(t, v, v_ref, f_in, f_sys, sliding, x, amplitude, period, reference, dt) -> dict:
    half = 0.5 * period
    phase = (t % half) / half
    steady = (t >= period) & (phase >= 1.0 - STEADY_SHARE)
    after = t >= period
    sgn = np.sign(f_in)
    ideal = amplitude * reference.dc_gain_m_per_s_per_n
    vs = float(np.mean(v[steady] * sgn[steady])) if steady.any() else math.nan
    vr = float(np.mean(v_ref[steady] * sgn[steady])) if steady.any() else math.nan
    err = v - v_ref
    rel = float(np.sqrt(np.mean(err[after] ** 2)) / ideal) if after.any() else math.nan
    chatter = float(np.sqrt(np.mean(err[steady] ** 2))) if steady.any() else math.nan
    pos = steady & (sgn > 0)
    neg = steady & (sgn < 0)
    fpos = float(np.mean(f_sys[pos])) if pos.any() else math.nan
    fneg = float(np.mean(f_sys[neg])) if neg.any() else math.nan
    travel = float(np.ptp(x)) if x.size else 0.0
    from haptic.metrics import high_frequency_rms

    hf = float(high_frequency_rms(f_sys[after][:, None], dt)[0]) if after.sum() > 8 else math.nan
    return {
        "steady_velocity_m_per_s": vs,
        "reference_velocity_m_per_s": vr,
        "ideal_velocity_m_per_s": ideal,
        "tracking_error_rms_rel": rel,
        "chatter_rms_m_per_s": chatter,
        "f_sys_peak_n": float(np.max(np.abs(f_sys[after]))) if after.any() else math.nan,
        "f_sys_steady_pos_n": fpos,
        "f_sys_steady_neg_n": fneg,
        "f_sys_over_f_in": float(np.mean(np.abs(f_sys[steady])) / amplitude) if steady.any() else math.nan,
        "sliding_fraction": float(np.mean(sliding)) if sliding.size else 0.0,
        "moved": travel > 1.0e-3,
        "follows": bool(abs(vs - vr) <= 0.05 * abs(vr)) if vr == vr and vr != 0 else False,
        "travel_m": travel,
        "f_sys_hf_rms_n": hf,
    }


def make_plant(kind: str, *, friction: str, dt_s: float = CONTROL_PERIOD_S, offset_n: float | None = None,
               physics_dt_s: float | None = None):
    """Build a pulse plant: ``"1dof"`` (paper model, X axis) or ``"mujoco"`` (X axis of the MJCF master).

    Args:
        kind: ``"1dof"`` or ``"mujoco"``.
        friction: friction law.
        dt_s: control period [s].
        offset_n: override the X axis' F_off [N] (Table 2 says 0.03, Appendix A 0.069683).
        physics_dt_s: MuJoCo timestep (None: MasterSim's default) or the 1-DOF substep.
    """
    if friction not in FRICTION_LAWS:
        raise ValueError(f"unknown friction law {friction!r}; choose one of {', '.join(FRICTION_LAWS)}")
    x = X_AXIS_IDENTIFIED
    if offset_n is not None:
        from dataclasses import replace

        x = replace(x, offset_n=offset_n)
    if kind == "1dof":
        from haptic.plant import OneDofPlant

        return OneDofPlant(x, friction=friction, dt_s=dt_s, substep_s=physics_dt_s or 1.0e-5)
    if kind == "mujoco":
        from haptic.master import MasterSim
        from haptic.params import MASTER_AXES

        if physics_dt_s is None and friction != "smooth":
            physics_dt_s = dt_s if dt_s <= MUJOCO_IMPLICIT_TIMESTEP_S else None
        sim = MasterSim(friction=friction, control_period_s=dt_s, physics_timestep_s=physics_dt_s,
                        axes=(x,) + MASTER_AXES[1:])
        sim.use_grip_sensor = False  # nobody holds the grip: F_in is the software pulse (Sect. 6)
        sim.name = "mujoco-x"
        return sim
    raise ValueError(f"unknown plant {kind!r}; choose '1dof' or 'mujoco'")


def run_pulse_suite(
    plants: list[str],
    amplitudes: list[float],
    *,
    friction: str | None = None,
    compensator: CompensatorParams | None = None,
    period_s: float = 2.0,
    n_periods: int = 3,
    dt_s: float = CONTROL_PERIOD_S,
    compare_dt_s: float = 1.0e-4,
    compare_below_n: float = COMPARE_BELOW_N,
    keep_signals: bool = True,
    device_plant=None,
    offset_n: float | None = None,
    physics_dt_s: float | None = None,
    on_run=None,
    rig=None,
) -> list[PulseRun]:
    """All runs of ``haptic pulses``: per plant and amplitude, without and with compensation,
    plus the compensated run at ``compare_dt_s`` for amplitudes below ``compare_below_n``.

    ``on_run(run)`` (optional) is called with each run as soon as it has completed (not for an
    interrupted one), e.g. to flush it to a recording."""
    runs: list[PulseRun] = []

    def done(r: PulseRun) -> None:
        runs.append(r)
        if on_run is not None and not r.interrupted:
            on_run(r)

    for kind in plants:
        law = friction or PLANT_DEFAULTS[kind][0]
        comp = compensator or COMPENSATOR_PRESETS[PLANT_DEFAULTS[kind][1]]
        plant = device_plant if kind == "device" else make_plant(
            kind, friction=law, dt_s=dt_s, offset_n=offset_n, physics_dt_s=physics_dt_s)
        for a in amplitudes:
            for c in (None, comp):
                done(run_pulse(plant, a, compensator=c, period_s=period_s, n_periods=n_periods,
                               friction=law, keep_signals=keep_signals, rig=rig))
                if runs[-1].interrupted or runs[-1].fault:  # Ctrl-C, or a device fault: stop here
                    _annotate(runs)
                    return runs
        if compare_dt_s and kind != "device":
            fast = make_plant(kind, friction=law, dt_s=compare_dt_s, offset_n=offset_n,
                              physics_dt_s=physics_dt_s if physics_dt_s and physics_dt_s <= compare_dt_s else None)
            for a in amplitudes:
                if a < compare_below_n:
                    r = run_pulse(fast, a, compensator=comp, period_s=period_s, n_periods=n_periods,
                                  friction=law, keep_signals=keep_signals, rig=rig)
                    done(r)
                    if r.interrupted:
                        _annotate(runs)
                        return runs
            fast.close()
        if kind != "device":
            plant.close()
    _annotate(runs)
    return runs


def _annotate(runs: list[PulseRun]) -> None:
    """Explain degraded tracking with the measured chatter and the faster-sampling rerun."""
    for r in runs:
        if r.compensator == "none":
            if not r.moved or r.steady_velocity_m_per_s < 0.05 * r.reference_velocity_m_per_s:
                brk = X_AXIS_IDENTIFIED.breakaway_n
                if r.amplitude_n < brk:
                    r.note = f"does not follow: F_in {r.amplitude_n:g} N is below breakaway (~{brk:.2f} N ideal sign)"
                else:  # it broke away: what stops it is not friction (say what was measured)
                    r.note = (f"does not follow although F_in {r.amplitude_n:g} N is above breakaway (~{brk:.2f} N): "
                              f"the handle moved {r.travel_m * 1e3:.0f} mm peak to peak, its steady velocity "
                              f"{r.steady_velocity_m_per_s:.3g} m/s against the reference model's "
                              f"{r.reference_velocity_m_per_s:.3g} m/s (a 2.5 A m/s reference cannot be held "
                              "over the handle's travel)")
            continue
        if r.tracking_error_rms_rel > 0.10:
            chatter_mm = r.chatter_rms_m_per_s * 1e3
            signal_mm = r.ideal_velocity_m_per_s * 1e3
            if r.chatter_rms_m_per_s < 0.5 * r.tracking_error_rms_rel * r.ideal_velocity_m_per_s:
                note = (f"degraded by reversal transients (steady chatter only {chatter_mm:.2f} mm/s RMS "
                        f"vs signal {signal_mm:.2f} mm/s)")
            else:
                note = f"degraded: limit-cycle chatter {chatter_mm:.2f} mm/s RMS vs signal {signal_mm:.2f} mm/s"
            for f in runs:
                if (f.plant == r.plant and f.amplitude_n == r.amplitude_n and f.compensator == r.compensator
                        and f.control_period_s < r.control_period_s):
                    note += (f"; at Ts = {f.control_period_s * 1e3:g} ms the error is "
                             f"{f.tracking_error_rms_rel * 100:.1f} % (sampling-rate limit)")
            r.note = note


def format_table(runs: list[PulseRun]) -> str:
    """The runs as a table; the notes follow it, numbered, wrapped at word boundaries."""
    import textwrap

    w = max([10] + [len(r.plant) for r in runs])  # a device URL is the plant's name
    wc = max([7] + [len(r.compensator) for r in runs])  # super_twisting, adaptive
    hdr = (f"{'plant':<{w}} {'friction':<8} {'comp':<{wc}} {'Ts ms':>5} {'F_in N':>7} {'v_ss m/s':>10} {'v_ref m/s':>10} "
           f"{'rel.err':>8} {'F_sys pk N':>10} {'F_sys/F_in':>10} {'>50Hz N':>8} {'sliding':>7} {'moved':>5}  note")
    lines = [hdr, "-" * len(hdr)]
    notes: list[str] = []
    for r in runs:
        mark = ""
        if r.note:
            if r.note not in notes:
                notes.append(r.note)
            mark = f"[{notes.index(r.note) + 1}]"
        if r.interrupted:
            mark = (mark + " interrupted").strip()
        if getattr(r, "fault", ""):
            mark = (mark + " FAULT (below)").strip()
        lines.append(
            f"{r.plant:<{w}} {r.friction:<8} {r.compensator:<{wc}} {r.control_period_s * 1e3:5.2f} {r.amplitude_n:7.3f} "
            f"{r.steady_velocity_m_per_s:10.5f} {r.reference_velocity_m_per_s:10.5f} "
            f"{r.tracking_error_rms_rel * 100:7.1f}% {r.f_sys_peak_n:10.3f} {r.f_sys_over_f_in:10.1f} "
            f"{r.f_sys_hf_rms_n:8.3f} {r.sliding_fraction * 100:6.1f}% {'yes' if r.moved else 'no':>5}  {mark}"
        )
    for i, n in enumerate(notes, 1):
        lines.extend(textwrap.wrap(n, width=100, initial_indent=f"[{i}] ", subsequent_indent=" " * (len(str(i)) + 3)))
    return "\n".join(lines)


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


def _compensator_from_args(args) -> CompensatorParams | None:
    if (args.preset is None and args.variant is None and args.gamma_n is None and args.relay_tau_s is None
            and args.velocity_stages is None):
        return None
    base = COMPENSATOR_PRESETS[args.preset or "paper"]
    changes = {}
    if args.variant is not None:
        changes["variant"] = args.variant
        if args.variant == "dob" and not base.has_feedforward:
            # the observer needs the plant model: the X axis as identified (Appendix A), and only
            # the observer uses it (no inertia feed-forward), as controllers.design does for dob
            x = X_AXIS_IDENTIFIED
            changes.update(model_mass_kg=x.mass_kg, model_damping_n_s_per_m=x.damping_n_s_per_m,
                           inertia_feedforward=False)
        if args.variant == "adaptive" and base.adaptation_rate_n_per_m == 0.0:
            # controllers.design's adaptive rule on the preset's Gamma and phi (a zero rate freezes Gamma)
            g, phi = args.gamma_n or base.switching_gain_n, base.boundary_layer_m_per_s
            changes.update(adaptation_rate_n_per_m=g / (0.01 * 2.0 * phi), adaptive_gain_min_n=0.1 * g,
                           adaptive_gain_max_n=2.0 * g)
    if args.gamma_n is not None:
        changes["switching_gain_n"] = args.gamma_n
    if args.relay_tau_s is not None:
        changes["relay_filter_tau_s"] = args.relay_tau_s
    if args.velocity_stages is not None:
        changes["velocity_filter_stages"] = args.velocity_stages
    try:
        return base.replace(**changes)
    except ValueError as exc:  # name the option as well as the parameter
        opts = {"variant": "--variant", "switching_gain_n": "--gamma-n", "relay_filter_tau_s": "--relay-tau-s",
                "velocity_filter_stages": "--velocity-stages"}
        names = [o for k, o in opts.items() if k in changes and (k in str(exc) or str(changes[k]) in str(exc))]
        raise ValueError(f"{'/'.join(names) or 'compensator option'}: {exc}") from None


def _n_runs(plants: list[str], amplitudes, compare_dt_s: float, compare_below_n: float = COMPARE_BELOW_N) -> int:
    """How many runs ``run_pulse_suite`` makes (for the progress report)."""
    n = 0
    for kind in plants:
        n += 2 * len(amplitudes)
        if compare_dt_s and kind != "device":
            n += sum(a < compare_below_n for a in amplitudes)
    return n


def _resolved(plants: list[str], args, comp: CompensatorParams | None) -> dict:
    """What each plant ran with after the defaults were applied (friction, compensator, timesteps)."""
    out = {}
    for kind in plants:
        law = args.friction or PLANT_DEFAULTS[kind][0]
        preset = None if comp is not None else PLANT_DEFAULTS[kind][1]
        c = comp or COMPENSATOR_PRESETS[preset]
        phys = args.physics_dt_s
        if phys is None and kind == "mujoco" and law != "smooth":
            phys = args.ts_s if args.ts_s <= MUJOCO_IMPLICIT_TIMESTEP_S else "MasterSim default"
        elif phys is None and kind == "1dof":
            phys = 1.0e-5
        out[kind] = {"friction": law, "compensator_preset": preset or "(from options)",
                     "compensator": asdict(c), "control_period_s": args.ts_s, "physics_dt_s": phys,
                     "compare_control_period_s": args.compare_ts_s, "offset_n": args.offset_n,
                     "reference_model": asdict(REFERENCE_TRANSLATION)}
    return out


def _check_args(args) -> None:
    """Every input check of ``haptic pulses``, before any work (one line naming the option)."""
    from haptic.cliutil import check_output_dir, check_output_file

    for a in args.amplitudes:
        if not (math.isfinite(a) and 0 < a <= MAX_AMPLITUDE_N):
            raise ValueError(f"--amplitudes {a!r}: must be in (0, {MAX_AMPLITUDE_N:g}] N (the X motor's limit)")
    check_positive("--period-s", args.period_s)
    if args.periods < 2:
        raise ValueError(f"--periods must be >= 2 (the first period is skipped), got {args.periods!r}")
    lo, hi = TS_RANGE_S
    check_positive("--ts-s", args.ts_s)
    if not lo <= args.ts_s <= hi:
        raise ValueError(f"--ts-s {args.ts_s!r}: must be a control period in [{lo:g}, {hi:g}] s (paper 4e-4)")
    if not (math.isfinite(args.compare_ts_s) and (args.compare_ts_s == 0 or lo <= args.compare_ts_s <= hi)):
        raise ValueError(f"--compare-ts-s {args.compare_ts_s!r}: must be 0 (off) or a control period in "
                         f"[{lo:g}, {hi:g}] s")
    for opt, ts in (("--ts-s", args.ts_s), ("--compare-ts-s", args.compare_ts_s)):
        if ts and args.periods * args.period_s / ts > MAX_RUN_STEPS:
            raise ValueError(f"--periods {args.periods} x --period-s {args.period_s:g} at {opt} {ts:g} is "
                             f"{args.periods * args.period_s / ts:.3g} control steps; at most {MAX_RUN_STEPS:,} "
                             "a run (its signals are kept in memory)")
    for opt, v in (("--offset-n", args.offset_n), ("--physics-dt-s", args.physics_dt_s)):
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{opt} must be finite, got {v!r}")
    if args.physics_dt_s is not None:
        check_positive("--physics-dt-s", args.physics_dt_s)
        if not 1.0e-6 <= args.physics_dt_s <= args.ts_s:
            raise ValueError(f"--physics-dt-s {args.physics_dt_s!r}: must be in [1e-06, --ts-s {args.ts_s:g}] s "
                             "(at least one physics step per control period)")
    if args.offset_n is not None and abs(args.offset_n) > MAX_AMPLITUDE_N:
        raise ValueError(f"--offset-n {args.offset_n!r}: must be within +-{MAX_AMPLITUDE_N:g} N")
    if args.velocity_stages is not None and args.velocity_stages < 1:
        raise ValueError(f"--velocity-stages must be >= 1, got {args.velocity_stages!r}")
    check_output_file("--json", args.json)
    check_output_file("--save", args.save)
    check_output_dir("--plot-dir", args.plot_dir)
    check_output_dir("--export", args.export)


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


def _json_safe(d: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def _cmd(args) -> int:
    _check_args(args)
    import contextlib
    import signal

    from haptic.cliutil import Progress, record_params, run_config_record, write_json

    comp = _compensator_from_args(args)
    from haptic.rig import rig_from_args

    rig = rig_from_args(args)
    plants = ["1dof", "mujoco"] if args.plant == "both" else [args.plant]
    if args.device:
        plants = ["device"]
    guard = None
    if args.save:
        from haptic.interrupts import InterruptGuard

        # SIGINT and SIGTERM -> one KeyboardInterrupt, never inside the write of a run.
        guard = InterruptGuard(reraise=False)
    device_plant = None
    recording: PulseRecording | None = None
    completed: list[PulseRun] = []
    runs: list[PulseRun] = []
    interrupted = False
    progress = Progress(_n_runs(plants, args.amplitudes, args.compare_ts_s), "haptic pulses: runs",
                        quiet=args.quiet or bool(args.save), delay_s=0.0)  # --save reports each run itself

    def on_run(r: PulseRun) -> None:
        with guard.deferred() if guard is not None else contextlib.nullcontext():
            completed.append(r)
            if recording is not None:
                recording.add(r)
        progress.advance(1, f"{r.plant} {r.amplitude_n:g} N {r.compensator}")

    with guard if guard is not None else contextlib.nullcontext():
        try:
            if args.device:
                from haptic.drivers import pulse_plant_from_url

                device_plant = pulse_plant_from_url(args.device, axis=0)
            if args.save:
                with guard.deferred():  # a signal here is raised once ``recording`` is set (and closed)
                    recording = PulseRecording(args.save, guard=guard, announce=True)
                    extra = ""
                    if args.compare_ts_s and not args.device and any(a < COMPARE_BELOW_N for a in args.amplitudes):
                        # one file has one time base: the Ts-comparison reruns get a file of their own
                        side = recording.path.with_name(
                            f"{recording.path.stem}_Ts{args.compare_ts_s * 1e3:g}ms{recording.path.suffix}")
                        extra = (f" (the Ts = {args.compare_ts_s * 1e3:g} ms reruns of amplitudes < 7.5 mN go to "
                                 f"{side}: one file per control period; --compare-ts-s 0 skips them)")
                    print(f"haptic: recording to {recording.path}{extra}; each run is written as it completes",
                          file=sys.stderr, flush=True)
            runs = run_pulse_suite(
                plants, list(args.amplitudes), friction=args.friction, compensator=comp,
                period_s=args.period_s, n_periods=args.periods, dt_s=args.ts_s, compare_dt_s=args.compare_ts_s,
                keep_signals=bool(args.plot_dir or args.save or args.export), device_plant=device_plant,
                offset_n=args.offset_n, physics_dt_s=args.physics_dt_s, on_run=on_run, rig=rig,
            )
            interrupted = any(r.interrupted for r in runs)
            if recording is not None and runs and runs[-1].interrupted:
                recording.add(runs[-1])  # the part of the interrupted run that ran
            if guard is not None:
                guard.hold()  # from here on a signal only sets the exit status: the files get closed
        except KeyboardInterrupt:  # outside a run's control loop (between runs, while writing one)
            if guard is not None:
                guard.hold()
            interrupted = True
            runs = list(completed)
        finally:
            progress.close()
            if guard is not None:
                guard.hold()
            if args.save and recording is None and interrupted:
                recording = PulseRecording(args.save, guard=guard, announce=True)  # stopped before it opened: an empty file
            files = recording.close() if recording is not None else []
            if device_plant is not None:
                stats = getattr(device_plant, "stats", None)
                if callable(stats):
                    print("link statistics:", json.dumps(stats(), default=float))
                device_plant.close()
        # The guard stays installed (held) to the end: a signal from here on only sets the exit status.
        for p in files:
            print(f"wrote {p}")
        print(format_table(runs))
        if args.json:
            cfg = run_config_record("pulses", record_params(args))
            cfg["resolved"] = _resolved(plants, args, comp) | {"rig": rig.summary()}
            write_json(args.json, {"config": cfg, "runs": [r.summary() for r in runs]})
        if args.plot_dir:
            for p in plot_runs(runs, Path(args.plot_dir)):
                print(f"wrote {p}")
        if args.export:
            for p in export_runs(runs, Path(args.export)):
                print(f"wrote {p}")
        signum = guard.signum if guard is not None else None
        faults = [r for r in runs if getattr(r, "fault", "")]
        for r in faults:
            print(f"haptic pulses: the run {r.plant} {r.amplitude_n:g} N {r.compensator} ended on a device fault: "
                  f"{r.fault}", file=sys.stderr)
        if not interrupted and signum is None:
            return 1 if faults else 0
        n_done = sum(not r.interrupted for r in runs)
        how = f"interrupted ({signal.Signals(signum).name})" if signum is not None else "interrupted"
        if recording is not None:
            n_rec = sum(not r.interrupted for r, *_ in recording.written)
            part = " and the part of the interrupted run that ran" if recording.partial else ""
            saved = f"the {n_rec} completed run(s){part} were written to {', '.join(map(str, files))}"
        else:
            saved = "nothing was recorded (no --save)"
        print(f"haptic: {how} after {n_done} completed run(s); {saved}", file=sys.stderr)
        return guard.exit_code if signum is not None else 130  # the guard restores the handlers on return


#: Pulse signal names -> the names ``haptic.recording`` lays out like the paper's figures.
RRD_NAMES = {"velocity_m_per_s": "v_m_per_s", "reference_velocity_m_per_s": "v_ref_m_per_s", "f_in_n": "f_in_n",
             "f_sys_n": "f_sys_n", "f_comp_n": "f_comp_n", "sliding_variable_m_per_s": "s_m_per_s",
             "position_m": "pos_m", "sliding": "sliding_flag"}


#: Line colours of the uncompensated runs in a pulse recording (the compensated runs keep the
#: recording's colours: velocity blue, F_sys red, ...), so the two runs of an amplitude differ.
RRD_UNCOMPENSATED_COLOURS = {"v_m_per_s": (127, 127, 127), "v_ref_m_per_s": (188, 189, 34),
                             "f_in_n": (23, 190, 207), "f_sys_n": (140, 86, 75), "f_comp_n": (140, 86, 75),
                             "s_m_per_s": (227, 119, 194), "pos_m": (188, 189, 34), "sliding_flag": (127, 127, 127)}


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


def register(sub) -> None:
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        add_quiet_option,
        finite_float,
        help_text,
        nonnegative_float,
        positive_float,
        positive_int,
    )

    p = sub.add_parser("pulses", help="square-pulse experiments (Figs. 10-23)",
                       description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--plant", choices=["1dof", "mujoco", "both"], default="both",
                   help="the paper's 1-DOF model, the X axis of the MuJoCo master, or both")
    p.add_argument("--amplitudes", type=positive_float, nargs="+", default=list(PULSE_AMPLITUDES_N), metavar="N",
                   help="pulse amplitudes [N]")
    p.add_argument("--period-s", type=positive_float, default=2.0, help="square-wave period [s]")
    p.add_argument("--periods", type=int, default=3, help="number of periods, >= 2 (the first one is skipped by the metrics)")
    p.add_argument("--ts-s", type=positive_float, default=CONTROL_PERIOD_S, help="control period [s] (paper 4e-4)")
    p.add_argument("--compare-ts-s", type=nonnegative_float, default=1.0e-4,
                   help="rerun amplitudes < 7.5 mN at this control period [s] (0 disables)")
    p.add_argument("--friction", choices=list(FRICTION_LAWS), default=None,
                   help="friction law (default: smooth on 1dof, stiction on mujoco)")
    per_plant = ", ".join(f"{c} on {k}" for k, (_, c) in PLANT_DEFAULTS.items())
    p.add_argument("--preset", choices=sorted(COMPENSATOR_PRESETS), default=None,
                   help=f"compensator preset (default: {per_plant}; with --variant or a gain alone: paper)")
    p.add_argument("--variant", choices=COMPENSATOR_VARIANTS, default=None,
                   help="compensator variant (default: the preset's); dob gets the identified X axis "
                        "(Appendix A) as its observer model, adaptive controllers.design's adaptation rule")
    p.add_argument("--gamma-n", type=float, default=None, help="switching gain Gamma [N] (default: the preset's)")
    p.add_argument("--relay-tau-s", type=float, default=None, help="relay filter time constant T_f [s] (default: the preset's)")
    p.add_argument("--velocity-stages", type=positive_int, default=None,
                   help="identical velocity filters in series (Sect. 4.2 says three; default: the preset's)")
    p.add_argument("--offset-n", type=finite_float, default=None, help="override F_off of the X axis [N] (Table 2: 0.03)")
    p.add_argument("--physics-dt-s", type=positive_float, default=None,
                   help="MuJoCo timestep or 1-DOF integration substep [s] (default: per friction law)")
    p.add_argument("--device", default=None, help="run on a driver instead, e.g. udp://127.0.0.1:7700 or sim://")
    add_json_option(p, "the runs (metrics per run)")
    p.add_argument("--plot-dir", default=None, metavar="DIR", help="write paper-style PNG figures into DIR")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="record every signal to a rerun file; the --compare-ts-s reruns go beside it to "
                        "FILE_Ts<ms>ms.rrd (one file per control period)")
    p.add_argument("--export", default=None, metavar="DIR",
                   help="write every run's time series into DIR as .npz and .csv (one pair per run)")
    add_config_option(p, "pulses")
    add_quiet_option(p)
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p)
    p.set_defaults(func=_cmd)
