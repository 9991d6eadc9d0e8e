"""The control spine: the one implementation of a control tick, behind every entry point.

``ControlLoop.tick`` is the only place where a master sample becomes a motor command. Every
experiment and front end is a configuration of it (docs/architecture.md has the table):

============================  ============  ===========================  ============  ==========
entry point                   master        F_ext (input force)          hand          slave
============================  ============  ===========================  ============  ==========
``haptic pulses``             MasterSim /   square wave on x             --            --
                              OneDofPlant /
                              device
``haptic run``                device        square wave on one axis      (device's)    --
``haptic table1``             MasterSim     --                           spiral        in scene
``haptic contact``            MasterSim     --                           push path     in scene
``haptic bilateral``          device        --                           (device's)    local scene
``haptic serve``              MasterSim     page's pulses                gizmo/spiral  in scene
``haptic serve --device``     device        page's pulses                (device's)    --
============================  ============  ===========================  ============  ==========

Order of operations of one tick (period Ts = 0.4 ms, sample k):

1. **read the master** (``MasterSide.sense``): pose ``x_m[k]``, velocity ``v[k]`` and the grip
   F/T sensor's operator wrench ``F_o[k]`` (state at the end of the previous period);
2. **slave -> force back** (``SlaveSide.force_to_master``): the slave's contact force through its
   sensor filter, scaled up and safety-limited: ``F_rm[k]`` (zero without a slave);
3. **force law** (``ForceLaw.step``): ``F_e = F_o - F_rm``, PD ``u = K_p F_e + K_d dF_e/dt``;
   ``pd_sm``: ``F_in = F_e + u + F_ext`` feeds the reference model and the sliding-mode
   compensator, ``F_sys = F_in + F_comp`` (Eq. 30) and ``F_mot = F_sys - F_o`` (the hand already
   pushes with F_o); ``pd``: ``F_mot = u - F_rm + F_ext``; ``none``: motors off. The reference
   model also runs in ``none`` and ``pd`` (for ``v_hat`` and ``s``);
4. **scaling master -> slave** (``SlaveSide.command``): ``x_s,ref = S_p(x_m - x_m0)``, limited;
5. **hand** (simulated masters only): the operator model advances with ``x_m[k], v[k]`` and
   returns the grip wrench it applies over the next period;
6. **actuate and advance**: ``MasterSide.actuate(F_mot, grip)``, the slave's environment force,
   then one period of physics (``MasterSide.advance``; a device's ``SafeDevice.tick``).

The measurement-to-actuation delay is one period, as on a sampled device. The tick works in plain
Python floats (for 6-vectors a dozen numpy calls cost more than the arithmetic) and publishes
every signal of the tick in :attr:`ControlLoop.signals` (:class:`TickSignals`, a named view of one
(K, 6) array, SI units, ``AXIS_NAMES`` order); recordings, metrics, the viewer and the bench read
those. :class:`RunRecord` is the one record type of a run.
"""

from __future__ import annotations

import itertools
import math
import operator
import struct
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from controllers import AxisModelFollowing, CompensatorParams, PDParams
from controllers.filters import zoh_first_order
from controllers.passivity import AxisNet, NetParams
from haptic.params import AXIS_NAMES, ReferenceModelParams

__all__ = [
    "SIGNALS",
    "SIGNAL_DOCS",
    "FLAG_SLIDING",
    "FLAG_SLAVE_CLAMP",
    "FLAG_FORCE_CLAMP",
    "FLAG_INVALID",
    "FLAG_NET_PD",
    "FLAG_NET_OFF",
    "MODES",
    "TickSignals",
    "RunRecord",
    "ForceLaw",
    "MasterSide",
    "SlaveSide",
    "Hand",
    "InputForce",
    "DeviceMaster",
    "ControlLoop",
]

MODES: tuple[str, ...] = ("none", "pd", "pd_sm")

