"""The linearised loop of one axis around the force law's own kernel: the stability check runs the
law's one definition (``controllers.law_kernel.law_step``), not a model of it.

:func:`linearised_loop_spectral_radius` (what the design rules, ``haptic analyze --design`` and
``design_for_rig`` call; ``controllers.design`` re-exports it) is this loop's spectral radius. The sample timing is the
simulation's: the hand (a mass on muscles, semi-implicit Euler) holds the grip (a spring and
damper) on the mechanism (a mass with linear damping, integrated exactly over the period, ZOH);
the F/T sensor reports the grip force applied over the previous period (through an optional
first-order sensor pole); the law reads it and the position; its motor command goes through the
rig's extra latency (fractional: linear interpolation between commands) and an optional
first-order amplifier to the mechanism. Around rest, at the operating point the check has always
assumed:

* the compensator's boundary law inside its layer (``variant="boundary"``, ``|s| < phi``: the
  saturation is the identity there), so the kernel is linear in its continuous state;
* no feed-forward (``C_FF`` off): friction is the linear ``damping_n_s_per_m`` (negative: the
  Stribeck slope), in the plant and, where a velocity observer predicts, in its model (``C_M``,
  ``C_NU``, no Coulomb, Stribeck or offset terms);
* ``kv_scale`` multiplies Gamma (the compensator's gain inside its layer: gain margins).

How: the closed-loop state is the plant's, the hand's, the rig's, and every continuous field of
the kernel's state row (``STATE_FIELDS`` but the sample counters and sign memory, which the step
leaves at their rest values around rest; fields this configuration never touches are dropped). One step of the loop is a function of that vector
through ``law_step`` itself; the loop is linear there, so its matrix is read column by column
from central differences (``EPS``: small enough that ``|s|`` stays far inside the layer, large
enough that rounding stays ~1e-10 of a column) and its eigenvalues give the spectral radius.
``tests/test_linearised.py`` checks it against a hand-written model of the same loop
(``tests/oracle_linear_loop.py``, the check before it moved onto the kernel) over designs, filters,
observers and rigs.
"""

from __future__ import annotations

import math

import numpy as np

from controllers import law_kernel as lk
from controllers.pd import PDParams
from controllers.reference_model import ReferenceModelParams
from controllers.sliding_mode import CompensatorParams

__all__ = ["EPS", "kernel_loop_matrix", "linearised_loop_spectral_radius"]

#: Perturbation of each state for the central differences (SI units of the state it perturbs).
EPS: float = 1e-7

#: Kernel state fields that are not continuous states of the loop: held at their rest values.
_DISCRETE = ("started", "gap", "gam", "last_sign", "since")
_CONT = np.array([i for i, f in enumerate(lk.STATE_FIELDS) if f not in _DISCRETE], dtype=np.int64)


