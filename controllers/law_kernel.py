"""The force law of one axis, written once: PD on the force error, the model-following sliding-mode
compensator (velocity filter stages or velocity observer, reference model, sliding variable, the
seven variants, feed-forward, sliding flag) and the mode's motor command, as one step over arrays
with explicit state.

Why one definition: the single tick (``haptic.force_law.ForceLaw``) and the batch
(``haptic.batch.BatchLoop``) used to run three hand-kept copies of these maths (floats, numpy,
numba); a change to one that missed another showed only as a sweep that no longer equalled the
single run. Now both run :func:`law_step`, compiled by ``haptic.kernels`` (numba, no fastmath),
and this module stays plain Python + math + numpy (``controllers/`` is numpy only, see
``tests/test_layering.py``): interpreted, :func:`law_step` is the reference the compiled form is
tested against bit for bit.

Layout (one row per axis, all float64):

* ``coef`` (n, ``N_COEF``): the constants of ``COEF_FIELDS``, built by :func:`coefficients`;
  integers and flags are stored as floats (``code``, ``stages``, ``on``; 1.0/0.0).
* ``state`` (n, ``N_STATE``): ``STATE_FIELDS``, what one sample hands the next; :func:`rest_state`
  is the reset, :func:`align` the bumpless re-entry, the ``S_*`` constants name each field so a
  caller can read or set it (``state[i, S_GAP] = periods`` is ``elapsed``).
* ``inp`` (``N_IN``, n): rows ``f_o``, ``f_rm``, ``f_ext``, ``x`` (``IN_FIELDS``).
* ``out`` (``N_OUT``, n): rows of ``OUT_FIELDS``; field-major so that a row is one axis' list.

The step keeps the historical float code's order of floating-point operations (``ForceLaw.step``
and ``AxisModelFollowing.step`` before the law became this kernel): ``(a*b)*c`` where it wrote ``a*b*c``,
``math.tanh`` (``np.tanh`` differs by an ulp now and then, and the sliding loop amplifies an ulp
to 1e-7 of ``s`` over a Table 1 run), the first-sample rules (PD filters and position history
start at the first sample's values). ``tests/test_spine.py``'s golden pins hold unchanged.

Adding a variant: a name in ``controllers.sliding_mode.COMPENSATOR_VARIANTS`` (its code is its
index), its constants in ``COEF_FIELDS`` / :func:`coefficients`, its states in ``STATE_FIELDS``
(reset in :func:`rest_state`, emptied in :func:`align`), one ``elif code == ...`` branch in
:func:`law_step` in the numba subset (scalars, float64 arrays, ``math.*``; no Python objects, no
exceptions), and a case in ``tests/test_law_kernel.py``'s compiled-equals-interpreted test.
"""

from __future__ import annotations

import math

import numpy as np

from controllers import net_kernel as _nk
from controllers.filters import zoh_first_order
from controllers.net_kernel import net_step
from controllers.reference_model import reference_model_coefficients
from controllers.sliding_mode import COMPENSATOR_VARIANTS, SLIDING_WINDOW_STEPS, _adaptive_max, _feedforward_terms, _gains
from controllers.velocity import velocity_filter_coefficients

__all__ = [
    "COEF_FIELDS", "STATE_FIELDS", "IN_FIELDS", "OUT_FIELDS", "N_COEF", "N_STATE", "N_IN", "N_OUT",
    "MAX_STAGES", "MAX_HISTORY", "MAX_GAP_PERIODS", "coefficients", "rest_state", "align", "elapsed", "law_step",
    "law_step_one", "law_net_step",
]

#: Most velocity filter stages (``CompensatorParams.velocity_filter_stages`` is 1..5).
MAX_STAGES: int = 5
#: Length of the observer's command history: delay up to 16 periods, plus the ZOH's one and the
#: interpolation's neighbour (``CompensatorParams.velocity_observer_delay_samples`` <= 16).
MAX_HISTORY: int = 18