#: The public per-tick signals, each (6,) in AXIS_NAMES order [N, N m | m, rad | m/s, rad/s].
SIGNAL_DOCS: dict[str, str] = {
    "f_o": "operator wrench on the grip, measured by the F/T sensor: the force felt [N, N m]",
    "f_in": "reference-model input F_in = F_e + u + F_ext [N, N m]",
    "f_rm": "scaled slave force to the master after its safety limiter, S_f(F_r) [N, N m]",
    "f_e": "force error F_e = F_o - F_rm [N, N m]",
    "f_comp": "sliding-mode compensation F_comp (0 unless pd_sm) [N, N m]",
    "f_sys": "mechanism input F_sys = F_o + F_mot (pd_sm: F_in + F_comp) [N, N m]",
    "f_mot": "motor command of the force law F_mot [N, N m]",
    "f_act": "effort the actuators applied (after F_off and clipping; a device: what its safety "
             "layer wrote) [N, N m]",
    "v": "master velocity reported by the master [m/s, rad/s]",
    "v_hat": "reference-model velocity v_hat [m/s, rad/s]",
    "s": "sliding variable s = v_meas - v_hat (v_meas: filtered finite difference) [m/s, rad/s]",
    "x_m": "master pose [m, rad]",
    "x_d": "the hand's intended pose (NaN without a hand model) [m, rad]",
    "x_s": "slave pose (NaN without a slave) [m, rad]",
    "x_s_ref": "slave position command after its limiter (NaN without a slave) [m, rad]",
    "f_r": "slave contact force after its sensor filter (force on the environment) [N, N m]",
    "f_ext": "input force of the experiment (square pulses, page buttons) [N, N m]",
    "f_hand": "wrench the simulated hand applies to the grip (NaN without a simulated hand) [N, N m]",
    "flags": "per-axis bit flags: 1 sliding, 2 slave command clamped, 4 scaled force clamped, "
             "8 invalid master sample, 16 the safety net holds PD, 32 the safety net holds the motors off",
}
SIGNALS: tuple[str, ...] = tuple(SIGNAL_DOCS)
_IDX = {name: i for i, name in enumerate(SIGNALS)}
N_SIGNALS = len(SIGNALS)

FLAG_SLIDING, FLAG_SLAVE_CLAMP, FLAG_FORCE_CLAMP, FLAG_INVALID = 1.0, 2.0, 4.0, 8.0
FLAG_NET_PD, FLAG_NET_OFF = 16.0, 32.0

(_FO, _FIN, _FRM, _FE, _FCOMP, _FSYS, _FMOT, _FACT, _V, _VHAT, _S, _XM, _XD, _XS, _XSREF, _FR, _FEXT,
 _FHAND, _FLAGS) = range(N_SIGNALS)

_NAN6 = [math.nan] * 6
_INVALID6 = [FLAG_INVALID] * 6
_PACK_ROW = struct.Struct(f"{N_SIGNALS * 6}d").pack_into
_PACK_ONE = struct.Struct(f"{N_SIGNALS}d").pack_into
_chain = itertools.chain.from_iterable


# The tick's 19 lists into a buffer, written out: unpacking each list is half the cost of chaining
# them (2 us); ``ControlLoop._record`` indexes one entry of each (a third of ``map(itemgetter)``).
def _pack_all(buf, offset: int, src: tuple) -> None:
    """All six entries of the 19 lists of ``src`` (``SIGNALS`` order) at byte ``offset``."""
    a, b, c, d, e, f, g, h, i, j, k, l, m, n, o, p, q, r, s = src
    _PACK_ROW(buf, offset, *a, *b, *c, *d, *e, *f, *g, *h, *i, *j, *k, *l, *m, *n, *o, *p, *q, *r, *s)