def kernel_loop_matrix(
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
    step=None,
) -> np.ndarray:
    """The closed loop's matrix (module docstring); arguments as :func:`linearised_loop_spectral_radius`
    says (``step``: ``law_step`` compiled, or None for the interpreted one).

    Raises:
        ValueError: a variant other than ``boundary`` (no linear form inside a layer), or an
            argument out of its range.
    """
    c = compensator
    if c.variant != "boundary":
        raise ValueError(f"the linearised loop needs the boundary law (linear inside its layer), got {c.variant!r}")
    if not (math.isfinite(mass_kg) and mass_kg > 0.0) or not math.isfinite(damping_n_s_per_m):
        raise ValueError(f"mass_kg must be > 0 and damping finite, got {mass_kg!r}, {damping_n_s_per_m!r}")
    if not (math.isfinite(delay_samples) and 0.0 <= delay_samples <= 64.0):
        raise ValueError(f"delay_samples must be in [0, 64], got {delay_samples!r}")
    for name, v in (("amplifier_pole", amplifier_pole), ("sensor_pole", sensor_pole)):
        if not (0.0 <= v < 1.0):
            raise ValueError(f"{name} must be in [0, 1), got {v!r}")
    law_step = lk.law_step if step is None else step
    ts = float(dt_s)
    ref = ReferenceModelParams(mass_kg=reference_mass_kg, damping_n_s_per_m=reference_damping_n_s_per_m)
    coef = lk.coefficients(pd, c, ref, ts, lk.MODE_PD_SM)[None]
    # the operating point's choices (module docstring): no feed-forward, the observer's model linear
    coef[0, lk.C_FF] = 0.0
    coef[0, lk.C_FC] = coef[0, lk.C_FS] = coef[0, lk.C_OFF] = 0.0
    coef[0, lk.C_M], coef[0, lk.C_NU] = mass_kg, damping_n_s_per_m
    coef[0, lk.C_GAMMA] *= kv_scale
    rest = lk.rest_state(coef)
    rest[0, lk.S_STARTED] = 1.0  # past the first sample (its rules seed filters from it)
    axes = np.zeros(1, dtype=np.int64)
    inp = np.zeros((lk.N_IN, 1))
    out = np.zeros((lk.N_OUT, 1))
    # plant: m dv/dt = u - nu v, exact over one period (ZOH)
    nu_m = damping_n_s_per_m / mass_kg
    if abs(nu_m) * ts > 1e-12:
        e = math.exp(-nu_m * ts)
        a_vv, b_v = e, (1.0 - e) / damping_n_s_per_m
        a_xv, b_x = (1.0 - e) / nu_m, (ts - (1.0 - e) / nu_m) / damping_n_s_per_m
    else:
        a_vv, b_v, a_xv, b_x = 1.0, ts / mass_kg, ts, 0.5 * ts * ts / mass_kg
    kg, bg = grip_stiffness_n_per_m, grip_damping_n_s_per_m
    n_del = int(delay_samples)
    a_del = delay_samples - n_del
    nd = n_del + 1  # past commands kept: F[k-1] ... F[k-n-1]
    nk = _CONT.shape[0]
    n = 5 + nk + nd + 2  # xm, vm, xh, vh, grip force of the last period; kernel; delay line; sensor, amplifier

    def loop(z: np.ndarray) -> np.ndarray:
        o = np.empty_like(z)
        xm, vm, xh, vh, gp = z[:5]
        st = rest.copy()
        st[0, _CONT] = z[5:5 + nk]
        hist = z[5 + nk:5 + nk + nd]
        fsen, famp = z[5 + nk + nd], z[5 + nk + nd + 1]
        g = kg * (xh - xm) + bg * (vh - vm)
        fo = sensor_pole * fsen + (1.0 - sensor_pole) * gp  # what the law reads
        inp[lk.I_F_O, 0], inp[lk.I_F_RM, 0], inp[lk.I_F_EXT, 0], inp[lk.I_X, 0] = fo, 0.0, 0.0, xm
        law_step(coef, st, axes, inp, lk.MODE_PD_SM, out)
        fmot = out[lk.O_F_MOT, 0]
        arr = [fmot, *hist]
        f_del = (1.0 - a_del) * arr[n_del] + (a_del * arr[n_del + 1] if a_del > 0.0 else 0.0)
        f_app = amplifier_pole * famp + (1.0 - amplifier_pole) * f_del
        f = f_app + g
        o[0] = xm + a_xv * vm + b_x * f
        o[1] = a_vv * vm + b_v * f
        vhn = vh + ts / hand_mass_kg * (-muscle_stiffness_n_per_m * xh - muscle_damping_n_s_per_m * vh - g)
        o[2], o[3], o[4] = xh + ts * vhn, vhn, g
        o[5:5 + nk] = st[0, _CONT]
        o[5 + nk:5 + nk + nd] = arr[:nd]
        o[5 + nk + nd], o[5 + nk + nd + 1] = fo, f_app
        return o

    a = np.empty((n, n))
    for j in range(n):
        d = np.zeros(n)
        d[j] = EPS
        a[:, j] = (loop(d) - loop(-d)) / (2.0 * EPS)
    # Fields this configuration's step never touches (another variant's integrators, the observer's
    # states without an observer, filter stages beyond the configured count) are copied unchanged and
    # coupled to nothing: each would be an eigenvalue 1 that is no mode of the loop. Dropped.
    off = np.abs(a - np.diag(np.diag(a)))
    keep = ~((np.abs(np.diag(a) - 1.0) < 1e-12) & (off.max(axis=0) < 1e-12) & (off.max(axis=1) < 1e-12))
    return a[np.ix_(keep, keep)]


def linearised_loop_spectral_radius(**kw) -> tuple[float, float]:
    """Largest |eigenvalue| of the sampled loop hand - grip - PD - compensator - mechanism of one
    axis, and its frequency: :func:`kernel_loop_matrix`'s eigenvalues (same keyword arguments; the
    module docstring says what the loop is and where it is linearised). What the design rules
    (``controllers.design``, re-exported there), ``haptic.design.design_for_rig`` and ``haptic
    analyze --design`` call.

    Keyword arguments: the mechanism (``mass_kg``, ``damping_n_s_per_m``: negative models the
    Stribeck slope), the law (``pd``, ``compensator``, ``reference_mass_kg``,
    ``reference_damping_n_s_per_m``, ``dt_s``), the hand (``hand_mass_kg``, ``muscle_*``, ``grip_*``),
    the rig (``delay_samples`` of extra latency on the motor command, fractional; ``amplifier_pole``
    and ``sensor_pole``, first-order poles in [0, 1)), ``kv_scale`` (the compensator's gain inside its
    layer, for gain margins) and ``step`` (``haptic.kernels.law_step``, or None: interpreted).

    Returns:
        ``(rho, f_hz)``: spectral radius (< 1: stable) and the frequency of that eigenvalue [Hz].
    """
    a = kernel_loop_matrix(**kw)
    ev = np.linalg.eigvals(a)
    k = int(np.argmax(np.abs(ev)))
    return float(abs(ev[k])), float(abs(np.angle(ev[k])) / (2.0 * math.pi * kw["dt_s"]))