#: One axis' constants (``coef`` row).
COEF_FIELDS: tuple[str, ...] = (
    "dt",  # control period [s]
    # PD on the force error (ForceLaw)
    "kp", "kd", "db", "da", "pa", "kp_only", "p_filter", "none_out",
    # switching law
    "code", "gamma", "phi", "b", "a", "lam", "alpha", "kappa", "gmin", "gmax", "window",
    # reference model and velocity filter
    "rb", "ra", "va", "vb_now", "vb", "stages",
    # feed-forward and disturbance observer (dob)
    "ff", "dob", "dm", "dnu", "fc", "fs", "ivs2", "iw", "off", "m", "nu", "qa",
    # velocity observer
    "obs", "ol1", "ol2", "on", "oa",
)
#: One axis' state (``state`` row); ``vy*``/``vu*`` the filter stages' output/input histories,
#: ``oh*`` the observer's command history (newest first).
STATE_FIELDS: tuple[str, ...] = (
    ("started", "gap", "x_prev", "fin_prev", "v_ref", "v_meas", "y", "w", "fsm", "gam", "d", "v_prev", "f_sys",
     "last_sign", "since", "ox", "ov", "ef", "ef_prev", "e_prev", "pf")
    + tuple(f"vy{k}" for k in range(MAX_STAGES)) + tuple(f"vu{k}" for k in range(MAX_STAGES))
    + tuple(f"oh{k}" for k in range(MAX_HISTORY))
)
#: Rows of the input array: grip force F_o, scaled slave force F_rm, input force F_ext, position x.
IN_FIELDS: tuple[str, ...] = ("f_o", "f_rm", "f_ext", "x")
#: Rows of the output array: motor command, F_e, reference-model input, F_comp, mechanism input,
#: reference velocity, sliding variable, sliding flag (1.0/0.0), velocity estimate, the PD's
#: output as used (``u``) and plain (``u_pd``: without the proportional low-pass, the safety net's
#: fallback), and the axis' flags (the sliding flag, plus the net's level flags from :func:`law_net_step`).
OUT_FIELDS: tuple[str, ...] = ("f_mot", "f_e", "f_in", "f_comp", "f_sys", "v_hat", "s", "sliding", "v_meas", "u",
                               "u_pd", "flags")

N_COEF, N_STATE, N_IN, N_OUT = len(COEF_FIELDS), len(STATE_FIELDS), len(IN_FIELDS), len(OUT_FIELDS)
_C = COEF_FIELDS.index
_S = STATE_FIELDS.index
_O = OUT_FIELDS.index

# Index constants (module-level ints: numba folds them into the compiled step).
C_DT, C_KP, C_KD, C_DB, C_DA, C_PA, C_KP_ONLY, C_P_FILTER, C_NONE = (
    _C("dt"), _C("kp"), _C("kd"), _C("db"), _C("da"), _C("pa"), _C("kp_only"), _C("p_filter"), _C("none_out"))
C_CODE, C_GAMMA, C_PHI, C_B, C_A, C_LAM, C_ALPHA, C_KAPPA, C_GMIN, C_GMAX, C_WINDOW = (
    _C("code"), _C("gamma"), _C("phi"), _C("b"), _C("a"), _C("lam"), _C("alpha"), _C("kappa"), _C("gmin"),
    _C("gmax"), _C("window"))
C_RB, C_RA, C_VA, C_VB_NOW, C_VB, C_STAGES = _C("rb"), _C("ra"), _C("va"), _C("vb_now"), _C("vb"), _C("stages")
C_FF, C_DOB, C_DM, C_DNU, C_FC, C_FS, C_IVS2, C_IW, C_OFF, C_M, C_NU, C_QA = (
    _C("ff"), _C("dob"), _C("dm"), _C("dnu"), _C("fc"), _C("fs"), _C("ivs2"), _C("iw"), _C("off"), _C("m"),
    _C("nu"), _C("qa"))
C_OBS, C_OL1, C_OL2, C_ON, C_OA = _C("obs"), _C("ol1"), _C("ol2"), _C("on"), _C("oa")

S_STARTED, S_GAP, S_X_PREV, S_FIN_PREV, S_V_REF, S_V_MEAS = (
    _S("started"), _S("gap"), _S("x_prev"), _S("fin_prev"), _S("v_ref"), _S("v_meas"))
