"""The force law of the spine (``ForceLaw``, step 3 of a tick in ``haptic.loop``'s docstring):
PD on the force error, the reference model and the sliding-mode compensator, the safety net.
``haptic.loop`` re-exports it."""

from __future__ import annotations

import math

from controllers import AxisModelFollowing, CompensatorParams, PDParams
from controllers.filters import zoh_first_order
from controllers.passivity import AxisNet, NetParams
from haptic.params import ReferenceModelParams
from haptic.signals import FLAG_NET_OFF, FLAG_NET_PD, MODES

__all__ = ["ForceLaw"]


class ForceLaw:
    """Step 3 of the tick: the master's force law, per axis in plain floats (``haptic.loop``'s docstring).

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
        self._kp_only = all(p.kd_s == 0.0 for p in pd)
        coeffs = [zoh_first_order(p.derivative_tau_s, dt_s) for p in pd]
        self._db = [c[0] for c in coeffs]
        self._da = [c[1] for c in coeffs]
        comp = [c if mode == "pd_sm" else c.replace(variant="relay", switching_gain_n=0.0) for c in compensator]
        self.compensators = [AxisModelFollowing(comp[i], reference[i], dt_s) for i in range(6)]
        self.compensator_params: tuple[CompensatorParams, ...] = tuple(comp)
        """The six compensators as run (outside ``pd_sm``: relay with zero gain, for v_hat and s)."""
        self.none_output = [0.0] * 6 if none_output is None else [float(v) for v in none_output]
        # Proportional low-pass pole per axis (``PDParams.proportional_filter_tau_s``; 0: none). It
        # separates the grip loop from the compensator's velocity loop (controllers.design), so it
        # acts in pd_sm only: without the compensator there is no velocity loop, and filtering the
        # force error lags the environment's force in contact (PD with it limit-cycles against the
        # 1 kN/m wall of ``haptic contact``, 27 N felt; without it 968 N/m, limit-cycle free).
        self._pa = [math.exp(-dt_s / p.proportional_filter_tau_s)
                    if p.proportional_filter_tau_s > 0 and mode == "pd_sm" else 0.0 for p in pd]
        self._pfilt = any(a > 0.0 for a in self._pa)
        if self._pfilt:
            self._kp_only = False
        self.net_params = net if mode != "none" else None
        self.nets: list[AxisNet] | None = None
        """The safety net of each axis (None: no net)."""
        if self.net_params is not None:
            if motor_limit is None or plant_mass_kg is None or len(motor_limit) != 6 or len(plant_mass_kg) != 6:
                raise ValueError("the safety net needs motor_limit and plant_mass_kg (six values each)")
            self.nets = [AxisNet(net, dt_s, float(motor_limit[i]),
                                 (reference[i].mass_kg, float(plant_mass_kg[i]), float(plant_mass_kg[i])),
                                 rotation=i >= 3, floor=0 if mode == "pd_sm" else 1,
                                 force_gain=1.0 + pd[i].kp)
                         for i in range(6)]
        self.reset()

    @property
    def coefficients(self) -> dict:
        """The PD's per-axis constants as :meth:`step` uses them (``haptic.batch``): ``kp``, ``kd``
        [s], derivative filter ``db``, ``da`` and proportional low-pass pole ``pa`` (lists of six),
        ``kp_only`` and ``p_filter`` (which branch of :meth:`step` runs)."""
        return {"kp": list(self.kp), "kd": list(self.kd), "db": list(self._db), "da": list(self._da),
                "pa": list(self._pa), "kp_only": self._kp_only, "p_filter": self._pfilt}

    def reset(self) -> None:
        """PD filters and compensators at rest; per-axis outputs zero (NaN on axes it does not run)."""
        self._started = False
        self._ef = [0.0] * 6
        self._ef_prev = [0.0] * 6
        self._e_prev = [0.0] * 6
        self._pf = [0.0] * 6
        for c in self.compensators:
            c.reset()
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
        self.flags = self.sliding if self.nets is None else [0.0] * 6
        """The law's per-axis flags: sliding, plus the net's FLAG_NET_PD / FLAG_NET_OFF."""
        # The references step() works with, in one tuple (one attribute load instead of ~20 per
        # tick). The lists are changed in place only; a rebound attribute counts from the next reset.
        self._hot = (self._mode, self.kp, self.kd, self.f_e, self.f_in, self.f_mot, self.f_comp, self.f_sys,
                     self.v_hat, self.s, self.sliding, self.compensators, self._ef, self._ef_prev, self._e_prev,
                     self._da, self._db, self.dt_s, self._pf, self._pa, self._kp_only, self._pfilt,
                     self.none_output, self.axes, self.nets, self.flags)

    def step(self, f_o: list, f_rm: list, f_ext: list, x_m: list) -> list:
        """One period: measured F_o, scaled slave force F_rm, input force F_ext and pose x_m -> F_mot.

        All arguments and the result are plain lists of six floats (AXIS_NAMES order). The PD is
        the plain-float twin of ``controllers.PDForceController`` (tests check them sample by
        sample); the per-axis results (``f_e``, ``f_in``, ``f_comp``, ``f_sys``, ``v_hat``, ``s``,
        ``sliding``) stay readable until the next step.
        """
        (mode, kp, kd, fe_l, fin_l, fmot, fc_l, fs_l, vh_l, s_l, sl_l, comps, ef, efp, ep, da, db, dt, pf, pa,
         kp_only, pfilt, none, axes, nets, flags) = self._hot
        first = not self._started
        self._started = True
        for i in axes:
            fo = f_o[i]
            e = fo - f_rm[i]
            if kp_only:
                u = kp[i] * e
            else:
                if first:
                    ef[i] = e
                    ep[i] = e
                    pf[i] = e
                efp[i] = ef[i]
                ef[i] = ef[i] * da[i] + db[i] * ep[i]
                ep[i] = e
                if pfilt:
                    pf[i] = pf[i] * pa[i] + (1.0 - pa[i]) * e
                    u = kp[i] * pf[i] + kd[i] * (ef[i] - efp[i]) / dt
                    if nets is not None:  # the net's fallback is the plain PD (the low-pass serves pd_sm only)
                        u_pd = kp[i] * e + kd[i] * (ef[i] - efp[i]) / dt
                else:
                    u = kp[i] * e + kd[i] * (ef[i] - efp[i]) / dt
            if not pfilt or nets is None:
                u_pd = u
            fin = u + e + f_ext[i]
            fe_l[i] = e
            fin_l[i] = fin
            c = comps[i]
            f_sys = c.step(fin, x_m[i])
            vh_l[i] = c.v_ref
            s_l[i] = c.s
            if mode == 2:
                fmot[i] = f_sys - fo
                fs_l[i] = f_sys
                fc_l[i] = c.f_comp
                sl_l[i] = 1.0 if c.sliding else 0.0
            elif mode == 1:
                fm = u - f_rm[i] + f_ext[i]
                fmot[i] = fm
                fs_l[i] = fo + fm
            else:
                fmot[i] = none[i]
                fs_l[i] = fo + none[i]
            if nets is not None:
                net = nets[i]
                fm = net.step(e, c.v_meas, fmot[i], u_pd - f_rm[i] + f_ext[i], none[i])
                if net.realign:
                    c.align()
                if fm != fmot[i]:  # the net is blending or holds a lower level
                    fmot[i] = fm
                    fs_l[i] = fo + fm
                    c.applied(fo + fm)  # a velocity observer predicts from what the motors get
                t = net.target
                flags[i] = sl_l[i] + (FLAG_NET_OFF if t == 2 else (FLAG_NET_PD if t == 1 and net.floor == 0 else 0.0))
        return fmot

    def net_summary(self) -> dict | None:
        """Per-axis trips, level changes, last cause and present level of the safety net (None: no net)."""
        if self.nets is None:
            return None
        from controllers.passivity import NET_LEVELS

        return {"trips": [n.trips for n in self.nets], "transitions": [n.transitions for n in self.nets],
                "last_cause": [n.last_trip for n in self.nets], "level": [NET_LEVELS[n.target] for n in self.nets],
                "fell_back": any(n.trips > 0 for n in self.nets)}
