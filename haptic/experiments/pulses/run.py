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

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from controllers import CompensatorParams
from haptic.design import PULSE_PLANT_DEFAULTS as PLANT_DEFAULTS
from haptic.friction import FRICTION_LAWS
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
