"""The force law of the spine (``ForceLaw``, step 3 of a tick in ``haptic.loop``'s docstring):
PD on the force error, the reference model and the sliding-mode compensator, the safety net.
All four are written once in ``controllers`` (``law_kernel`` and ``net_kernel``), compiled by
``haptic.kernels``; the law alone is also what ``haptic.batch`` runs. One compiled call a tick
(``law_kernel.law_net_step`` with a net, ``law_step`` without). ``haptic.loop`` re-exports it."""

from __future__ import annotations

import gc
import math

import numpy as np

from controllers import CompensatorParams, PDParams
from controllers import law_kernel as _lk
from controllers.passivity import AxisNet, NetParams
from controllers import net_kernel as _nk
from haptic.kernels import law_net_step, law_step, law_step_one, warm_up
from haptic.params import ReferenceModelParams
from haptic.signals import FLAG_NET_OFF, FLAG_NET_PD, MODES

__all__ = ["ForceLaw"]

# The kernel's compile (fresh clone) or load from numba's cache (0.3-2 s) happens when the law is
# imported, i.e. before any caller opens a device: a device's link watchdog counts from open, and
# `haptic run` on a lossy link saw 1.9 s without a STATE read while its first ForceLaw loaded it.
# Then every object alive (numba's and llvmlite's ~100k: modules, type registries) moves to the
# collector's permanent generation: a real-time loop collects once before its first tick, with the
# device already open, and that collection went from 15 to 200 ms with them (LATE_STATE faults in
# tests/test_drivers_udp.py's lossy-link run); frozen, it walks only what came after (3 ms).
# The slave limiter's and the hand's kernels compile (or load) at their modules' import: imported
# here so that they too come before the device opens and before the freeze.
from haptic import operator as _operator  # noqa: E402,F401
from haptic import scaling as _scaling  # noqa: E402,F401

warm_up()
gc.freeze()