class TickSignals:
    """Every signal of the last tick: a named view of one ``(K, 6)`` array (``SIGNALS`` order).

    ``signals.f_o`` etc. are (6,) views (valid until the next tick); ``signals.array`` is the
    whole (K, 6) block and ``signals.flat`` its (6K,) flat view (what recordings and the viewer's
    rings read). The documentation of each name is ``SIGNAL_DOCS``.

    The tick publishes its signals as references to the 19 six-float lists it computed (one
    tuple, ~0.15 us); the array is filled from them when it is first read after the tick (one
    ``struct`` pack, ~1 us) and a recording packs them straight into its own buffer. A loop
    nobody reads between ticks (a real-time device loop, the bench) pays for neither. The lists
    are never mutated before the next tick, so a late read sees sample k's values.
    """

    __slots__ = ("_array", "_flat", "_buf", "_src")

    def __init__(self) -> None:
        self._array = np.full((N_SIGNALS, 6), np.nan)
        self._flat = self._array.reshape(-1)
        self._buf = memoryview(self._flat)
        self._src: tuple | None = None  # the tick's 19 lists, not yet packed into the array

    @property
    def array(self) -> np.ndarray:
        """(K, 6) signals of the last tick (``SIGNALS`` order)."""
        src = self._src
        if src is not None:
            _pack_all(self._buf, 0, src)
            self._src = None
        return self._array

    @property
    def flat(self) -> np.ndarray:
        """(6K,) flat view of :attr:`array` (row-major: signal, then axis)."""
        if self._src is not None:
            self.array  # noqa: B018 -- fills the array
        return self._flat

    def __getattr__(self, name: str) -> np.ndarray:
        i = _IDX.get(name)
        if i is None:
            raise AttributeError(f"no tick signal {name!r}; signals are {', '.join(SIGNALS)}")
        return self.array[i]

    def as_dict(self) -> dict[str, np.ndarray]:
        """Copies of all signals by name."""
        arr = self.array
        return {n: arr[i].copy() for i, n in enumerate(SIGNALS)}


#: Names of the earlier record type (``RunLog``) -> the signal they read, kept for the reader.
_RECORD_ALIASES = {"operator_force": "f_o", "master_pos": "x_m", "intended_pos": "x_d", "motor_force": "f_act",
                   "slave_pos": "x_s", "slave_ref": "x_s_ref", "slave_force": "f_r", "scaled_force": "f_rm"}


@dataclass
class RunRecord:
    """Every tick of a run: ``data`` (n, K, len(axes)) with one slice per signal, plus the run's facts.

    ``record.f_o`` is an (n, len(axes)) view of signal ``f_o`` for the recorded axes (all six by
    default; the pulse runs keep only x); the earlier record's names (``operator_force``,
    ``master_pos``, ``intended_pos``, ``motor_force``, ``slave_pos``, ``slave_ref``,
    ``slave_force``, ``scaled_force``) read the same views.
    """

    dt_s: float
    """Control period [s]."""
    data: np.ndarray
    """(capacity, K, n_axes) tick signals (``SIGNALS`` order)."""
    axes: tuple[int, ...] = tuple(range(6))
    """Which axes (AXIS_NAMES indices) are recorded."""
    n_ticks: int = 0
    """Ticks recorded."""
    slave_clamps: int = 0
    """Ticks where the slave command was clamped (stroke or rate)."""
    force_clamps: int = 0
    """Ticks where the scaled force was clamped."""
    invalid_samples: int = 0
    """Ticks without a valid master sample."""
    fault: str = ""
    """Latched fault that ended the run early, in words ("" when none)."""
    interrupted: bool = False
    """The run was stopped by Ctrl-C."""
    wall_s: float = 0.0
    """Wall-clock time of the run [s]."""
    info: dict = field(default_factory=dict)
    """What else the run reports (device statistics, final sample, ...)."""
    signals: tuple[str, ...] = SIGNALS
    """The signals ``data`` holds, in its second axis (all of ``SIGNALS`` unless a batch run kept
    fewer: ``haptic.batch``)."""

    @staticmethod
    def allocate(n_ticks: int, dt_s: float, axes: tuple[int, ...] = tuple(range(6))) -> "RunRecord":
        """A record for up to ``n_ticks`` ticks (NaN-filled)."""
        return RunRecord(dt_s, np.full((int(n_ticks), N_SIGNALS, len(axes)), np.nan), tuple(axes))

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("__") or name == "signals":
            raise AttributeError(name)
        key = _RECORD_ALIASES.get(name, name)
        sig = self.signals
        i = _IDX.get(key) if sig is SIGNALS else (sig.index(key) if key in sig else None)
        if i is None:
            if key in _IDX:
                raise AttributeError(f"this RunRecord kept only {', '.join(sig)}, not {name!r}")
            raise AttributeError(f"RunRecord has no attribute or signal {name!r}")
        return self.data[: self.n_ticks, i]

    @property
    def t_s(self) -> np.ndarray:
        """(n,) tick times k Ts [s]."""
        return np.arange(self.n_ticks) * self.dt_s

    def signal(self, name: str) -> np.ndarray:
        """(n, n_axes) signal ``name`` (a view)."""
        return self.__getattr__(name)

    def full_axes(self, name: str) -> np.ndarray:
        """(n, 6) signal ``name`` with the unrecorded axes NaN."""
        out = np.full((self.n_ticks, 6), np.nan)
        out[:, list(self.axes)] = self.signal(name)
        return out

    @property
    def n_steps(self) -> int:
        return self.n_ticks