S_Y, S_W, S_FSM, S_GAM, S_D, S_V_PREV, S_F_SYS, S_LAST_SIGN, S_SINCE = (
    _S("y"), _S("w"), _S("fsm"), _S("gam"), _S("d"), _S("v_prev"), _S("f_sys"), _S("last_sign"), _S("since"))
S_OX, S_OV, S_EF, S_EF_PREV, S_E_PREV, S_PF = _S("ox"), _S("ov"), _S("ef"), _S("ef_prev"), _S("e_prev"), _S("pf")
S_VY, S_VU, S_OH = _S("vy0"), _S("vu0"), _S("oh0")  # first of MAX_STAGES / MAX_STAGES / MAX_HISTORY

I_F_O, I_F_RM, I_F_EXT, I_X = 0, 1, 2, 3
O_F_MOT, O_F_E, O_F_IN, O_F_COMP, O_F_SYS, O_V_HAT, O_S, O_SLIDING, O_V_MEAS, O_U, O_U_PD, O_FLAGS = (
    _O("f_mot"), _O("f_e"), _O("f_in"), _O("f_comp"), _O("f_sys"), _O("v_hat"), _O("s"), _O("sliding"),
    _O("v_meas"), _O("u"), _O("u_pd"), _O("flags"))

#: Force-law modes, as ``haptic.signals.MODES`` numbers them (the step's ``mode`` argument).
MODE_NONE, MODE_PD, MODE_PD_SM = 0, 1, 2


def coefficients(pd, comp, ref, dt_s: float, mode: int, *, none_output: float = 0.0,
                 kp_only: bool | None = None, p_filter: bool | None = None) -> np.ndarray:
    """One axis' ``coef`` row (``COEF_FIELDS``) for ``PDParams`` ``pd``, ``CompensatorParams``
    ``comp`` and ``ReferenceModelParams`` ``ref`` in force-law ``mode`` (``MODE_*``).

    Outside ``pd_sm`` the compensator runs as a zero-gain relay (for ``v_hat`` and ``s`` only) and
    the PD's proportional low-pass is off, as ``ForceLaw`` has always done. ``kp_only`` and
    ``p_filter`` pick the PD's branch; ``ForceLaw`` decides them over its six axes together (a
    kd of zero on one axis alone still runs the general branch there), default: this axis alone.
    """
    if mode != MODE_PD_SM:
        comp = comp.replace(variant="relay", switching_gain_n=0.0)
    c = np.zeros(N_COEF)
    c[C_DT] = dt_s
    c[C_KP], c[C_KD] = pd.kp, pd.kd_s
    c[C_DB], c[C_DA] = zoh_first_order(pd.derivative_tau_s, dt_s)
    pa = (math.exp(-dt_s / pd.proportional_filter_tau_s)
          if pd.proportional_filter_tau_s > 0 and mode == MODE_PD_SM else 0.0)
    c[C_PA] = pa
    pf = pa > 0.0 if p_filter is None else bool(p_filter)
    c[C_P_FILTER] = 1.0 if pf else 0.0
    only = (pd.kd_s == 0.0 and not pf) if kp_only is None else bool(kp_only)
    c[C_KP_ONLY] = 1.0 if only else 0.0
    c[C_NONE] = none_output
    c[C_CODE] = COMPENSATOR_VARIANTS.index(comp.variant)
    c[C_GAMMA], c[C_PHI] = comp.switching_gain_n, comp.boundary_layer_m_per_s
    c[C_B], c[C_A], c[C_LAM], c[C_ALPHA] = _gains(comp, dt_s)
    c[C_KAPPA], c[C_GMIN], c[C_GMAX] = comp.adaptation_rate_n_per_m, comp.adaptive_gain_min_n, _adaptive_max(comp)
    c[C_WINDOW] = SLIDING_WINDOW_STEPS
    c[C_RB], c[C_RA] = reference_model_coefficients(ref, dt_s)
    c[C_VA], c[C_VB_NOW], c[C_VB] = velocity_filter_coefficients(comp.velocity_filter_tau_s, dt_s,
                                                                 comp.velocity_filter_form)
    c[C_STAGES] = comp.velocity_filter_stages
    dob = comp.variant == "dob"
    c[C_DOB] = 1.0 if dob else 0.0
    c[C_FF] = 1.0 if (dob or comp.has_feedforward) else 0.0
    c[C_DM:C_OFF + 1] = _feedforward_terms(comp, ref)
    c[C_M], c[C_NU] = comp.model_mass_kg, comp.model_damping_n_s_per_m
    c[C_QA] = math.exp(-dt_s / comp.dob_tau_s)
    obs = comp.velocity_observer_rad_s > 0.0
    c[C_OBS] = 1.0 if obs else 0.0
    p = math.exp(-comp.velocity_observer_rad_s * dt_s) if obs else 0.0
    # error dynamics (I - L C) A of the predictor-corrector, A = [[1, Ts], [0, 1]], C = [1, 0]:
    # trace 2 - l1 - l2 Ts, determinant 1 - l1 -> a double pole at p
    c[C_OL1] = 1.0 - p * p
    c[C_OL2] = (1.0 - p) * (1.0 - p) / dt_s
    d = comp.velocity_observer_delay_samples
    c[C_ON] = int(d)
    c[C_OA] = d - int(d)
    return c