class ForceLaw:
    """Step 3 of the tick: the master's force law (``haptic.loop``'s docstring): one call of the compiled
    ``controllers.law_kernel.law_step`` for its axes (``law_net_step`` with the safety net).

    Args:
        mode: ``"none"``, ``"pd"`` or ``"pd_sm"``.
        pd: six ``PDParams`` (their proportional low-pass acts in ``pd_sm`` only, see ``__init__``).
        compensator: six ``CompensatorParams`` (used in ``pd_sm``; their velocity filter also gives
            ``s`` in the other modes).
        reference: six ``ReferenceModelParams``.
        dt_s: control period [s].
        none_output: (6,) effort in mode ``none`` (default zero; the in-process master passes
            ``-F_off``: windings open, no current).
        axes: the axes the law runs on (others get zero effort, NaN signals); default all six.
        net: the runtime safety net's thresholds (``controllers.passivity``; None: no net). It
            needs ``motor_limit`` and ``plant_mass_kg`` (six each) and acts in ``pd_sm`` and ``pd``.
    """

    def __init__(self, mode: str, pd, compensator, reference, dt_s: float, *, none_output=None,
                 axes: tuple[int, ...] = tuple(range(6)), net: NetParams | None = None, motor_limit=None,
                 plant_mass_kg=None) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown force-law mode {mode!r}; choose one of {', '.join(MODES)}")
        pd, compensator, reference = tuple(pd), tuple(compensator), tuple(reference)
        for name, v in (("pd", pd), ("compensator", compensator), ("reference", reference)):
            if len(v) != 6:
                raise ValueError(f"{name}: expected six entries (AXIS_NAMES order), got {len(v)}")
        self.mode = mode
        self._mode = MODES.index(mode)
        self.compensating = mode == "pd_sm"
        """The sliding-mode compensator drives the motors (``pd_sm``)."""
        self.dt_s = dt_s
        self.axes = tuple(axes)
        self.pd: tuple[PDParams, ...] = pd
        self.compensator: tuple[CompensatorParams, ...] = compensator
        self.reference: tuple[ReferenceModelParams, ...] = reference
        self.kp = [p.kp for p in pd]
        self.kd = [p.kd_s for p in pd]
        comp = [c if mode == "pd_sm" else c.replace(variant="relay", switching_gain_n=0.0) for c in compensator]
        self.compensator_params: tuple[CompensatorParams, ...] = tuple(comp)
        """The six compensators as run (outside ``pd_sm``: relay with zero gain, for v_hat and s)."""
        self.none_output = [0.0] * 6 if none_output is None else [float(v) for v in none_output]
        # Proportional low-pass pole per axis (``PDParams.proportional_filter_tau_s``; 0: none). It
        # separates the grip loop from the compensator's velocity loop (controllers.design), so it
        # acts in pd_sm only (``law_kernel.coefficients``): without the compensator there is no
        # velocity loop, and filtering the force error lags the environment's force in contact (PD
        # with it limit-cycles against the 1 kN/m wall of ``haptic contact``, 27 N felt; without it
        # 968 N/m, limit-cycle free). The PD's branch is chosen over the six axes together, as the
        # float tick always did: any low-pass, or any K_d, runs the general branch on every axis.
        p_filter = mode == "pd_sm" and any(p.proportional_filter_tau_s > 0 for p in pd)
        kp_only = all(p.kd_s == 0.0 for p in pd) and not p_filter
        self.coef = np.array([_lk.coefficients(pd[i], comp[i], reference[i], dt_s, self._mode,
                                               none_output=self.none_output[i], kp_only=kp_only, p_filter=p_filter)
                              for i in range(6)])
        """The law's constants, one ``controllers.law_kernel.COEF_FIELDS`` row per axis (``haptic.batch``
        runs the same rows)."""
        self.state = _lk.rest_state(self.coef)
        """The law's state, one ``STATE_FIELDS`` row per axis (advanced in place by :meth:`step`)."""
        self._rest = self.state.copy()
        self._inp = np.zeros((_lk.N_IN, 6))
        self._out = np.zeros((_lk.N_OUT, 6))
        self._axes = np.array(self.axes, dtype=np.int64)
        self._obs = [bool(c[_lk.C_OBS]) for c in self.coef]
        warm_up()  # (done at import; microseconds) the kernel is ready before the first tick
        self.net_params = net if mode != "none" else None
        self.nets: list[AxisNet] | None = None
        """The safety net of each axis (None: no net): views of the rows :meth:`step` runs."""
        self.ncoef = self.nstate = None
        if self.net_params is not None:
            if motor_limit is None or plant_mass_kg is None or len(motor_limit) != 6 or len(plant_mass_kg) != 6:
                raise ValueError("the safety net needs motor_limit and plant_mass_kg (six values each)")
            floor = 0 if mode == "pd_sm" else 1
            args = [(net, dt_s, float(motor_limit[i]), (reference[i].mass_kg, float(plant_mass_kg[i]),
                                                        float(plant_mass_kg[i])), i >= 3, floor, 1.0 + pd[i].kp)
                    for i in range(6)]
            self.ncoef = np.array([_nk.net_coefficients(a[0], a[1], a[2], a[3], rotation=a[4], floor=a[5],
                                                        force_gain=a[6], flag_pd=FLAG_NET_PD if floor == 0 else 0.0,
                                                        flag_off=FLAG_NET_OFF) for a in args])
            """The net's constants, one ``controllers.net_kernel.NET_COEF_FIELDS`` row per axis."""
            self.nstate = _nk.net_rest_state(self.ncoef)
            """The net's state, one ``NET_STATE_FIELDS`` row per axis (advanced in place by :meth:`step`)."""
            self.nets = [AxisNet(*a, rows=(self.ncoef[i], self.nstate[i])) for i, a in enumerate(args)]
        self.reset()

    def reset(self) -> None:
        """PD filters and compensators at rest; per-axis outputs zero (NaN on axes it does not run)."""
        np.copyto(self.state, self._rest)
        self._out[...] = 0.0
        if self.nets is not None:
            for n in self.nets:
                n.reset()
        self.f_mot = list(self.none_output) if self._mode == 0 else [0.0] * 6
        nan = [0.0 if i in self.axes else math.nan for i in range(6)]
        self.f_e = [0.0] * 6
        """F_e = F_o - F_rm per axis [N, N m]."""
        self.f_in = [0.0] * 6
        """Reference-model input per axis [N, N m]."""
        self.f_comp = [0.0] * 6
        """Compensation force per axis (0 unless pd_sm) [N, N m]."""
        self.f_sys = [0.0] * 6
        """Mechanism input F_sys per axis [N, N m]."""
        self.v_hat = list(nan)
        """Reference-model velocity per axis [m/s, rad/s] (NaN on axes the law does not run)."""
        self.s = list(nan)
        """Sliding variable per axis [m/s, rad/s] (NaN on axes the law does not run)."""
        self.sliding = [0.0] * 6
        """1.0 where the compensator is in sliding mode (pd_sm), else 0.0."""
        self.v_meas = [0.0] * 6
        """The compensator's velocity estimate per axis [m/s, rad/s] (what the safety net watches)."""
        self._u_pd = [0.0] * 6
        self.flags = [0.0] * 6
        """The law's per-axis flags: sliding, plus the net's FLAG_NET_PD / FLAG_NET_OFF."""
        # The references step() works with, in one tuple (one attribute load instead of ~20 per
        # tick). The lists are changed in place only; a rebound attribute counts from the next reset.
        axes = self.axes
        net = self.nets is not None
        self._hot = (law_step, law_step_one, law_net_step, self.coef, self.state, self._axes, self._inp, self._out,
                     self._mode, axes[0] if len(axes) == 1 and not net else None, sorted(axes) == list(range(6)), axes,
                     self.f_mot, self.f_e, self.f_in, self.f_comp, self.f_sys, self.v_hat, self.s, self.sliding,
                     self.v_meas, self._u_pd, self.ncoef, self.nstate, self.flags)

    def step(self, f_o: list, f_rm: list, f_ext: list, x_m: list) -> list:
        """One period: measured F_o, scaled slave force F_rm, input force F_ext and pose x_m -> F_mot.

        All arguments and the result are plain lists of six floats (AXIS_NAMES order). The PD,
        compensator and motor command of every axis are one call of the compiled
        ``controllers.law_kernel.law_step`` (``law_net_step``: the safety net in the same call). The per-axis
        results (``f_e``, ``f_in``, ``f_comp``, ``f_sys``, ``v_hat``, ``s``, ``sliding``, ``v_meas``)
        stay readable until the next step.
        """
        (step, step_one, step_net, coef, state, axes_a, inp, out, mode, one, six, axes, fmot, fe_l, fin_l, fc_l, fs_l,
         vh_l, s_l, sl_l, vm_l, upd, ncoef, nstate, flags) = self._hot
        # Python lists in, the kernel, lists out, the cheapest ways measured (timeit): one axis (the
        # pulse runs) through law_step_one (floats in, a tuple out: 0.9 against 1.4 us with array
        # writes and a tolist); more axes: one 4x6 slice assignment in, one tolist out
        if one is not None:
            i = one
            fmot[i], fe_l[i], fin_l[i], fc_l[i], fs_l[i], vh_l[i], s_l[i], sl_l[i], vm_l[i], _, upd[i], flags[i] = \
                step_one(coef, state, axes_a, inp, mode, out, i, f_o[i], f_rm[i], f_ext[i], x_m[i])
            return fmot
        inp[:] = (f_o, f_rm, f_ext, x_m)
        if ncoef is None:
            step(coef, state, axes_a, inp, mode, out)
        else:  # the law and the safety net in one compiled call (controllers.law_kernel.law_net_step)
            step_net(coef, state, axes_a, inp, mode, out, ncoef, nstate)
        r = out.tolist()
        if six:
            fmot[:], fe_l[:], fin_l[:], fc_l[:], fs_l[:], vh_l[:], s_l[:], sl_l[:], vm_l[:], _, upd[:], flags[:] = r
        else:
            for i in axes:
                fmot[i], fe_l[i], fin_l[i], fc_l[i], fs_l[i], vh_l[i], s_l[i], sl_l[i], vm_l[i], _, upd[i], flags[i] = \
                    [row[i] for row in r]
        return fmot

    def align(self, axis: int) -> None:
        """Restart ``axis``' compensator from its present motion (``controllers.law_kernel.align``)."""
        _lk.align(self.coef[axis], self.state[axis])

    def applied(self, axis: int, f_sys: float) -> None:
        """The mechanism input actually commanded on ``axis`` this sample when it differs from
        ``f_sys[axis]`` (the safety net blends to PD or holds the motors off): a velocity observer
        predicts from it (no effect without one)."""
        if self._obs[axis]:
            self.state[axis, _lk.S_OH] = float(f_sys)

    def elapsed(self, axis: int, periods: int) -> None:
        """The next sample of ``axis`` comes ``periods`` sampling periods after the last one (a device
        whose samples the host skipped after a stall): the velocity estimate differentiates over the
        time that really passed (the observer predicts over it) instead of taking the position change
        of several periods for one, and the reference model moves on over the gap with its input held
        (it stepped once before: a skip was a felt jolt, ``tests/test_device_bursts.py``). The rest of
        the law steps once."""
        _lk.elapsed(self.state[axis], periods)

    def net_summary(self) -> dict | None:
        """Per-axis trips, level changes, last cause and present level of the safety net (None: no net)."""
        if self.nets is None:
            return None
        from controllers.passivity import NET_LEVELS

        return {"trips": [n.trips for n in self.nets], "transitions": [n.transitions for n in self.nets],
                "last_cause": [n.last_trip for n in self.nets], "level": [NET_LEVELS[n.target] for n in self.nets],
                "fell_back": any(n.trips > 0 for n in self.nets)}
