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

Order of operations of one tick (period Ts = 0.4 ms, sample k), in three named phases as in
ros2_control's read / update / write loop; ``tick()`` is ``read(); update(); write()``, and a
device loop or a test may call the phases itself, in that order, once each per period:

**read** (``ControlLoop.read``: the sensing stage)

1. **read the master** (``MasterSide.sense``): pose ``x_m[k]``, velocity ``v[k]`` and the grip
   F/T sensor's operator wrench ``F_o[k]`` (state at the end of the previous period); the input
   force ``F_ext[k]`` (``InputForce``; zero without one);
2. **slave -> force back** (``SlaveSide.force_to_master``): the slave's contact force through its
   sensor filter, scaled up and safety-limited: ``F_rm[k]`` (zero without a slave);
3. **the rig's sensing** (``RigStage.sense``, with a rig): what a real rig's law reads of
   ``x_m`` and ``F_o`` (encoder steps, F/T sensor bandwidth, bias, noise);

**update** (``ControlLoop.update``: the blocks)

4. **force law** (``ForceLaw.step``): ``F_e = F_o - F_rm``, PD ``u = K_p F_e + K_d dF_e/dt``;
   ``pd_sm``: ``F_in = F_e + u + F_ext`` feeds the reference model and the sliding-mode
   compensator, ``F_sys = F_in + F_comp`` (Eq. 30) and ``F_mot = F_sys - F_o`` (the hand already
   pushes with F_o); ``pd``: ``F_mot = u - F_rm + F_ext``; ``none``: motors off. The reference
   model also runs in ``none`` and ``pd`` (for ``v_hat`` and ``s``);
5. **scaling master -> slave** (``SlaveSide.command``): ``x_s,ref = S_p(x_m - x_m0)``, limited;
6. **hand** (simulated masters only): the operator model advances with ``x_m[k], v[k]`` and
   returns the grip wrench it applies over the next period;

**write** (``ControlLoop.write``: actuate, advance, publish)