def rest_state(coef: np.ndarray) -> np.ndarray:
    """The state at rest for ``coef`` (one row (N_COEF,) or (n, N_COEF)): every filter, integrator
    and history zero, the adapted gain at Gamma, no sign change seen (``since`` = the window), one
    period to the next sample, not started (the first sample seeds the PD filters and positions)."""
    coef = np.asarray(coef, dtype=np.float64)
    st = np.zeros(coef.shape[:-1] + (N_STATE,))
    st[..., S_GAM] = coef[..., C_GAMMA]
    st[..., S_SINCE] = coef[..., C_WINDOW]
    st[..., S_GAP] = 1.0
    return st


#: The longest gap :func:`elapsed` passes to the step [periods] (1.6 s at 2.5 kHz): the step predicts
#: over a gap period by period, so a forged or broken device clock must not make one tick a loop of
#: millions; a longer gap is taken as this long (every link timeout has fired long before).
MAX_GAP_PERIODS: int = 4096


def elapsed(state: np.ndarray, periods: int) -> None:
    """The next sample of the axis whose ``state`` row this is comes ``periods`` sampling periods after
    the last one (``ForceLaw.elapsed``, ``KernelLaw.elapsed``): the next step differentiates, predicts
    and moves its reference model over that time. Raises ``ValueError`` unless ``periods`` is an int
    >= 1; more than :data:`MAX_GAP_PERIODS` counts as that many."""
    if not (isinstance(periods, int) and not isinstance(periods, bool) and periods >= 1):
        raise ValueError(f"periods must be an int >= 1, got {periods!r}")
    state[S_GAP] = float(min(periods, MAX_GAP_PERIODS))


def align(coef: np.ndarray, state: np.ndarray) -> None:
    """Restart one axis' law from its present motion (bumpless re-entry after the safety net held
    PD): the reference model at the measured velocity, integrators and disturbance estimate empty,
    Gamma back to its start, no sign change seen; the position history, velocity filter and
    observer keep running. ``coef`` and ``state`` are one axis' rows (written in place)."""
    state[S_V_REF] = state[S_V_MEAS]
    state[S_Y] = 0.0
    state[S_W] = 0.0
    state[S_FSM] = 0.0
    state[S_D] = 0.0
    state[S_GAM] = coef[C_GAMMA]
    state[S_LAST_SIGN] = 0.0
    state[S_SINCE] = coef[C_WINDOW]