class ForceLaw:
    """Step 3 of the tick: the master's force law, per axis in plain floats (module docstring).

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


class MasterSide(Protocol):
    """What the loop needs of a master: a simulated one (``MasterSim``, ``OneDofPlant``) or a device
    (:class:`DeviceMaster` over ``SafeDevice``). Lists hold six floats in AXIS_NAMES order."""

    dt_s: float
    """Control period [s]."""
    simulated: bool
    """True when the loop's own hand model pushes the grip (in-process); False for a device, whose
    hand is on the device's side."""
    pos_l: list
    """Pose from the last ``sense()`` [m, rad]."""
    vel_l: list
    """Velocity from the last ``sense()`` [m/s, rad/s]."""
    wrench_l: list
    """Operator wrench measured at the grip by the last ``sense()`` [N, N m] (zeros without a sensor)."""

    def reset(self) -> None:
        """Home pose, at rest, zero effort."""

    def sense(self) -> bool:
        """Refresh ``pos_l``, ``vel_l``, ``wrench_l``; False when the sample is not trustworthy."""

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        """Hold motor ``effort`` (and the simulated hand's wrench, if any) over the next period."""

    def advance(self) -> None:
        """Let one control period elapse (physics, or one device tick)."""

    def applied(self) -> list:
        """Effort the actuators applied over the last period [N, N m]."""


class SlaveSide(Protocol):
    """The slave of the bilateral loop (``haptic.bilateral.SceneSlave`` / ``LocalSlave``)."""

    def reset(self) -> None: ...

    def force_to_master(self) -> list:
        """Environment, force sensor, force scaling and limiter -> ``F_rm`` (six floats)."""

    def command(self, dx_m: list) -> list:
        """Master displacement from its start -> slave reference after the limiter (six floats)."""

    def advance(self) -> None:
        """One period of slave physics (nothing when it shares the master's scene)."""

    pos_l: list
    f_r_l: list
    clamped_position: bool
    clamped_force: bool
    clamps: int
    force_clamps: int


class Hand(Protocol):
    """A simulated operator's hand on the grip (``haptic.operator.Operator``, ``haptic.inputs.LiveHand``)."""

    def reset(self) -> None: ...

    def step_l(self, pos: list, vel: list) -> list:
        """Advance one period with the handle's pose and velocity; return the grip wrench (six floats)."""

    def intended_l(self) -> list:
        """The intended pose of the current sample (six floats)."""


class InputForce(Protocol):
    """The experiment's input force F_ext (``haptic.inputs.SquareWave``)."""

    def reset(self) -> None: ...

    def value_l(self, k: int) -> list:
        """F_ext of tick ``k`` (six floats)."""


