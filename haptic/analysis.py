"""Filippov analysis of the sliding-mode compensator (Sect. 3-4, Eqs. 33-39).

On the sliding surface S (s = v - v_hat = 0, Eq. 28) with ``F_sys = F_in - gamma`` (Eq. 30), the
mechanism follows the reference model exactly when gamma equals the *equivalent control*

    gamma_eq = F_in + F_off - nu v - F_f(v) - m dv_hat/dt,   dv_hat/dt = (F_in - nu_hat v)/m_hat,

which is Eq. 36's left-hand side multiplied by m_eq (force units; the paper adds F_nlf, a force,
to accelerations: erratum 8). The relay gamma = +/-Gamma can produce it as a Filippov convex
combination (Eqs. 15-16, 37) only if

    |gamma_eq| < Gamma                                  (Eq. 36, sliding existence)

and then the fraction of time spent at +Gamma is

    zeta = (gamma_eq/Gamma + 1) / 2                     (Eq. 38, in force units)

and the motion on S is the reference model (Eq. 39): ``dv/dt = (F_in - nu_hat v)/m_hat``.

For the ``eqest`` compensator the integral part supplies gamma_eq and the relay must only cover
its change between two switches (Sect. 4.2), which is far smaller.
"""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np

from haptic.friction import friction_force, stribeck_level
from haptic.params import (
    CONTROL_PERIOD_S,
    PAPER_COMPENSATOR,
    REFERENCE_TRANSLATION,
    X_AXIS_IDENTIFIED,
    AxisPlantParams,
    ReferenceModelParams,
    check_positive,
)

__all__ = [
    "equivalent_control",
    "sliding_exists",
    "zeta",
    "equivalent_dynamics",
    "minimum_switching_gain",
    "pulse_envelope_demand",
    "register",
]


def equivalent_control(v, f_in, plant: AxisPlantParams = X_AXIS_IDENTIFIED,
                       reference: ReferenceModelParams = REFERENCE_TRANSLATION, law: str = "smooth"):
    """gamma_eq [N] on S (v = v_hat) for velocity ``v`` [m/s] and reference input ``f_in`` [N].

    ``law="sign"`` evaluates the ideal-sign friction (its one-sided limit for v != 0).
    """
    v = np.asarray(v, dtype=np.float64)
    f_in = np.asarray(f_in, dtype=np.float64)
    if law == "sign":
        f_fric = np.sign(v) * stribeck_level(v, plant)
    else:
        f_fric = friction_force(v, plant, law)
    dv_ref = (f_in - reference.damping_n_s_per_m * v) / reference.mass_kg
    return f_in + plant.offset_n - plant.damping_n_s_per_m * v - f_fric - plant.mass_kg * dv_ref


def sliding_exists(gamma_eq, switching_gain_n: float):
    """Eq. 36: True where the relay of amplitude Gamma can hold the state on S."""
    check_positive("switching_gain_n", switching_gain_n)
    return np.abs(gamma_eq) < switching_gain_n


def zeta(gamma_eq, switching_gain_n: float):
    """Eq. 38: Filippov weight of f+ (share of time at +Gamma); in [0, 1] iff sliding exists."""
    check_positive("switching_gain_n", switching_gain_n)
    return 0.5 * (np.asarray(gamma_eq) / switching_gain_n + 1.0)


def equivalent_dynamics(v, f_in, reference: ReferenceModelParams = REFERENCE_TRANSLATION):
    """Eq. 39: dv/dt on S, identical to the reference model's (F_in - nu_hat v)/m_hat [m/s^2]."""
    return (np.asarray(f_in) - reference.damping_n_s_per_m * np.asarray(v)) / reference.mass_kg


def minimum_switching_gain(f_in_max_n: float = 0.1, *, plant: AxisPlantParams = X_AXIS_IDENTIFIED,
                           reference: ReferenceModelParams = REFERENCE_TRANSLATION, law: str = "smooth",
                           n_grid: int = 801) -> dict:
    """Smallest Gamma satisfying Eq. 36 over the envelope |F_in| <= f_in_max_n, |v| <= DC gain * f_in_max_n.

    Returns a dict with the gain and the operating point where |gamma_eq| peaks.
    """
    check_positive("f_in_max_n", f_in_max_n)
    v_max = f_in_max_n * reference.dc_gain_m_per_s_per_n
    # Dense near v = 0, where the Stribeck curve changes fastest.
    vv = np.unique(np.concatenate([np.linspace(-v_max, v_max, n_grid),
                                   np.geomspace(1e-7, v_max, n_grid), -np.geomspace(1e-7, v_max, n_grid)]))
    ff = np.linspace(-f_in_max_n, f_in_max_n, 81)
    V, F = np.meshgrid(vv, ff)
    g = np.abs(equivalent_control(V, F, plant, reference, law))
    i = np.unravel_index(int(np.argmax(g)), g.shape)
    return {"gamma_min_n": float(g[i]), "at_velocity_m_per_s": float(V[i]), "at_f_in_n": float(F[i]),
            "envelope": {"f_in_max_n": f_in_max_n, "velocity_max_m_per_s": v_max}, "friction": law}