def law_step(coef, state, axes, inp, mode, out):
    """One control period for each axis listed in ``axes`` (int64 indices into the rows).

    Args:
        coef: (n, N_COEF) constants (:func:`coefficients`).
        state: (n, N_STATE) state, advanced in place.
        axes: (m,) int64, the rows to step.
        inp: (N_IN, n): F_o, F_rm, F_ext, x of each row.
        mode: ``MODE_NONE``, ``MODE_PD`` or ``MODE_PD_SM`` (the same for every row).
        out: (N_OUT, n), written for the listed rows.

    Written in the numba-compatible subset; ``haptic.kernels`` compiles it unchanged.
    """
    for j in range(axes.shape[0]):
        i = axes[j]
        cf = coef[i]
        st = state[i]
        fo = inp[I_F_O, i]
        frm = inp[I_F_RM, i]
        fext = inp[I_F_EXT, i]
        pos = inp[I_X, i]
        first = st[S_STARTED] == 0.0
        st[S_STARTED] = 1.0
        dt_s = cf[C_DT]

        # ---- PD on the force error (ForceLaw.step's order)
        e = fo - frm
        kp = cf[C_KP]
        if cf[C_KP_ONLY] != 0.0:
            u = kp * e
            u_pd = u
        else:
            if first:
                st[S_EF] = e
                st[S_E_PREV] = e
                st[S_PF] = e
            efp = st[S_EF]
            st[S_EF_PREV] = efp
            ef = efp * cf[C_DA] + cf[C_DB] * st[S_E_PREV]
            st[S_EF] = ef
            st[S_E_PREV] = e
            if cf[C_P_FILTER] != 0.0:
                pa = cf[C_PA]
                pf = st[S_PF] * pa + (1.0 - pa) * e
                st[S_PF] = pf
                u = kp * pf + cf[C_KD] * (ef - efp) / dt_s
                u_pd = kp * e + cf[C_KD] * (ef - efp) / dt_s  # the net's fallback: no low-pass
            else:
                u = kp * e + cf[C_KD] * (ef - efp) / dt_s
                u_pd = u
        fin = u + e + fext

        # ---- compensator (the former AxisModelFollowing.step's order)
        if first:
            st[S_X_PREV] = pos
            st[S_OX] = pos
        gap = st[S_GAP]  # periods since the last sample (elapsed; 1.0 but after a skip)
        m_obs = cf[C_M]
        nu = cf[C_NU]
        fc = cf[C_FC]
        fs = cf[C_FS]
        ivs2 = cf[C_IVS2]
        iw = cf[C_IW]
        off = cf[C_OFF]
        if cf[C_OBS] != 0.0:
            # velocity observer: predict x and v over the last period from the force the motors
            # applied over it (``on`` periods back, ``oa`` interpolating), correct with the position
            n_d = int(cf[C_ON])
            a_d = cf[C_OA]
            if a_d == 0.0:
                f = st[S_OH + n_d]
            else:
                f = (1.0 - a_d) * st[S_OH + n_d] + a_d * st[S_OH + n_d + 1]
            v0 = st[S_OV]
            f0 = f
            f = f - nu * v0 - (fc + fs / (1.0 + v0 * v0 * ivs2)) * math.tanh(v0 * iw) + off
            xp = st[S_OX] + dt_s * v0 + 0.5 * dt_s * dt_s / m_obs * f
            vp = v0 + dt_s / m_obs * f
            for _ in range(int(st[S_GAP]) - 1):  # periods without a sample (elapsed): predict on
                f = f0 - nu * vp - (fc + fs / (1.0 + vp * vp * ivs2)) * math.tanh(vp * iw) + off
                xp += dt_s * vp + 0.5 * dt_s * dt_s / m_obs * f
                vp += dt_s / m_obs * f
            st[S_GAP] = 1.0
            r = pos - xp
            st[S_OX] = xp + cf[C_OL1] * r
            ov = vp + cf[C_OL2] * r
            st[S_OV] = ov
            st[S_X_PREV] = pos
            v = ov
        else:
            dt = dt_s
            if st[S_GAP] != 1.0:  # the sample comes several periods after the last (elapsed)
                dt *= st[S_GAP]
                st[S_GAP] = 1.0
            uv = (pos - st[S_X_PREV]) / dt
            st[S_X_PREV] = pos
            va = cf[C_VA]
            vb = cf[C_VB]
            vb_now = cf[C_VB_NOW]
            for k in range(int(cf[C_STAGES])):
                y = va * st[S_VY + k] + vb * st[S_VU + k]
                if vb_now != 0.0:
                    y += vb_now * uv
                st[S_VY + k] = y
                st[S_VU + k] = uv
                uv = y
            v = uv

        ra = cf[C_RA]
        rb = cf[C_RB]
        vr = ra * st[S_V_REF] + rb * st[S_FIN_PREV]
        for _ in range(int(gap) - 1):  # periods without a sample: the model moves on with its held input
            vr = ra * vr + rb * st[S_FIN_PREV]
        st[S_FIN_PREV] = fin
        s = v - vr
        sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        code = int(cf[C_CODE])
        gamma = cf[C_GAMMA]
        phi = cf[C_PHI]
        if code == 3:  # boundary, the default design's law: tested first
            yk = cf[C_A] * st[S_Y] + cf[C_B] * st[S_FSM]
            st[S_Y] = yk
            r = s / phi
            f = yk - gamma * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        elif code == 0:  # relay
            f = -gamma * sg
        elif code == 1:  # plain: low-pass of the relay
            yk = cf[C_A] * st[S_Y] - cf[C_B] * gamma * st[S_LAST_SIGN]
            st[S_Y] = yk
            f = yk
        elif code == 2:  # eqest
            yk = cf[C_A] * st[S_Y] + cf[C_B] * st[S_FSM]
            st[S_Y] = yk
            f = yk - gamma * sg
        elif code == 4:  # super-twisting
            w = st[S_W] - cf[C_ALPHA] * dt_s * sg
            st[S_W] = w
            f = w - cf[C_LAM] * math.sqrt(abs(s)) * sg
        elif code == 5:  # adaptive-gain eqest
            mag = abs(s)
            g = st[S_GAM] + dt_s * cf[C_KAPPA] * mag * (1.0 if mag > phi else (-1.0 if mag < phi else 0.0))
            gmin = cf[C_GMIN]
            gmax = cf[C_GMAX]
            g = gmin if g < gmin else (gmax if g > gmax else g)
            st[S_GAM] = g
            yk = cf[C_A] * st[S_Y] + cf[C_B] * st[S_FSM]
            st[S_Y] = yk
            f = yk - g * sg
        else:  # dob: the proportional (boundary-layer) part; the observer is added below
            r = s / phi
            f = -gamma * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        # the eqest-type integrators above low-pass the sliding-mode part only (not the feed-forward)
        st[S_FSM] = f
        if cf[C_FF] != 0.0:
            vn = ra * vr + rb * fin
            vm = 0.5 * (vr + vn)
            f += cf[C_DM] * (vn - vr) / dt_s + cf[C_DNU] * vm - off
            f += (fc + fs / (1.0 + vm * vm * ivs2)) * math.tanh(vm * iw)
            if cf[C_DOB] != 0.0:
                model = m_obs * (v - st[S_V_PREV]) / dt_s + nu * v - off
                model += (fc + fs / (1.0 + v * v * ivs2)) * math.tanh(v * iw)
                qa = cf[C_QA]
                d = qa * st[S_D] + (1.0 - qa) * (st[S_F_SYS] - model)
                st[S_D] = d
                st[S_V_PREV] = v
                f += d
        if sg != 0.0 and sg != st[S_LAST_SIGN]:
            since = 0.0
        else:
            since = st[S_SINCE] + 1.0
        st[S_SINCE] = since
        sliding = since < cf[C_WINDOW] or ((code == 3 or code == 6) and abs(s) <= phi)
        st[S_LAST_SIGN] = sg
        st[S_V_MEAS] = v
        st[S_V_REF] = vr
        f_sys = fin + f
        st[S_F_SYS] = f_sys
        if cf[C_OBS] != 0.0:  # the command history, newest first
            for k in range(int(cf[C_ON]) + 1, 0, -1):
                st[S_OH + k] = st[S_OH + k - 1]
            st[S_OH] = f_sys

        # ---- the mode's motor command (ForceLaw.step)
        if mode == 2:
            out[O_F_MOT, i] = f_sys - fo
            out[O_F_SYS, i] = f_sys
            out[O_F_COMP, i] = f
            out[O_SLIDING, i] = 1.0 if sliding else 0.0
        elif mode == 1:
            fm = u - frm + fext
            out[O_F_MOT, i] = fm
            out[O_F_SYS, i] = fo + fm
            out[O_F_COMP, i] = 0.0
            out[O_SLIDING, i] = 0.0
        else:
            nz = cf[C_NONE]
            out[O_F_MOT, i] = nz
            out[O_F_SYS, i] = fo + nz
            out[O_F_COMP, i] = 0.0
            out[O_SLIDING, i] = 0.0
        out[O_F_E, i] = e
        out[O_F_IN, i] = fin
        out[O_V_HAT, i] = vr
        out[O_S, i] = s
        out[O_V_MEAS, i] = v
        out[O_U, i] = u
        out[O_U_PD, i] = u_pd
        out[O_FLAGS, i] = out[O_SLIDING, i]


