"""The hand-written linear model of one axis' PD + SM loop: the oracle ``tests/test_linearised.py``
checks ``controllers.linearised`` (the loop around the law's own kernel) against.

This was ``controllers.design.linearised_loop_spectral_radius`` until the check moved onto the
kernel: a second, independent writing of the same loop (its law re-derived by hand from the
paper's equations and the kernel's documented order), kept here only as the oracle."""

from __future__ import annotations

import math

from controllers._checks import check_finite, check_positive
from controllers.pd import PDParams
from controllers.sliding_mode import CompensatorParams
from controllers.velocity import velocity_filter_coefficients


def hand_written_loop_spectral_radius(
    *,
    mass_kg: float,
    damping_n_s_per_m: float,
    pd: PDParams,
    compensator: CompensatorParams,
    reference_mass_kg: float,
    reference_damping_n_s_per_m: float,
    dt_s: float,
    hand_mass_kg: float = 0.5,
    muscle_stiffness_n_per_m: float = 400.0,
    muscle_damping_n_s_per_m: float = 40.0,
    grip_stiffness_n_per_m: float = 500.0,
    grip_damping_n_s_per_m: float = 10.0,
    delay_samples: float = 0.0,
    amplifier_pole: float = 0.0,
    sensor_pole: float = 0.0,
    kv_scale: float = 1.0,
) -> tuple[float, float]:
    """Largest |eigenvalue| of the sampled loop hand - grip - PD - compensator - mechanism, and its frequency.

    The whole PD + SM loop of one axis, linearised (friction replaced by ``damping_n_s_per_m``, which
    may be negative to model the Stribeck slope; the boundary law inside its layer, i.e. the PI
    ``-(Gamma/phi)(1 + 1/(T_f s)) s``; no feed-forward). Same sample timing as the simulation: the
    mechanism integrates ``F_mot + F_grip`` exactly over the period (ZOH); the hand is advanced by
    semi-implicit Euler; the grip force the sensor reports at k is the one applied over the previous
    period; velocity by backward difference and the configured filter stages; PD with its
    derivative and proportional filters; ``F_in = F_e + PD``, ``F_mot = F_in + F_comp - F_o``.

    A rig (``haptic.rig``) adds, as in its simulation: ``delay_samples`` of extra latency on the
    motor command (fractional: linear interpolation between neighbouring commands), a first-order
    amplifier ``f = a f + (1 - a) f_cmd`` (``amplifier_pole`` a, 0: none) and a first-order F/T
    sensor on the grip force the law reads (``sensor_pole``). ``kv_scale`` multiplies the
    compensator's gain inside its layer (gain margins).

    Returns:
        ``(rho, f_hz)``: spectral radius (< 1: stable) and the frequency of that eigenvalue [Hz].
    """
    import numpy as np

    check_positive("mass_kg", mass_kg)
    check_finite("damping_n_s_per_m", damping_n_s_per_m)
    c = compensator
    ts = dt_s
    if not (math.isfinite(delay_samples) and 0.0 <= delay_samples <= 64.0):
        raise ValueError(f"delay_samples must be in [0, 64], got {delay_samples!r}")
    for name, v in (("amplifier_pole", amplifier_pole), ("sensor_pole", sensor_pole)):
        if not (0.0 <= v < 1.0):
            raise ValueError(f"{name} must be in [0, 1), got {v!r}")
    kv = kv_scale * c.switching_gain_n / c.boundary_layer_m_per_s
    stages = c.velocity_filter_stages
    n_del = int(delay_samples)
    a_del = delay_samples - n_del
    nd = n_del + 1  # past commands kept: F[k-1] ... F[k-n-1]
    va, vb_now, vb_prev = velocity_filter_coefficients(c.velocity_filter_tau_s, ts, c.velocity_filter_form)
    pole = reference_damping_n_s_per_m / reference_mass_kg
    ra = math.exp(-pole * ts)
    rb = (1.0 - ra) / reference_damping_n_s_per_m if pole > 0 else ts / reference_mass_kg
    af = math.exp(-ts / c.relay_filter_tau_s)
    ad = math.exp(-ts / pd.derivative_tau_s)
    pa = math.exp(-ts / pd.proportional_filter_tau_s) if pd.proportional_filter_tau_s > 0 else 0.0
    # Mechanism m dv/dt = u - nu v, exact ZOH over one period.
    nu_m = damping_n_s_per_m / mass_kg
    if abs(nu_m) * ts > 1e-12:
        e = math.exp(-nu_m * ts)
        a_vv, b_v = e, (1.0 - e) / damping_n_s_per_m
        a_xv, b_x = (1.0 - e) / nu_m, (ts - (1.0 - e) / nu_m) / damping_n_s_per_m
    else:
        a_vv, b_v, a_xv, b_x = 1.0, ts / mass_kg, ts, 0.5 * ts * ts / mass_kg
    kg, bg = grip_stiffness_n_per_m, grip_damping_n_s_per_m
    n = 5 + 1 + 2 * stages + 7 + nd + 2
    jd = 5 + 1 + 2 * stages + 7
    # The velocity observer (CompensatorParams.velocity_observer_rad_s): x_hat, v_hat and the past
    # F_sys it predicts from; its model is the linearised plant (mass, damping_n_s_per_m).
    obs = c.velocity_observer_rad_s > 0.0
    jo = n
    if obs:
        p_o = math.exp(-c.velocity_observer_rad_s * ts)
        ol1, ol2 = 1.0 - p_o * p_o, (1.0 - p_o) * (1.0 - p_o) / ts
        on = int(c.velocity_observer_delay_samples)
        oa = c.velocity_observer_delay_samples - on
        nh = on + 2
        n += 2 + nh

    def step(z):
        o = z.copy()
        xm, vm, xh, vh, gp = z[:5]
        i = 5
        vf, up = z[i + 1:i + 1 + stages], z[i + 1 + stages:i + 1 + 2 * stages]
        j = i + 1 + 2 * stages
        vhat, finp, y, fsmp, ef, ep, pf = z[j:j + 7]
        g = kg * (xh - xm) + bg * (vh - vm)
        hist = z[jd:jd + nd]
        fsen, famp = z[jd + nd], z[jd + nd + 1]
        fo = sensor_pole * fsen + (1.0 - sensor_pole) * gp  # what the law reads
        u = (xm - z[i]) / ts
        o[i] = xm
        for s_ in range(stages):
            yn = va * vf[s_] + vb_prev * up[s_] + vb_now * u
            o[i + 1 + s_], o[i + 1 + stages + s_] = yn, u
            u = yn
        if obs:
            ox, ov = z[jo], z[jo + 1]
            hh = z[jo + 2:jo + 2 + nh]
            fo_ = hh[on] if oa == 0.0 else (1.0 - oa) * hh[on] + oa * hh[on + 1]
            fo_ = fo_ - damping_n_s_per_m * ov
            xp = ox + ts * ov + 0.5 * ts * ts / mass_kg * fo_
            vp = ov + ts / mass_kg * fo_
            o[jo], o[jo + 1] = xp + ol1 * (xm - xp), vp + ol2 * (xm - xp)
            u = o[jo + 1]
        vh_n = ra * vhat + rb * finp
        efn = ad * ef + (1.0 - ad) * ep
        pfn = pa * pf + (1.0 - pa) * fo
        fin = fo + pd.kp * pfn + pd.kd_s * (efn - ef) / ts
        yn = af * y + (1.0 - af) * fsmp
        fsm = yn - kv * (u - vh_n)
        fmot = fin + fsm - fo
        if obs:
            o[jo + 2:jo + 2 + nh] = [fin + fsm, *hh[:-1]]
        o[j:j + 7] = [vh_n, fin, yn, fsm, efn, fo, pfn]
        arr = [fmot, *hist]
        f_del = (1.0 - a_del) * arr[n_del] + (a_del * arr[n_del + 1] if a_del > 0.0 else 0.0)
        f_app = amplifier_pole * famp + (1.0 - amplifier_pole) * f_del
        o[jd:jd + nd] = arr[:nd]
        o[jd + nd], o[jd + nd + 1] = fo, f_app
        f = f_app + g
        o[0] = xm + a_xv * vm + b_x * f
        o[1] = a_vv * vm + b_v * f
        vhn = vh + ts / hand_mass_kg * (-muscle_stiffness_n_per_m * xh - muscle_damping_n_s_per_m * vh - g)
        o[2], o[3], o[4] = xh + ts * vhn, vhn, g
        return o

    a_cl = np.column_stack([step(e_) for e_ in np.eye(n)])
    ev = np.linalg.eigvals(a_cl)
    k = int(np.argmax(np.abs(ev)))
    return float(abs(ev[k])), float(abs(np.angle(ev[k])) / (2.0 * math.pi * ts))
