"""Batched simulation: N bilateral configurations of the spine stepped together.

:class:`BatchLoop` takes N ``haptic.bilateral.BilateralLoop`` objects -- each a whole
configuration: its own ``MasterSim`` (own ``MjModel``: plant parameters, mass offsets), its own
hand and path, its own force law -- and runs them in lockstep. Per tick it does what
``haptic.loop.ControlLoop.tick`` does, in the same order, with the arithmetic vectorised over
``(N, 6)``:

1. read the N masters (pose, velocity, grip F/T in the world frame) from state arrays;
2. free-space slave: ``F_rm = 0`` (the single loop's idle path returns exactly zero);
3. the force law: **one** call of the compiled ``controllers.law_kernel.law_step``
   (``haptic.kernels``) over the ``6 N`` axes, each environment's own six coefficient rows (its
   ``ForceLaw.coef``): PD, compensator of any variant, the mode's motor command -- the very
   function the single loop's ``ForceLaw`` calls for its six;
4. the slave's position scaling and its safety limiter (per 3-vector group, as
   ``haptic.scaling.SafetyLimiter.step``);
5. the hand (``haptic.operator.Operator.step_l``);
6. motor offset and clipping, the Stribeck friction level of the period (``MasterSim``'s own
   compiled ``actuate_rows`` / ``stribeck_rows`` over N rows), then the physics.

The physics stays MuJoCo's own and per environment: each environment's ``mj_step(model, data,
n_substeps)`` on its own ``MjData``, exactly the calls the single loop makes, inside one loop that
writes the inputs and copies the state out. That loop is compiled (``haptic.mj_native``: the C
``mj_step`` called from numba through the buffers' addresses, about 2.5 us per environment and
tick less than through the bindings; ``native=False`` or a mujoco without its library file keeps
the Python loop, same numbers). With ``threads > 1`` chunks of environments are stepped on a
thread pool (both loops release the GIL). ``mujoco.rollout`` is not used: it
restarts every call from a state vector with a zeroed (or supplied) solver warm start that it does
not hand back, so a closed loop through it would not be the single loop's trajectory; identical
numbers need identical calls.

Same numbers: the force law is the single loop's own compiled function, and every other
operation is the single loop's IEEE operation in its order. ``tests/test_batch.py`` checks a
batch of different configurations against ``ControlLoop`` runs of each, signal by signal, bit for
bit.

Scope (anything else raises ``ValueError`` naming it): ``MasterSim`` masters with the
``stiction`` or ``none`` friction law and the grip sensor on, a slave in free space with linear
position scaling, an ``Operator`` hand, no input force, one force-law mode for the whole batch
(``haptic.sweep`` groups its points by :func:`batch_key`; variants and filters may differ), and no
realism model (``haptic.rig``). The runtime safety net (``controllers.net_kernel``) runs where the
loops carry one (all of them or none): the force law is then ``law_net_step`` over each loop's own
net rows, as ``ForceLaw`` runs it. A sweep builds its loops without it (``haptic.sweep.build_params``:
a sweep measures the law itself, as ``table1 --no-net`` does).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import mujoco
import numpy as np

from controllers import law_kernel as _lk
from controllers import net_kernel as _nk
from haptic import mj_native
from haptic.kernels import first_call, law_net_step, law_step, warm_up
from haptic.loop import FLAG_SLAVE_CLAMP, MODES, SIGNALS, RunRecord
from haptic.master import actuate_rows_compiled, stribeck_rows_compiled
from haptic.operator import BatchOperator
from haptic.scaling import BatchSafetyLimiter

__all__ = ["BatchLoop", "batch_key"]

def batch_key(loop) -> tuple:
    """What must be equal for two loops to share one :class:`BatchLoop`: force-law mode, friction
    law and period. Variants, velocity filters and observers differ freely: they are per-axis rows
    of the one kernel's coefficients."""
    return (loop.law.mode, loop.master.friction, round(loop.dt_s * 1e12))