def law_step_one(coef, state, axes, inp, mode, out, i, f_o, f_rm, f_ext, x):
    """:func:`law_step` for the one row ``i`` listed in ``axes``, with its four inputs as floats and
    its outputs returned as a tuple in ``OUT_FIELDS`` order.

    Only marshalling: the single-axis tick (the pulse runs) saves the four array writes and the
    read-back a Python caller would pay around the step (0.5 us of its ~1.3 us, timeit).
    ``haptic.kernels`` compiles it with ``law_step`` bound to the compiled step (the same code over
    other globals, so numba's cache of it lives beside this file and goes stale with it).
    """
    inp[I_F_O, i] = f_o
    inp[I_F_RM, i] = f_rm
    inp[I_F_EXT, i] = f_ext
    inp[I_X, i] = x
    law_step(coef, state, axes, inp, mode, out)
    return (out[O_F_MOT, i], out[O_F_E, i], out[O_F_IN, i], out[O_F_COMP, i], out[O_F_SYS, i], out[O_V_HAT, i],
            out[O_S, i], out[O_SLIDING, i], out[O_V_MEAS, i], out[O_U, i], out[O_U_PD, i], out[O_FLAGS, i])


def law_net_step(coef, state, axes, inp, mode, out, ncoef, nstate):
    """:func:`law_step`, then the runtime safety net of each listed axis
    (``controllers.net_kernel.net_step``, one ``ncoef`` / ``nstate`` row per axis, as ``coef`` /
    ``state``): the net chooses between the compensator's command (``f_mot``), the PD's (``u_pd``
    with the slave force and the input force, as mode ``pd`` commands it) and motors off (the
    mode-none output), blending over its ramp. Where it changes the command, ``f_mot`` and ``f_sys``
    are what the motors get and a velocity observer predicts from that; when it hands an axis back to
    the compensator, the axis is re-aligned (:func:`align`); ``flags`` adds the net's level flags.

    ``haptic.force_law.ForceLaw`` runs this (compiled) for a law with a net; ``haptic.kernels``
    compiles it with ``law_step``, ``net_step`` and ``align`` bound to their compiled forms.
    """
    law_step(coef, state, axes, inp, mode, out)
    for j in range(axes.shape[0]):
        i = axes[j]
        nc = ncoef[i]
        ns = nstate[i]
        fmot = out[O_F_MOT, i]
        fo = inp[I_F_O, i]
        f_pd = out[O_U_PD, i] - inp[I_F_RM, i] + inp[I_F_EXT, i]
        fm = net_step(nc, ns, out[O_F_E, i], out[O_V_MEAS, i], fmot, f_pd, coef[i, C_NONE])
        if ns[_nk.NS_REALIGN] != 0.0:
            align(coef[i], state[i])
        if fm != fmot:  # the net is blending or holds a lower level
            out[O_F_MOT, i] = fm
            out[O_F_SYS, i] = fo + fm
            if coef[i, C_OBS] != 0.0:  # a velocity observer predicts from what the motors get
                state[i, S_OH] = fo + fm
        t = ns[_nk.NS_LEVEL]
        out[O_FLAGS, i] = out[O_SLIDING, i] + (nc[_nk.NC_FLAG_OFF] if t == 2.0 else
                                               (nc[_nk.NC_FLAG_PD] if t == 1.0 else 0.0))