7. **actuate and advance**: ``MasterSide.actuate(F_mot, grip)`` (with a rig: through its delay
   line and amplifier, ``RigStage.actuate``), then one period of physics (``MasterSide.advance``;
   a device's ``SafeDevice.tick``), then the slave's own (``SlaveSide.advance``);
8. **publish and record**: every signal of the tick in :attr:`ControlLoop.signals`, appended to
   the record when one is running; ``k`` becomes ``k + 1``.

An invalid master sample (a device's lost or stale sample) ends ``read`` after step 1; ``update``
then does nothing and ``write`` only advances and publishes NaN (never zeros) as data. The phases
hand their results on in two private tuples (``_sensed``, ``_command``): each phase's code exists
once, and ``tick`` pays three method calls for the split (``haptic bench``, docs/architecture.md).
``write`` refuses a period without its ``read`` and ``update`` (``RuntimeError``), so a stale
command is never replayed. The loop's parts (``master``, ``law``, ``hand``, ``input_force``,
``slave``, ``rig``) are read-only properties: ``ControlLoop.reconfigure`` swaps them between ticks.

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
    _FCOMP, _FE, _FHAND, _FIN, _FLAGS, _FMOT, _FO, _FR, _FRM, _FSYS, _IDX, _PACK_ROW, _S, _V,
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


#: ``ControlLoop.reconfigure``'s "not given": keep the part (None is a value there: no part).
_KEEP = object()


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
        # the parts: read-only properties (swap them with reconfigure, between ticks)
        self._master = master
        self._law = law
        self._hand = hand
        self._input_force = input_force
        self._slave = slave
        self._rig = rig
        # what one phase hands the next within a tick (read -> update -> write)
        self._read_k = -1
        self._fext = self._zero = [0.0] * 6
        self._sensed: tuple | None = None
        self._command: tuple | None = None
        self.dt_s = float(master.dt_s)
        self.axes = tuple(law.axes) if axes is None else tuple(axes)
        self.signals = TickSignals()
        """Every signal of the last tick (:class:`TickSignals`)."""
        self.k = 0
        """Ticks since the last reset."""
        self.record: RunRecord | None = None
        """Where ticks are recorded (None: not recording)."""
        self._x0 = [0.0] * 6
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
        """Master, slave, law, hand and input at rest; the slave's reference point latched; an
        open period (a :meth:`read` without its :meth:`write`) dropped."""
        m = self._master
        m.reset()
        if self._slave is not None:
            self._slave.reset()
        self._law.reset()
        if self._rig is not None:
            self._rig.reset()
        if self._hand is not None:
            self._hand.reset()
        if self._input_force is not None:
            self._input_force.reset()
        m.sense()
        self._x0 = list(m.pos_l)
        self.k = 0
        self._read_k = -1
        self._sensed = self._command = None
        self.invalid_samples = 0
        self.signals.array[:] = np.nan

    @property
    def x0(self) -> list:
        """Master pose the slave's reference is measured from [m, rad]."""
        return self._x0

    def rebase(self, x0: list) -> None:
        """Set the master pose the slave's reference is measured from (a re-index after a pause)."""
        self._x0 = [float(v) for v in x0]

    # ------------------------------------------------------------------ the parts
    @property
    def master(self) -> MasterSide:
        """The master (``MasterSide``); swap it with :meth:`reconfigure`."""
        return self._master

    @property
    def law(self) -> ForceLaw:
        """The force law (``ForceLaw``); swap it with :meth:`reconfigure`."""
        return self._law

    @property
    def hand(self) -> Hand | None:
        """The simulated hand on the grip (None: none, or the device's own)."""
        return self._hand

    @property
    def input_force(self) -> InputForce | None:
        """The experiment's input force F_ext (None: zero)."""
        return self._input_force

    @property
    def slave(self) -> SlaveSide | None:
        """The slave side (None: no slave, F_rm = 0)."""
        return self._slave

    @property
    def rig(self):
        """The realism stage between master and law (``haptic.rig.RigStage``; None: the ideal loop)."""
        return self._rig

    def reconfigure(self, *, master=_KEEP, law=_KEEP, hand=_KEEP, input_force=_KEEP, slave=_KEEP,
                    rig=_KEEP) -> None:
        """Swap some of the loop's parts, between two ticks; the parts not named are kept.

        This is the one way to change a running loop's parts (they are read-only properties), so
        that every swap is validated as in ``__init__`` and none lands in the middle of a period:
        it is refused between a :meth:`read` and its :meth:`write` (``RuntimeError``), and it
        takes effect at the next :meth:`read`. ``None`` removes a part that may be absent
        (hand, input_force, slave, rig).

        Nothing is reset: the tick count ``k``, the slave's reference point ``x0``, the record, the
        published signals, the invalid-sample count and every part's own state are kept, and a new
        part is used as it comes (build it at rest, or call :meth:`reset` after the swap for a
        fresh start, as a reconnect does). A new law is not reset either: a force law built for the
        swap starts from rest, and the loop's record axes stay those of the first law.

        Raises:
            ValueError: a hand on a device master (its grip is pushed by the device's own hand), or
                a master or law with another control period than the loop's.
            RuntimeError: called inside a period (after :meth:`read`, before :meth:`write`).
        """
        if self._read_k == self.k:
            raise RuntimeError("ControlLoop.reconfigure inside a period (after read(), before write())")
        new_master = self._master if master is _KEEP else master
        new_hand = self._hand if hand is _KEEP else hand
        if new_hand is not None and not new_master.simulated:
            raise ValueError("a device's grip is pushed by the device's own hand: pass hand=None")
        if master is not _KEEP and abs(float(master.dt_s) - self.dt_s) > 1e-12:
            raise ValueError(f"the new master's period {master.dt_s} s != the loop's {self.dt_s} s")
        if law is not _KEEP:
            if law is None:
                raise ValueError("a loop needs a force law (ForceLaw(mode='none') turns the motors off)")
            dt = getattr(law, "dt_s", None)
            if dt is not None and abs(float(dt) - self.dt_s) > 1e-12:
                raise ValueError(f"the new law's period {dt} s != the loop's {self.dt_s} s")
            self._law = law
        if master is not _KEEP:
            self._master = master
        if hand is not _KEEP:
            self._hand = hand
        if input_force is not _KEEP:
            self._input_force = input_force
        if slave is not _KEEP:
            self._slave = slave
        if rig is not _KEEP:
            self._rig = rig

    # ------------------------------------------------------------------ the tick: read, update, write
    def tick(self) -> bool:
        """One control period: :meth:`read`, :meth:`update`, :meth:`write` (module docstring);
        returns whether the master sample was valid."""
        valid = self.read()
        self.update()
        self.write()
        return valid

    def read(self) -> bool:
        """Phase 1, the rig's sensing stage: sample the master (``x_m[k]``, ``v[k]``, ``F_o[k]``),
        the input force ``F_ext[k]``, the slave's force back ``F_rm[k]``, and what the law reads of
        them through the rig (encoder steps, the F/T sensor). Returns whether the sample was valid;
        an invalid one skips the slave and the rig (nothing new is commanded this period)."""
        m = self._master
        k = self.k
        self._read_k = k
        valid = m.sense()
        inp = self._input_force
        fext = inp.value_l(k) if inp is not None else self._zero
        if not valid:
            self._sensed = None
            self._fext = fext
            return False
        x, v, fo = m.pos_l, m.vel_l, m.wrench_l
        slave = self._slave
        frm = slave.force_to_master() if slave is not None else self._zero
        rig = self._rig
        if rig is None:
            self._sensed = (x, v, fo, frm, fext, x, fo)
        else:  # what a real rig's law reads: encoder steps, the F/T sensor
            xl, fol = rig.sense(x, fo)
            self._sensed = (x, v, fo, frm, fext, xl, fol)
        return True

    def update(self) -> None:
        """Phase 2, the blocks: the force law on what :meth:`read` sensed (``F_mot``), the master ->
        slave scaling command (``x_s,ref`` from the law's view of the pose) and the simulated hand's
        grip wrench for the next period. Nothing after an invalid sample."""
        sensed = self._sensed
        if sensed is None:
            return
        x, v, fo, frm, fext, xl, fol = sensed
        fmot = self._law.step(fol, frm, fext, xl)
        slave = self._slave
        if slave is not None:
            x0 = self._x0
            xref = slave.command([xl[0] - x0[0], xl[1] - x0[1], xl[2] - x0[2], xl[3] - x0[3], xl[4] - x0[4],
                                  xl[5] - x0[5]])
        else:
            xref = _NAN6
        hand = self._hand
        self._command = (x, v, fo, frm, fext, fmot, xref, hand.step_l(x, v) if hand is not None else None)

    def write(self) -> None:
        """Phase 3: actuate (through the rig's delay line and amplifier), advance the master and the
        slave one period, publish the tick's signals and record them; the tick's sample is then
        ``k + 1``. After an invalid sample: advance only and publish NaN (never zeros) as data."""
        m = self._master
        slave = self._slave
        k = self.k
        command = self._command
        if command is None:
            if self._read_k != k:
                raise RuntimeError("ControlLoop.write() without read(): no sample this period")
            if self._sensed is not None:
                raise RuntimeError("ControlLoop.write() after read() without update(): no command")
            # No trustworthy pose: command nothing new (a device's TTL zeroes the force and its
            # safety layer latches the fault); publish NaN, never zeros, as data.
            self.invalid_samples += 1
            m.advance()
            if slave is not None:
                slave.advance()
            # what the actuators did meanwhile (a device: zero once faulted)
            self.signals._src = (_NAN6,) * _FACT + (m.applied(),) + (_NAN6,) * (_FEXT - _FACT - 1) + \
                (self._fext, _NAN6, _INVALID6)
            self.k = k + 1
            if self.record is not None:
                self._record(self.signals._src)
            return
        x, v, fo, frm, fext, fmot, xref, grip = command
        self._command = None  # consumed: a write without the next read and update refuses
        rig = self._rig
        m.actuate(fmot if rig is None else rig.actuate(fmot), grip)
        m.advance()
        if slave is not None:
            slave.advance()
        # publish: references to this tick's lists, which nothing changes before the next tick
        # (TickSignals fills its array from them when read; a record packs them itself)
        law = self._law
        flags = law.flags
        if slave is not None:
            xs, fr = slave.pos_l, slave.f_r_l
            if slave.clamped_position or slave.clamped_force:
                extra = (FLAG_SLAVE_CLAMP if slave.clamped_position else 0.0) + \
                        (FLAG_FORCE_CLAMP if slave.clamped_force else 0.0)
                flags = [f + extra for f in flags]
        else:
            xs = fr = _NAN6
        hand = self._hand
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
        faulted = getattr(self._master, "faulted", None) if stop_on_fault else None
        tick = self.tick
        t0 = time.perf_counter()
        try:
            if faulted is None:
                for _ in range(n_ticks):
                    tick()
            else:
                m = self._master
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
        if self._slave is not None:
            rec.slave_clamps = self._slave.clamps
            rec.force_clamps = self._slave.force_clamps
        rec.invalid_samples = self.invalid_samples
        return rec