def _check(loops) -> None:
    from haptic.master import MasterSim
    from haptic.operator import Operator

    if not loops:
        raise ValueError("a batch needs at least one loop")
    key0 = batch_key(loops[0])
    for i, lp in enumerate(loops):
        what = f"batch loop {i}"
        if not isinstance(lp.master, MasterSim):
            raise ValueError(f"{what}: the master must be a MasterSim, got {type(lp.master).__name__}")
        if getattr(lp, "rig", None) is not None:
            raise ValueError(f"{what}: a realism model (rig {lp.rig.rig.name!r}) is not batched: run it through "
                             "the single loop (haptic table1 --rig)")
        if lp.master.friction not in ("stiction", "none"):
            raise ValueError(f"{what}: friction law {lp.master.friction!r} is not batched (stiction or none)")
        if not lp.master.use_grip_sensor:
            raise ValueError(f"{what}: the grip sensor must be on")
        if not isinstance(lp.hand, Operator):
            raise ValueError(f"{what}: the hand must be an Operator, got {type(lp.hand).__name__}")
        if lp.input_force is not None:
            raise ValueError(f"{what}: an input force is not batched")
        sl = lp.slave
        if sl is None or sl.own_physics or sl.environment.enabled:
            raise ValueError(f"{what}: the slave must share the master's scene and be in free space")
        if not sl.layout["position_linear"]:
            raise ValueError(f"{what}: only linear position scaling is batched")
        if tuple(lp.law.axes) != tuple(range(6)):
            raise ValueError(f"{what}: the force law must run on all six axes, got {lp.law.axes}")
        if batch_key(lp) != key0:
            raise ValueError(f"{what}: mode/friction law/period {batch_key(lp)} differ from "
                             f"loop 0's {key0}; group loops with haptic.batch.batch_key")