def pulse_envelope_demand(amplitude_n: float, *, plant: AxisPlantParams = X_AXIS_IDENTIFIED,
                          reference: ReferenceModelParams = REFERENCE_TRANSLATION, law: str = "smooth",
                          period_s: float = 2.0, dt_s: float = CONTROL_PERIOD_S, window_steps: int = 2) -> dict:
    """gamma_eq along the ideal (reference) trajectory of a square-pulse run.

    Returns the largest |gamma_eq| (what a plain relay must exceed) and the largest change of
    gamma_eq over ``window_steps`` samples away from the F_in jumps (what the eqest relay must
    exceed once its integrator has caught up).
    """
    n = int(round(2 * period_s / dt_s))
    t = np.arange(n) * dt_s
    f_in = np.where((t % period_s) < 0.5 * period_s, amplitude_n, -amplitude_n)
    b = reference.gain_1_per_kg * (1 - math.exp(-reference.pole_1_per_s * dt_s)) / reference.pole_1_per_s
    a = math.exp(-reference.pole_1_per_s * dt_s)
    v = np.zeros(n)
    for k in range(1, n):
        v[k] = a * v[k - 1] + b * f_in[k - 1]
    g = equivalent_control(v, f_in, plant, reference, law)
    dg = np.abs(g[window_steps:] - g[:-window_steps])
    # Steady: the last 40 % of each half-period (as the pulse metrics); the rest is the reversal,
    # including the F_in jump itself and the reaching phase through the Stribeck region.
    phase = (t[window_steps:] % (0.5 * period_s)) / (0.5 * period_s)
    steady = phase >= 0.6
    return {
        "amplitude_n": amplitude_n,
        "max_abs_gamma_eq_n": float(np.max(np.abs(g[n // 2:]))),
        "max_delta_gamma_eq_n_steady": float(np.max(dg[steady])) if steady.any() else math.nan,
        "max_delta_gamma_eq_n_reversal": float(np.max(dg[~steady])) if (~steady).any() else math.nan,
    }


def _design_cmd(args) -> int:
    """``haptic analyze --design``: the design's margins on a rig (haptic/margins.py)."""
    import sys

    from haptic.cliutil import record_params, run_config_record, write_json
    from haptic.design import design_for_rig
    from haptic.margins import design_margins, print_margins, verify_encoder, verify_onset
    from haptic.rig import rig_from_args, rig_from_options

    rig = rig_from_args(args)
    design_rig = rig if args.design_rig is None else rig_from_options(args.design_rig)
    design = design_for_rig(design_rig, grip_scale_max=args.design_grip_max)
    res = design_margins(design, rig)
    if args.verify:
        print("analyze --design --verify: simulating the Table 1 spiral per latency and encoder step ...",
              file=sys.stderr, flush=True)
        # scan to one period beyond the predicted onset (at least 6, at most 12 periods)
        pred = res.get("predicted_onset_samples")
        res["verify_onset"] = verify_onset(design, rig, max_samples=min(12.0, max(6.0, (pred or 0.0) + 1.0)))
        res["verify_encoder"] = verify_encoder(design, rig)
    print_margins(res, sys.stdout)
    if args.json:
        write_json(args.json, {"config": run_config_record("analyze", record_params(args)), "design_margins": res,
                               "rig_params": rig.summary()})
    return 0


def _cmd(args) -> int:
    from haptic.cliutil import check_output_file

    from haptic.params import X_MOTOR_LIMIT_N

    for f in args.f_in_max_n:
        if not 0 < f <= X_MOTOR_LIMIT_N:
            raise ValueError(f"--f-in-max-n {f!r}: must be in (0, {X_MOTOR_LIMIT_N:g}] N (the X motor's limit)")
    check_output_file("--json", args.json)
    if args.design:
        return _design_cmd(args)
    if args.verify:
        raise ValueError("--verify belongs to --design")
    plant = X_AXIS_IDENTIFIED
    gammas = {"Appendix A (0.5 N)": 0.5, "Table 2 (0.7 N)": 0.7}
    report = {"plant": plant.name, "envelopes": [], "pulses": [], "paper_gammas": gammas}
    print("Filippov sliding-existence condition (Eq. 36) on the identified X axis, plain relay F_sys = F_in - Gamma sign(s)")
    print(f"{'envelope |F_in| <=':>20} {'friction':>9} {'Gamma_min [N]':>14}  worst point           "
          f"{'Gamma=0.5':>9} {'Gamma=0.7':>9}")
    for fmax in args.f_in_max_n:
        for law in ("smooth", "sign"):
            r = minimum_switching_gain(fmax, plant=plant, law=law)
            ok = {k: r["gamma_min_n"] < g for k, g in gammas.items()}
            r["paper_gamma_ok"] = ok
            report["envelopes"].append(r)
            print(f"{fmax:20.4g} {law:>9} {r['gamma_min_n']:14.4f}  v={r['at_velocity_m_per_s']:+.4f} m/s "
                  f"F_in={r['at_f_in_n']:+.3f} N  {'holds' if ok['Appendix A (0.5 N)'] else 'violated':>9} "
                  f"{'holds' if ok['Table 2 (0.7 N)'] else 'violated':>9}")
    print("\nAlong the ideal square-pulse trajectories (smooth law), what each compensator must exceed:")
    print(f"{'F_in [N]':>9} {'plain relay: max|gamma_eq| [N]':>31} {'eqest: max dgamma_eq/2Ts steady [N]':>37} "
          f"{'at reversal [N]':>16}")
    for a in (0.1, 0.01, 0.005, 0.001):
        d = pulse_envelope_demand(a, plant=plant)
        report["pulses"].append(d)
        print(f"{a:9.3f} {d['max_abs_gamma_eq_n']:31.4f} {d['max_delta_gamma_eq_n_steady']:37.2e} "
              f"{d['max_delta_gamma_eq_n_reversal']:16.4f}")
    g = PAPER_COMPENSATOR.switching_gain_n
    gmin = report["envelopes"][0]["gamma_min_n"]
    steady_max = max(d["max_delta_gamma_eq_n_steady"] for d in report["pulses"])
    rev_max = max(d["max_delta_gamma_eq_n_reversal"] for d in report["pulses"])
    verdict_plain = "violate" if g < gmin else "satisfy"
    print(f"\nReading: a plain relay needs Gamma > {gmin:.2f} N (smooth law, |F_in| <= {args.f_in_max_n[0]:g} N), so "
          f"Gamma = {g} N would {verdict_plain} Eq. 36. For eqest, Gamma = {g} N is {g / steady_max:.0f}x the largest "
          f"steady change of gamma_eq over 2 Ts ({steady_max:.2e} N) and "
          f"{'above' if g > rev_max else 'below'} the largest change at a reversal ({rev_max:.2f} N): "
          f"{'sliding is lost only in the reaching phase after reversals' if g < rev_max else 'sliding holds throughout'}.")
    if args.json:
        from haptic.cliutil import record_params, run_config_record, write_json

        cfg = run_config_record("analyze", record_params(args))
        cfg["resolved"] = {"plant": asdict(plant), "reference": asdict(REFERENCE_TRANSLATION),
                           "paper_compensator": asdict(PAPER_COMPENSATOR), "control_period_s": CONTROL_PERIOD_S}
        write_json(args.json, {"config": cfg, **report})
    return 0


def register(sub) -> None:
    from haptic.cliutil import (
        ArgumentDefaultsRawFormatter,
        add_config_option,
        add_json_option,
        help_text,
        positive_float,
    )

    p = sub.add_parser("analyze", help="Filippov analysis: smallest Gamma satisfying Eq. 36",
                       description=help_text(__doc__), formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--f-in-max-n", type=positive_float, nargs="+", default=[0.1, 0.01], metavar="N",
                   help="operating envelopes |F_in| <= N (velocity up to 2.5 m/s per N)")
    p.add_argument("--design", action="store_true",
                   help="the design's margins on a rig instead: delay margin, gain margin and the grip it is stable "
                        "for, from the linearised loop with the rig's latency and lags (haptic/margins.py)")
    p.add_argument("--verify", action="store_true",
                   help="with --design: check the predicted onset and the encoder steps by simulation (~1 min)")
    from haptic.rig import add_rig_arguments

    add_rig_arguments(p, design_rig="--rig", design_grip_max=1.0)
    add_json_option(p, "the envelopes (Gamma_min per envelope and friction law) and the pulse demands")
    add_config_option(p, "analyze")
    p.set_defaults(func=_cmd)