class DeviceMaster:
    """A ``haptic.drivers.SafeDevice`` as the loop's master (the hand is the device's).

    ``sense`` reads the device's latest sample (``SafeDevice.sample``, read at the end of the
    previous tick); ``actuate`` commands the effort through the safety layer (only while the
    device is ENABLED: otherwise nothing new is commanded and the layer's TTL zeroes the force);
    ``advance`` runs one ``SafeDevice.tick()``.

    Args:
        device: an open ``SafeDevice``.
        ttl_s: time-to-live of each command [s] (None: the safety limits' default).
        use_sensor: take ``F_o`` from the device's F/T sensor (a NaN reading counts as zero).
    """

    simulated = False

    def __init__(self, device, *, ttl_s: float | None = None, use_sensor: bool = True,
                 ramp_in_on_reset: bool = False, name: str = "device") -> None:
        from haptic.drivers.types import DeviceState

        self.device = device
        self.name = name
        self.ramp_in_on_reset = ramp_in_on_reset
        self.dt_s = device.spec.period_s
        self.ttl_s = ttl_s
        self.use_sensor = use_sensor
        self._enabled_state = DeviceState.ENABLED
        self._fault_state = DeviceState.FAULT
        self.pos_l = list(_NAN6)
        self.vel_l = list(_NAN6)
        self.wrench_l = [0.0] * 6
        self._effort = np.zeros(6)
        self.sensor_seen = False
        """Whether a finite measured wrench has arrived."""
        self.sensor_valid = False
        """Whether the last sample's measured wrench was used (finite and ``use_sensor``); else F_o = 0."""
        self.commands_sent = 0

    def reset(self) -> None:
        """Home a simulated device (a real one refuses and stays where it is), enable, ramp in at zero."""
        from haptic.drivers.types import DeviceError

        dev = self.device
        dev.disable()
        try:
            dev.backend.reset()
        except (DeviceError, NotImplementedError, AttributeError):
            pass  # a real device cannot be sent home: start from where it is
        dev.clear_fault()
        dev.tick()  # a fresh sample, zero effort
        if not dev.sample.valid:
            raise DeviceError(f"no valid sample from the device at start ({dev.status().message or 'invalid'})")
        dev.enable()
        if self.ramp_in_on_reset:
            self.ramp_in()

    def ramp_in(self) -> None:
        """Tick with zero command until the safety layer's enable ramp is complete."""
        dev = self.device
        zero = np.zeros(6)
        for _ in range(int(math.ceil(dev.limits.ramp_in_s / self.dt_s)) + 1):
            dev.command(zero, self.ttl_s)
            dev.tick()

    def sense(self) -> bool:
        s = self.device.sample
        if not s.valid:
            return False
        self.pos_l = s.joint_pos.tolist()
        self.vel_l = s.joint_vel.tolist()
        w = s.wrench_measured.tolist()
        if self.use_sensor and w[0] == w[0] and all(v == v for v in w):
            self.sensor_seen = self.sensor_valid = True
            self.wrench_l = w
        else:
            self.sensor_valid = False
            self.wrench_l = [0.0] * 6
        return True

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        dev = self.device
        if dev.state is self._enabled_state:
            self._effort[:] = effort
            dev.command(self._effort, self.ttl_s)
            self.commands_sent += 1

    def advance(self) -> None:
        self.device.tick()

    def applied(self) -> list:
        return self.device.last_written.tolist()

    @property
    def faulted(self) -> bool:
        """A fault is latched: the device writes zero until it is cleared."""
        return self.device.state is self._fault_state

    def fault_text(self) -> str:
        """The latched fault in words ("" when none)."""
        dev = self.device
        summary = getattr(dev, "fault_summary", None)
        if callable(summary):
            return summary()
        st = dev.status()
        if not st.cause:
            return ""
        names = "|".join(c.name for c in type(st.cause) if c and c in st.cause)
        return f"{names}: {st.message}"