class BatchLoop:
    """N bilateral loops stepped together (module docstring).

    Args:
        loops: the configurations (``BilateralLoop``-like: ``master``, ``law``, ``hand``,
            ``slave``); they are reset by :meth:`reset` and their MuJoCo data is stepped.
        threads: physics threads (1: the calling thread only).
        native: step the physics from compiled code (``haptic.mj_native``: the C ``mj_step``
            without the bindings' per-call cost, same numbers) where the library allows it; False:
            through the Python bindings.
    """

    def __init__(self, loops: Sequence, *, threads: int = 1, native: bool = True) -> None:
        loops = list(loops)
        _check(loops)
        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be an int >= 1, got {threads!r}")
        self.loops = loops
        self.n = n = len(loops)
        self.threads = threads
        self.dt_s = float(loops[0].dt_s)
        self.mode = loops[0].law.mode
        self._mode = MODES.index(self.mode)
        lay = [lp.master.layout() for lp in loops]
        l0 = lay[0]
        for i, la in enumerate(lay):
            for f in ("qpos_index", "dof_index", "dof_start", "ctrl_start", "site", "ft_force_adr", "ft_torque_adr",
                      "grip_body", "n_substeps"):
                if getattr(la, f) != getattr(l0, f):
                    raise ValueError(f"batch loop {i}: its scene differs from loop 0's ({f})")
        self.models = [lp.master.model for lp in loops]
        self.datas = [lp.master.data for lp in loops]
        self.n_substeps = l0.n_substeps
        m0 = self.models[0]
        self._nq, self._nv, self._nu = m0.nq, m0.nv, m0.nu
        self._qidx = np.array(l0.qpos_index, dtype=np.intp)
        self._didx = np.array(l0.dof_index, dtype=np.intp)
        self._a2d = self._didx - l0.dof_start
        self._a2d_identity = bool((self._a2d == np.arange(6)).all())
        self._c0 = l0.ctrl_start
        s_lay = [lp.slave.layout for lp in loops]
        self._sq0 = s_lay[0]["qpos_start"]
        self._sc0 = s_lay[0]["ctrl_start"]
        for i, sl in enumerate(s_lay):
            if sl["qpos_start"] != self._sq0 or sl["ctrl_start"] != self._sc0:
                raise ValueError(f"batch loop {i}: its slave sits elsewhere in the scene than loop 0's")
        # ---- per-environment views of the MuJoCo buffers (the only per-environment Python per tick)
        fa, ta = l0.ft_force_adr, l0.ft_torque_adr
        self._ft_contiguous = ta == fa + 3
        # inputs written with one mj_setState (ctrl + xfrc_applied), state read with one
        # mj_getState (qpos + qvel): the same values as element-wise copies, in two calls
        S = mujoco.mjtState
        self._spec_in = int(S.mjSTATE_CTRL | S.mjSTATE_XFRC_APPLIED)
        self._spec_out = int(S.mjSTATE_QPOS | S.mjSTATE_QVEL)
        self._n_in = mujoco.mj_stateSize(m0, self._spec_in)
        self._n_out = mujoco.mj_stateSize(m0, self._spec_out)
        self._g0 = self._nu + 6 * l0.grip_body  # the grip's wrench in the input vector
        self._v_ft = [d.sensordata[fa: fa + 6] if self._ft_contiguous else None for d in self.datas]
        self._v_ftf = [d.sensordata[fa: fa + 3] for d in self.datas]
        self._v_ftt = [d.sensordata[ta: ta + 3] for d in self.datas]
        self._v_xmat = [d.site_xmat[l0.site] for d in self.datas]
        self._v_fl = [m.dof_frictionloss[l0.dof_start: l0.dof_start + 6] for m in self.models]
        self._stiction = l0.friction == "stiction"
        self.native = bool(native) and mj_native.available
        """Whether the physics loop runs compiled (``haptic.mj_native``), else through the bindings."""
        self.native_why_not = None if self.native else (mj_native.why_not if native else "native=False")
        """Why the physics loop runs through the bindings (None: it runs compiled)."""
        if self.native:
            try:
                self._ptr = mj_native.address_table(self.models, self.datas, ft_force_adr=fa, ft_torque_adr=ta,
                                                    site=l0.site, dof_start=l0.dof_start)
            except (AttributeError, ValueError) as exc:  # another mujoco: no _address, other buffer layout
                self.native, self.native_why_not = False, f"{type(exc).__name__}: {exc}"
            self._a2d64 = self._a2d.astype(np.int64)
            self._no_flev = np.zeros((0, 6))
        # ---- constants, (N, 6)
        arr = np.array
        self._off = arr([la.offset_n for la in lay])
        self._lim = arr([la.motor_limit for la in lay])
        self._ig = arr([la.inv_gear for la in lay])
        self._gw = arr([la.grip_weight_n for la in lay])
        self._fc = arr([la.coulomb_n for la in lay])
        self._fsv = arr([la.fs_vs2 for la in lay])
        self._vs2 = arr([la.vs2 for la in lay])
        self._flev_buf = np.zeros((n, 6))
        self._pg = arr([sl["position_gain"] for sl in s_lay])
        self._limiter = BatchSafetyLimiter([sl["limiter"] for sl in s_lay])
        # the force law: every loop's own six kernel rows (its law's coefficients), one kernel call
        self._kcoef = np.ascontiguousarray(np.concatenate([lp.law.coef for lp in loops]))
        self._krest = _lk.rest_state(self._kcoef)
        self._kstate = self._krest.copy()
        self._kaxes = np.arange(6 * n, dtype=np.int64)
        self._kin = np.zeros((_lk.N_IN, 6 * n))  # rows f_rm and f_ext stay zero (free space, no input force)
        self._kout = np.zeros((_lk.N_OUT, 6 * n))
        nets = [lp.law.ncoef is not None for lp in loops]
        if any(nets) and not all(nets):
            raise ValueError(f"batch loops {[i for i, x in enumerate(nets) if not x]} run without the safety net and "
                             "others with it: a batch runs it for all or none")
        self.net = all(nets)
        """Whether the batch runs the loops' safety net (their ``ForceLaw.ncoef`` rows)."""
        if self.net:
            self._ncoef = np.ascontiguousarray(np.concatenate([lp.law.ncoef for lp in loops]))
            self._nrest = _nk.net_rest_state(self._ncoef)
            self._nstate = self._nrest.copy()
        warm_up()
        self._hands = BatchOperator([lp.hand for lp in loops])
        self.path_ticks = self._hands.n_ticks.copy()
        """(N,) ticks of each environment's path (a run's default length)."""
        self.n_ticks = self.path_ticks.copy()
        self._pool = ThreadPoolExecutor(threads - 1) if threads > 1 else None
        bounds = np.linspace(0, n, threads + 1).round().astype(int)
        self._chunks = [(int(bounds[j]), int(bounds[j + 1])) for j in range(threads)]
        self.reset()
        if self.native:  # compile or load the physics loop now (an empty range), not in the first tick
            self._flev = np.zeros((n, 6))
            try:
                first_call("physics_chunk", self._physics, 0, 0, dispatcher=mj_native.physics_chunk)
            except Exception as exc:  # noqa: BLE001 - a numba/llvmlite that cannot build it: the bindings' loop
                self.native, self.native_why_not = False, f"{type(exc).__name__}: {exc}"
            self._flev = None

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Stop the physics thread pool (if any)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def reset(self) -> None:
        """Every loop at rest (each loop's own ``reset``), then the batch state read from them."""
        n = self.n
        for lp in self.loops:
            lp.reset()
        self.k = 0
        get = mujoco.mj_getState
        self._st = np.empty((n, self._n_out))
        self._inp = np.empty((n, self._n_in))
        for i, (m, d) in enumerate(zip(self.models, self.datas)):
            get(m, d, self._st[i], self._spec_out)
            get(m, d, self._inp[i], self._spec_in)
        self._qp = self._st[:, : self._nq]
        self._qv = self._st[:, self._nq:]
        self._ctrl = self._inp[:, : self._nu]
        self._grip_in = self._inp[:, self._g0: self._g0 + 6]
        if self._ft_contiguous:
            self._ft = np.array(self._v_ft)
        else:
            self._ft = np.concatenate([np.array(self._v_ftf), np.array(self._v_ftt)], axis=1)
        self._Rf = np.array(self._v_xmat)
        self._R = self._Rf.reshape(n, 3, 3)
        # per environment: its model, data and row views of the batch arrays (no view per tick)
        self._env = [
            (m, d, self._inp[i], self._st[i], self._v_fl[i], self._ft[i], self._v_ft[i], self._Rf[i], self._v_xmat[i])
            for i, (m, d) in enumerate(zip(self.models, self.datas))
        ]
        self._x0 = np.array([lp.x0 for lp in self.loops])
        np.copyto(self._kstate, self._krest)
        if self.net:
            np.copyto(self._nstate, self._nrest)
        self._kout[...] = 0.0
        self._limiter.reset()
        self._hands.reset()
        self.active = np.ones(n, dtype=bool)
        """Environments still stepping (False: finished its path or failed)."""
        self.errors: list[str | None] = [None] * n
        """Per environment: the error that stopped it (the single loop's exception text), or None."""

    # ------------------------------------------------------------------ the batched tick
    def tick(self) -> None:
        """One control period for every active environment (module docstring, steps 1-6)."""
        n, k, dt = self.n, self.k, self.dt_s
        # 1. read the masters
        x = self._qp[:, self._qidx]
        v = self._qv[:, self._didx]
        R = self._R
        ft = self._ft
        f = np.matmul(R, ft[:, 0:3, None])[:, :, 0]
        t = np.matmul(R, ft[:, 3:6, None])[:, :, 0]
        fo = np.empty((n, 6))
        np.subtract(-f, self._gw, out=fo[:, 0:3])
        np.negative(t, out=fo[:, 3:6])
        xs = self._qp[:, self._sq0: self._sq0 + 6]
        # 2. free-space slave: F_rm = 0; 3. force law (haptic.force_law.ForceLaw.step's kernel, all 6N axes)
        kin, kout = self._kin, self._kout
        kin[_lk.I_F_O] = fo.reshape(-1)
        kin[_lk.I_X] = x.reshape(-1)
        if self.net:
            law_net_step(self._kcoef, self._kstate, self._kaxes, kin, self._mode, kout, self._ncoef, self._nstate)
        else:
            law_step(self._kcoef, self._kstate, self._kaxes, kin, self._mode, kout)
        e = fo  # F_e = F_o - F_rm with F_rm = 0: x - 0.0 is x, -0.0 included
        fin = kout[_lk.O_F_IN].reshape(n, 6)
        fmot = kout[_lk.O_F_MOT].reshape(n, 6)
        fsys = kout[_lk.O_F_SYS].reshape(n, 6)
        fcomp = kout[_lk.O_F_COMP].reshape(n, 6)
        mode = self._mode
        # 4. master -> slave: linear scaling, then the limiter (SafetyLimiter.step, batched)
        ynew, hit = self._limiter.step((x - self._x0) * self._pg, self.active)
        # 5. hand (Operator.step_l, batched)
        grip = self._hands.step(k, x, v)
        xd = self._hands.intended(k + 1)
        # 6. actuate (MasterSim.actuate's kernel): offset, clip, gear; the masters' ctrl written after the check
        mot = np.empty((n, 6))
        mctrl = np.empty((n, 6))
        actuate_rows_compiled(np.ascontiguousarray(fmot), self._off, self._lim, self._ig, mot, mctrl)
        chk = fmot.sum() + grip.sum()
        if chk - chk != 0.0:  # a NaN or infinity somewhere (cheaper than isfinite on every tick)
            bad = ~(np.isfinite(fmot).all(axis=1) & np.isfinite(grip).all(axis=1)) & self.active
            for i in np.flatnonzero(bad):
                self.errors[i] = (f"ValueError: force_n must be finite, got {fmot[i].tolist()!r}"
                                  if not np.isfinite(fmot[i]).all()
                                  else f"ValueError: wrench must be finite, got {grip[i].tolist()!r}")
                self.active[i] = False
        ctrl = self._ctrl
        ctrl[:, self._c0: self._c0 + 6] = mctrl
        ctrl[:, self._sc0: self._sc0 + 6] = ynew
        self._grip_in[:] = grip
        # publish (every signal of sample k, before the physics)
        rec = self._rec
        if rec is not None and k < self._rec_len:
            flags = None
            if "flags" in rec:  # the only signal with work of its own: computed when it is kept
                flags = kout[_lk.O_FLAGS].reshape(n, 6)  # sliding 1.0 / 0.0 (zero outside pd_sm), the net's levels
                if hit.any():
                    flags = flags + np.where(hit, FLAG_SLAVE_CLAMP, 0.0)[:, None]
            values = {"f_o": fo, "f_in": fin, "f_rm": 0.0, "f_e": e, "f_comp": fcomp, "f_sys": fsys, "f_mot": fmot,
                      "f_act": mot, "v": v, "v_hat": kout[_lk.O_V_HAT].reshape(n, 6), "s": kout[_lk.O_S].reshape(n, 6), "x_m": x,
                      "x_d": xd, "x_s": xs, "x_s_ref": ynew, "f_r": 0.0, "f_ext": 0.0, "f_hand": grip,
                      "flags": flags}
            for name, buf in rec.items():
                buf[k] = values[name]
        # Stribeck level of the period from the velocity at its start (MasterSim.step)
        if self._stiction:
            flev = self._flev_buf
            stribeck_rows_compiled(v, self._fc, self._fsv, self._vs2, flev)
            self._flev = flev
        self.k = k + 1
        if k + 1 >= self._stop_at:
            self.active &= self.n_ticks > k + 1
        # physics
        if self._pool is None:
            self._physics(0, n)
        else:
            # the calling thread steps the first chunk while the pool steps the others
            futures = [self._pool.submit(self._physics, lo, hi) for lo, hi in self._chunks[1:]]
            self._physics(*self._chunks[0])
            for fu in futures:
                fu.result()

    def _physics(self, lo: int, hi: int) -> None:
        """Write the inputs of environments lo..hi-1, step them one period, read their state."""
        if self.native:
            mj_native.physics_chunk(mj_native.step_fn_address, self._ptr, self.active, lo, hi, self.n_substeps,
                                    self._nu, self._n_in - self._nu, self._nq, self._nv, self._inp,
                                    self._flev if self._stiction else self._no_flev, self._a2d64, self._st,
                                    self._ft, self._Rf)
            return
        step, get, set_ = mujoco.mj_step, mujoco.mj_getState, mujoco.mj_setState
        nsub = self.n_substeps
        spec_in, spec_out = self._spec_in, self._spec_out
        active = self.active.tolist()
        flev = self._flev if self._stiction else None
        ident = self._a2d_identity
        a2d = self._a2d
        for i in range(lo, hi):
            if not active[i]:
                continue
            m, d, inp, st, fl, ft, ft_src, rf, xmat = self._env[i]
            set_(m, d, inp, spec_in)
            if flev is not None:
                if ident:
                    fl[:] = flev[i]
                else:
                    fl[a2d] = flev[i]
            step(m, d, nsub)
            get(m, d, st, spec_out)
            if ft_src is not None:
                ft[:] = ft_src
            else:
                ft[0:3] = self._v_ftf[i]
                ft[3:6] = self._v_ftt[i]
            rf[:] = xmat

    # ------------------------------------------------------------------ runs
    _rec = None
    _rec_len = 0
    _stop_at = 1 << 62
    _flev = None

    def start(self, signals: Sequence[str] = SIGNALS, n_ticks: int | None = None) -> np.ndarray:
        """Reset and prepare to record ``signals`` for each path's length (or ``n_ticks``); then
        call :meth:`tick` (what :meth:`run` does). Returns the (N,) run lengths.
        """
        sig = tuple(signals)
        for s in sig:
            if s not in SIGNALS:
                raise ValueError(f"unknown tick signal {s!r}; signals are {', '.join(SIGNALS)}")
        self.reset()
        lengths = self.path_ticks.copy() if n_ticks is None else np.full(self.n, int(n_ticks))
        self.n_ticks = lengths
        self._stop_at = int(lengths.min())
        self._rec_len = total = int(lengths.max())
        self._rec = {s: np.full((total, self.n, 6), np.nan) for s in sig}  # tick-major: one contiguous write per tick
        return lengths

    def run(self, *, signals: Sequence[str] = SIGNALS, n_ticks: int | None = None) -> list:
        """Reset and run every environment for its path's length (or ``n_ticks``).

        Args:
            signals: which tick signals the records keep (default all; a sweep keeps the four its
                metrics read).
            n_ticks: run this many ticks for every environment instead of each path's length.

        Returns:
            Per environment a ``RunRecord`` (as ``BilateralLoop.run`` returns it) or, where the run
            failed, the exception the single loop raises (``ValueError`` for a non-finite command,
            ``FloatingPointError`` for NaN/inf in the record).
        """
        sig = tuple(signals)
        lengths = self.start(sig, n_ticks)
        total = int(lengths.max())
        done = np.zeros(self.n, dtype=np.int64)
        try:
            with np.errstate(all="ignore"):  # a diverging environment must not flood stderr
                for _ in range(total):
                    was = self.active.copy()
                    self.tick()
                    done += was
                    if not self.active.any():
                        break
        finally:
            rec, self._rec = self._rec, None
            self._stop_at = 1 << 62
        out: list = []
        for i in range(self.n):
            if self.errors[i] is not None:  # "ValueError: ..." as the single loop's actuate raises it
                out.append(ValueError(self.errors[i].partition(": ")[2]))
                continue
            m = int(min(done[i], lengths[i]))
            data = np.stack([rec[s][:m, i] for s in sig], axis=1)
            r = RunRecord(self.dt_s, data, tuple(range(6)), n_ticks=m, signals=sig)
            r.slave_clamps = int(self._limiter.clamps[i])
            checks = [s for s in ("f_o", "x_m") if s in sig]
            if any(not np.isfinite(r.signal(s)).all() for s in checks):
                out.append(FloatingPointError("bilateral run produced NaN/inf (unstable configuration)"))
                continue
            out.append(r)
        return out

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        try:
            self.close()
        except Exception:
            pass

    def __repr__(self) -> str:
        return f"BatchLoop(n={self.n}, mode={self.mode!r}, threads={self.threads})"
