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

import operator
import struct
import time

import numpy as np

from haptic.force_law import ForceLaw
from haptic.params import AXIS_NAMES  # noqa: F401 (re-exported, as before the split)
from haptic.sides import DeviceMaster, Hand, InputForce, MasterSide, SlaveSide
from haptic.signals import (
    _FACT,
    _FEXT,
    _INVALID6,
    _NAN6,
    _PACK_ONE,
    FLAG_FORCE_CLAMP,
    FLAG_INVALID,
    FLAG_NET_OFF,
    FLAG_NET_PD,
    FLAG_SLAVE_CLAMP,
    FLAG_SLIDING,
    MODES,
    N_SIGNALS,
    SIGNAL_DOCS,
    SIGNALS,
    RunRecord,
    TickSignals,
    _chain,
    _pack_all,
)

# Every other name the module had before the split (the loop's importers may read any of them).
from controllers import CompensatorParams, PDParams  # noqa: E402,F401
from controllers.filters import zoh_first_order  # noqa: E402,F401
from controllers.passivity import AxisNet, NetParams  # noqa: E402,F401
from haptic.params import ReferenceModelParams  # noqa: E402,F401
from haptic.signals import (  # noqa: E402,F401
    _FCOMP, _FE, _FHAND, _FIN, _FLAGS, _FMOT, _FO, _FR, _FRM, _FSYS, _IDX, _PACK_ROW, _RECORD_ALIASES, _S, _V,
    _VHAT, _XD, _XM, _XS, _XSREF,
)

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
    "N_SIGNALS",
]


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