class ControlLoop:
    """The control spine (module docstring): one master, a force law, and optional input force,
    hand and slave.

    Args:
        master: a ``MasterSide``.
        law: the ``ForceLaw``.
        hand: a ``Hand`` pushing a simulated master's grip (None: no hand).
        input_force: an ``InputForce`` giving F_ext (None: zero).
        slave: a ``SlaveSide`` (None: no slave; F_rm = 0).
        axes: axes to record (default all six).
        rig: a ``haptic.rig.RigStage`` between the master's sample and the law, and between the law
            and the motors (encoders, F/T sensor, latency, amplifier); None: the ideal loop. The
            record keeps the true signals; the law (and the slave's command) see the measured ones.
    """

    def __init__(self, master: MasterSide, law: ForceLaw, *, hand: Hand | None = None,
                 input_force: InputForce | None = None, slave: SlaveSide | None = None,
                 axes: tuple[int, ...] | None = None, rig=None) -> None:
        if hand is not None and not master.simulated:
            raise ValueError("a device's grip is pushed by the device's own hand: pass hand=None")
        self.master = master
        self.law = law
        self.hand = hand
        self.input_force = input_force
        self.slave = slave
        self.rig = rig
        """The realism stage between master and law (``haptic.rig.RigStage``; None: the ideal loop)."""
        self.dt_s = float(master.dt_s)
        self.axes = tuple(law.axes) if axes is None else tuple(axes)
        self.signals = TickSignals()
        """Every signal of the last tick (:class:`TickSignals`)."""
        self.k = 0
        """Ticks since the last reset."""
        self.record: RunRecord | None = None
        """Where ticks are recorded (None: not recording)."""
        self._x0 = [0.0] * 6
        self._zero = [0.0] * 6
        ax = self.axes
        self._rec_all = ax == tuple(range(6))  # a record of all six axes packs whole lists
        # a record of some axes packs only those entries of each list (the pulse runs keep x)
        self._rec_stride = N_SIGNALS * len(ax) * 8
        self._rec_pack = struct.Struct(f"{N_SIGNALS * len(ax)}d").pack_into
        self._rec_one = ax[0] if len(ax) == 1 else None
        self._rec_get = operator.itemgetter(*ax) if len(ax) > 1 else None
        self._rec_seen: RunRecord | None = None
        self._rec_capacity = 0
        self._rec_buf: memoryview | None = None
        self.invalid_samples = 0

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> None:
        """Master, slave, law, hand and input at rest; the slave's reference point latched."""
        self.master.reset()
        if self.slave is not None:
            self.slave.reset()
        self.law.reset()
        if self.rig is not None:
            self.rig.reset()
        if self.hand is not None:
            self.hand.reset()
        if self.input_force is not None:
            self.input_force.reset()
        self.master.sense()
        self._x0 = list(self.master.pos_l)
        self.k = 0
        self.invalid_samples = 0
        self.signals.array[:] = np.nan

    @property
    def x0(self) -> list:
        """Master pose the slave's reference is measured from [m, rad]."""
        return self._x0

    def rebase(self, x0: list) -> None:
        """Set the master pose the slave's reference is measured from (a re-index after a pause)."""
        self._x0 = [float(v) for v in x0]

    # ------------------------------------------------------------------ the tick
    def tick(self) -> bool:
        """One control period (module docstring); returns whether the master sample was valid."""
        m = self.master
        k = self.k
        valid = m.sense()
        fext = self.input_force.value_l(k) if self.input_force is not None else self._zero
        slave = self.slave
        if not valid:
            # No trustworthy pose: command nothing new (a device's TTL zeroes the force and its
            # safety layer latches the fault); publish NaN, never zeros, as data.
            self.invalid_samples += 1
            m.advance()
            if slave is not None:
                slave.advance()
            # what the actuators did meanwhile (a device: zero once faulted)
            self.signals._src = (_NAN6,) * _FACT + (m.applied(),) + (_NAN6,) * (_FEXT - _FACT - 1) + \
                (fext, _NAN6, _INVALID6)
            self.k = k + 1
            if self.record is not None:
                self._record(self.signals._src)
            return False
        x, v, fo = m.pos_l, m.vel_l, m.wrench_l
        # 2. slave -> master
        frm = slave.force_to_master() if slave is not None else self._zero
        # 3. force law
        law = self.law
        rig = self.rig
        if rig is None:
            fmot = law.step(fo, frm, fext, x)
            xl = x
        else:  # what a real rig's law reads: encoder steps, the F/T sensor
            xl, fol = rig.sense(x, fo)
            fmot = law.step(fol, frm, fext, xl)
        # 4. master -> slave
        if slave is not None:
            x0 = self._x0
            xref = slave.command([xl[0] - x0[0], xl[1] - x0[1], xl[2] - x0[2], xl[3] - x0[3], xl[4] - x0[4],
                                  xl[5] - x0[5]])
        # 5. hand
        hand = self.hand
        grip = hand.step_l(x, v) if hand is not None else None
        # 6. actuate and advance (a rig: through its delay line and amplifier)
        m.actuate(fmot if rig is None else rig.actuate(fmot), grip)
        m.advance()
        if slave is not None:
            slave.advance()
        # publish: references to this tick's lists, which nothing changes before the next tick
        # (TickSignals fills its array from them when read; a record packs them itself)
        flags = law.flags
        if slave is not None:
            xs, fr = slave.pos_l, slave.f_r_l
            if slave.clamped_position or slave.clamped_force:
                extra = (FLAG_SLAVE_CLAMP if slave.clamped_position else 0.0) + \
                        (FLAG_FORCE_CLAMP if slave.clamped_force else 0.0)
                flags = [f + extra for f in flags]
        else:
            xs = xref = fr = _NAN6
        if hand is not None:
            xd = hand.intended_l()
        else:
            xd = grip = _NAN6
        # the effort applied over the period: a simulated master's is fixed at actuation, a
        # device's safety layer decides it during the tick
        self.signals._src = src = (fo, law.f_in, frm, law.f_e, law.f_comp, law.f_sys, fmot, m.applied(), v,
                                   law.v_hat, law.s, x, xd, xs, xref, fr, fext, grip, flags)
        self.k = k + 1
        if self.record is not None:
            self._record(src)
        return True

    def _record(self, src: tuple) -> None:
        """Append the last tick (its 19 lists ``src``) to :attr:`record`, packed straight into its buffer."""
        rec = self.record
        if rec is not self._rec_seen:
            d = rec.data
            if d.dtype != np.float64 or not d.flags.c_contiguous or d.shape[1:] != (N_SIGNALS, len(self.axes)):
                raise ValueError(f"record data must be a C-contiguous float64 (n, {N_SIGNALS}, {len(self.axes)}) "
                                 f"array, got {d.dtype} {d.shape}")
            self._rec_buf = memoryview(d.reshape(-1))
            self._rec_capacity = d.shape[0]
            self._rec_seen = rec
        n = rec.n_ticks
        if n >= self._rec_capacity:
            return
        if self._rec_all:
            _pack_all(self._rec_buf, n * self._rec_stride, src)
        elif self._rec_one is not None:  # one axis (the pulse runs)
            x = self._rec_one
            a, b, c, d, e, f, g, h, i, j, k, l, m, n_, o, p, q, r, s = src
            _PACK_ONE(self._rec_buf, n * self._rec_stride, a[x], b[x], c[x], d[x], e[x], f[x], g[x], h[x], i[x], j[x],
                      k[x], l[x], m[x], n_[x], o[x], p[x], q[x], r[x], s[x])
        else:
            self._rec_pack(self._rec_buf, n * self._rec_stride, *_chain(map(self._rec_get, src)))
        rec.n_ticks = n + 1

    # ------------------------------------------------------------------ runs
    def run(self, n_ticks: int, *, record: bool = True, reset: bool = True, stop_on_fault: bool = True,
            catch_interrupt: bool = False, on_progress=None, progress_every: int = 2500) -> RunRecord:
        """Run ``n_ticks`` ticks (from rest unless ``reset=False``); return the run's record.

        A master that reports a latched fault (``faulted``, a device) ends the run at once with
        the cause in ``RunRecord.fault``; with ``catch_interrupt`` Ctrl-C ends it too, keeping the
        ticks that completed (``interrupted``). ``on_progress(ticks_done)`` (optional) is called
        every ``progress_every`` ticks.
        """
        if on_progress is not None:
            inner = self.tick
            every = max(1, int(progress_every))

            def tick():
                ok = inner()
                if self.k % every == 0:
                    on_progress(self.k)
                return ok

            self.tick = tick
            try:
                return self.run(n_ticks, record=record, reset=reset, stop_on_fault=stop_on_fault,
                                catch_interrupt=catch_interrupt)
            finally:
                del self.tick  # back to the class's method
        # the record first: allocating a long one takes a while, and a device's reset (its enable
        # ramp) must lead straight into the first tick, before its command watchdog expires
        rec = RunRecord.allocate(n_ticks if record else 0, self.dt_s, self.axes)
        if reset:
            self.reset()
        self.record = rec
        faulted = getattr(self.master, "faulted", None) if stop_on_fault else None
        tick = self.tick
        t0 = time.perf_counter()
        try:
            if faulted is None:
                for _ in range(n_ticks):
                    tick()
            else:
                m = self.master
                for _ in range(n_ticks):
                    tick()
                    if m.faulted:
                        rec.fault = m.fault_text()
                        break
        except KeyboardInterrupt:
            if not catch_interrupt:
                raise
            rec.interrupted = True
        finally:
            self.record = None
            self._rec_seen = self._rec_buf = None  # do not keep the finished record's memory alive
            rec.wall_s = time.perf_counter() - t0
        if self.slave is not None:
            rec.slave_clamps = self.slave.clamps
            rec.force_clamps = self.slave.force_clamps
        rec.invalid_samples = self.invalid_samples
        return rec
