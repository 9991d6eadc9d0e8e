"""The runtime safety net of one axis, written once: the passivity observer, the saturation and
oscillation detectors and the level logic of ``controllers.passivity`` as one step over a
coefficient row and a state row.

Why a kernel: the net ran as a Python class per axis (``AxisNet.step``, six calls a tick: ~4 us of
the bilateral tick's ~23 us over its physics, ``haptic bench``), and a batch could not run it.
Now ``controllers.law_kernel.law_net_step`` runs the law and this step in one compiled call
(``haptic.kernels``), and ``controllers.passivity.AxisNet`` runs the same :func:`net_step`
interpreted on its own rows (the reference the compiled form is tested against bit for bit,
``tests/test_net_kernel.py``). The maths and its reasons are in ``controllers.passivity``'s
docstrings; this module keeps the historical float code's order of operations.

Layout (float64; integers, flags and levels are stored as floats, exact below 2**53):

* ``ncoef`` row (``N_NET_COEF``): ``NET_COEF_FIELDS``, built by :func:`net_coefficients`;
* ``nstate`` row (``N_NET_STATE``): ``NET_STATE_FIELDS``; :func:`net_rest_state` is the reset.
  ``level`` (the level the net is at or moving to: 0 pd_sm, 1 pd, 2 off) is also the level whose
  mass and tolerance the observer uses; ``mix`` the blend position in [0, 2]; ``last_trip`` the
  cause code of the last trip (``TRIP_CODES``); ``realign`` is 1.0 for the one tick where the level
  returns to 0 (the caller re-aligns the compensator: ``law_net_step`` does).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NET_COEF_FIELDS", "NET_STATE_FIELDS", "N_NET_COEF", "N_NET_STATE", "TRIP_CODES", "net_coefficients",
           "net_rest_state", "net_step"]

#: One axis' constants of the net.
NET_COEF_FIELDS: tuple[str, ...] = (
    "dt", "lim", "m0", "m1", "m2", "et0", "et1", "et2", "hp_a", "rms_a", "osc_sq", "felt_a", "felt_lim",
    "felt_alt", "sat_n", "sat_pd_n", "ramp_d", "clear_n", "settle_total", "v_rest", "rest_n", "f_rest", "floor",
    "max_backoff", "flag_pd", "flag_off",
)
#: One axis' state of the net.
NET_STATE_FIELDS: tuple[str, ...] = (
    "e", "level", "mix", "sat_count", "hp_y", "hp_u", "hp2_y", "hp2_u", "osc", "fe_y", "fe_u", "felt", "felt_sign",
    "quiet", "trips", "last_trip", "transitions", "realign", "settle", "at_rest",
)
N_NET_COEF, N_NET_STATE = len(NET_COEF_FIELDS), len(NET_STATE_FIELDS)
#: Trip causes by code (``last_trip``; 0: none yet).
TRIP_CODES: tuple[str, ...] = ("", "energy", "saturation", "oscillation")

_C = NET_COEF_FIELDS.index
_S = NET_STATE_FIELDS.index
NC_DT, NC_LIM, NC_M0, NC_ET0 = _C("dt"), _C("lim"), _C("m0"), _C("et0")
NC_HP_A, NC_RMS_A, NC_OSC_SQ, NC_FELT_A, NC_FELT_LIM, NC_FELT_ALT = (
    _C("hp_a"), _C("rms_a"), _C("osc_sq"), _C("felt_a"), _C("felt_lim"), _C("felt_alt"))
NC_SAT_N, NC_SAT_PD_N, NC_RAMP_D, NC_CLEAR_N, NC_SETTLE_TOTAL = (
    _C("sat_n"), _C("sat_pd_n"), _C("ramp_d"), _C("clear_n"), _C("settle_total"))
NC_V_REST, NC_REST_N, NC_F_REST, NC_FLOOR, NC_MAX_BACKOFF, NC_FLAG_PD, NC_FLAG_OFF = (
    _C("v_rest"), _C("rest_n"), _C("f_rest"), _C("floor"), _C("max_backoff"), _C("flag_pd"), _C("flag_off"))
NS_E, NS_LEVEL, NS_MIX, NS_SAT, NS_HP_Y, NS_HP_U, NS_HP2_Y, NS_HP2_U, NS_OSC = (
    _S("e"), _S("level"), _S("mix"), _S("sat_count"), _S("hp_y"), _S("hp_u"), _S("hp2_y"), _S("hp2_u"), _S("osc"))
NS_FE_Y, NS_FE_U, NS_FELT, NS_FELT_SIGN, NS_QUIET, NS_TRIPS, NS_LAST_TRIP, NS_TRANSITIONS, NS_REALIGN = (
    _S("fe_y"), _S("fe_u"), _S("felt"), _S("felt_sign"), _S("quiet"), _S("trips"), _S("last_trip"),
    _S("transitions"), _S("realign"))
NS_SETTLE, NS_AT_REST = _S("settle"), _S("at_rest")


def net_coefficients(params, dt_s: float, motor_limit: float, masses, *, rotation: bool = False, floor: int = 0,
                     force_gain: float = 1.0, flag_pd: float = 0.0, flag_off: float = 0.0) -> np.ndarray:
    """One axis' ``ncoef`` row for ``NetParams`` ``params`` (``controllers.passivity.AxisNet``'s
    arguments; ``flag_pd`` / ``flag_off``: what ``law_net_step`` adds to the axis' flags while the net
    holds PD above a compensator floor / the motors off)."""
    if floor not in (0, 1):
        raise ValueError(f"AxisNet floor must be 0 (pd_sm) or 1 (pd), got {floor!r}")
    p = params
    dt_s = float(dt_s)
    lim = float(motor_limit)
    m_store = [p.storage_mass_margin * float(m) for m in masses]
    e_tol = p.energy_tolerance_j * (p.rotation_energy_scale if rotation else 1.0)
    ramp_d = dt_s / p.ramp_s
    settle_n = max(1, round(p.settle_s / dt_s))
    row = {
        "dt": dt_s, "lim": lim, "m0": m_store[0], "m1": m_store[1], "m2": m_store[2],
        "et0": e_tol, "et1": e_tol * p.pd_energy_factor, "et2": e_tol * p.pd_energy_factor,
        "hp_a": math.exp(-2.0 * math.pi * p.oscillation_cutoff_hz * dt_s),
        "rms_a": math.exp(-dt_s / p.oscillation_window_s),
        "osc_sq": (p.oscillation_fraction * lim) ** 2,
        "felt_a": math.exp(-dt_s / p.felt_window_s),
        "felt_lim": p.felt_oscillation_n * (p.rotation_felt_scale if rotation else 1.0),
        "felt_alt": p.felt_alternations,
        "sat_n": max(1, round(p.saturation_s / dt_s)), "sat_pd_n": max(1, round(p.pd_saturation_s / dt_s)),
        "ramp_d": ramp_d, "clear_n": max(1, round(p.clear_s / dt_s)),
        "settle_total": settle_n + round(1.0 / ramp_d),
        "v_rest": p.rest_velocity_m_per_s * (p.rotation_rest_scale if rotation else 1.0),
        "rest_n": max(1, round(p.rest_s / dt_s)),
        "f_rest": p.rest_force_n * (p.rotation_rest_scale * 1e-3 if rotation else 1.0) / force_gain,
        "floor": floor, "max_backoff": p.max_backoff, "flag_pd": flag_pd, "flag_off": flag_off,
    }
    return np.array([float(row[f]) for f in NET_COEF_FIELDS])


def net_rest_state(ncoef: np.ndarray) -> np.ndarray:
    """The state at rest for ``ncoef`` (one row or (n, N_NET_COEF)): at the floor level, full credit
    (the floor's tolerance), detectors at rest, no trips."""
    ncoef = np.asarray(ncoef, dtype=np.float64)
    st = np.zeros(ncoef.shape[:-1] + (N_NET_STATE,))
    floor = ncoef[..., NC_FLOOR]
    st[..., NS_LEVEL] = floor
    st[..., NS_MIX] = floor
    st[..., NS_E] = np.where(floor == 0.0, ncoef[..., NC_ET0], ncoef[..., NC_ET0 + 1])
    return st


def net_step(nc, ns, f_e, v, f_sm, f_pd, f_off):
    """One period of one axis' net: port force ``f_e`` and velocity ``v``, the three laws' motor
    commands (compensator, PD, motors off) -> the command to apply. ``nc`` / ``ns`` are the axis'
    rows; ``ns`` advances in place. Numba subset (``haptic.kernels`` compiles it)."""
    level = int(ns[NS_LEVEL])
    # the observer, with the credit capped at what the current level can hand back
    m = nc[NC_M0 + level]
    e = ns[NS_E] + f_e * v * nc[NC_DT]
    cap = 0.5 * m * v * v + nc[NC_ET0 + level]
    if e > cap:
        e = cap
    mix = ns[NS_MIX]
    if mix <= 1.0:
        f = (1.0 - mix) * f_sm + mix * f_pd
    else:
        f = (2.0 - mix) * f_pd + (mix - 1.0) * f_off
    # saturation, and the oscillation of what the motors can apply (clipped at the limit)
    lim = nc[NC_LIM]
    sat = ns[NS_SAT] + 1.0 if abs(f) >= 0.98 * lim else 0.0
    fc = lim if f > lim else (-lim if f < -lim else f)
    hp_a = nc[NC_HP_A]
    y = hp_a * (ns[NS_HP_Y] + fc - ns[NS_HP_U])
    ns[NS_HP_Y] = y
    ns[NS_HP_U] = fc
    y2 = hp_a * (ns[NS_HP2_Y] + y - ns[NS_HP2_U])
    ns[NS_HP2_Y] = y2
    ns[NS_HP2_U] = y
    rms_a = nc[NC_RMS_A]
    osc = rms_a * ns[NS_OSC] + (1.0 - rms_a) * y2 * y2
    # the felt limit cycle: swings of alternating sign of the high-passed port force
    y = hp_a * (ns[NS_FE_Y] + f_e - ns[NS_FE_U])
    ns[NS_FE_Y] = y
    ns[NS_FE_U] = f_e
    felt = ns[NS_FELT] * nc[NC_FELT_A]
    flim = nc[NC_FELT_LIM]
    sign = ns[NS_FELT_SIGN]
    if y > flim and sign != 1.0:
        felt += 1.0 if sign != 0.0 else 0.0
        sign = 1.0
    elif y < -flim and sign != -1.0:
        felt += 1.0 if sign != 0.0 else 0.0
        sign = -1.0
    ns[NS_FELT_SIGN] = sign
    at_rest = ns[NS_AT_REST] + 1.0 if (abs(v) < nc[NC_V_REST] and abs(f_e) < nc[NC_F_REST]) else 0.0
    ns[NS_AT_REST] = at_rest
    target = ns[NS_LEVEL]
    settle = ns[NS_SETTLE]
    quiet = ns[NS_QUIET]
    cause = 0
    if settle > 0.0:  # a level change is blending or has just completed: detectors at rest
        settle -= 1.0
        e = cap  # the credit restarts from what the mechanism now stores (capped as every tick)
        sat = 0.0
        osc = 0.0
        felt = 0.0
    elif e < 0.0:
        cause = 1
    elif sat >= (nc[NC_SAT_N] if target == 0.0 else nc[NC_SAT_PD_N]):
        cause = 2
    elif osc > nc[NC_OSC_SQ] or (felt >= nc[NC_FELT_ALT] and target == 0.0):
        cause = 3
    realign = 0.0
    if cause != 0 and target < 2.0:
        # one level down; a PD that stays saturated goes on to motors off (controllers.passivity)
        target += 1.0
        ns[NS_TRIPS] += 1.0
        ns[NS_TRANSITIONS] += 1.0
        ns[NS_LAST_TRIP] = float(cause)
        quiet = 0.0
        settle = nc[NC_SETTLE_TOTAL]
    elif cause != 0:  # already at motors off: the condition must build up again to count
        quiet = 0.0
        e = nc[NC_ET0 + level]
        sat = 0.0
        osc = 0.0
        felt = 0.0
    else:
        # a level is not quiet while its motors are at the limit
        quiet = quiet + 1.0 if sat == 0.0 else 0.0
        back = nc[NC_CLEAR_N] * 2.0 ** min(ns[NS_TRIPS], nc[NC_MAX_BACKOFF])
        if target > nc[NC_FLOOR] and quiet >= back and (target > 1.0 or at_rest >= nc[NC_REST_N]):
            target -= 1.0
            ns[NS_TRANSITIONS] += 1.0
            quiet = 0.0
            settle = nc[NC_SETTLE_TOTAL]
            if target == 0.0:
                realign = 1.0
    if mix < target:
        mix = min(target, mix + nc[NC_RAMP_D])
    elif mix > target:
        mix = max(target, mix - nc[NC_RAMP_D])
    ns[NS_E] = e
    ns[NS_LEVEL] = target
    ns[NS_MIX] = mix
    ns[NS_SAT] = sat
    ns[NS_OSC] = osc
    ns[NS_FELT] = felt
    ns[NS_QUIET] = quiet
    ns[NS_REALIGN] = realign
    ns[NS_SETTLE] = settle
    return f
