"""MuJoCo's own ``mj_step`` called from compiled code: the batch's physics loop without Python.

``haptic.batch.BatchLoop`` steps N environments a period: per environment it writes the inputs
(``ctrl`` and ``xfrc_applied``), the Stribeck friction level of the period (``dof_frictionloss``),
calls ``mj_step`` for the period's substeps, and copies the state, the grip F/T and the site frame
out. Through the Python bindings that is seven calls and three copies per environment and tick,
about 2.6 us against 24 us of physics (``haptic bench --batch 32``). :func:`physics_chunk` does
the same inside one numba function (``nogil``, so the batch's thread pool still steps chunks in
parallel): it reads and writes the MuJoCo buffers through their addresses and calls the C
``mj_step`` of the library the bindings loaded (``libmujoco`` in the ``mujoco`` package, opened
again by ctypes: the dynamic loader hands back the same loaded copy, so globals such as callbacks
are shared).

Same numbers: the bindings' ``mj_step(m, d, nstep)`` is ``nstep`` calls of the C ``mj_step``;
the copies are copies; ``tests/test_batch.py`` checks the batch against single loops bit for bit
with this path on, and against the bindings' path.

Where the library cannot be found or opened (another packaging of mujoco), :data:`available` is
False with the reason in :data:`why_not`, and the batch keeps its Python loop (same numbers,
slower). One difference stays: an ``mju_error`` inside ``mj_step`` (MuJoCo's fatal errors, e.g. an
exhausted arena; not its warnings) is raised as a Python exception by the bindings, while the C
default handler called from here prints it and ends the process. The batch runs offline sweeps of
a fixed scene (no contacts to exhaust the arena); a device loop never runs through here.

Addresses: ``MjModel._address`` / ``MjData._address`` and the addresses of the numpy views of
their buffers, fixed for the objects' lifetime (MuJoCo allocates them once, at make); the caller
keeps the objects alive (``BatchLoop`` holds them).
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["available", "why_not", "step_fn_address", "physics_chunk", "P_QPOS", "P_QVEL", "P_CTRL", "P_XFRC",
           "P_FT_F", "P_FT_T", "P_XMAT", "P_FL", "N_PTR"]

#: Columns of the per-environment address table (:func:`physics_chunk`'s ``ptr``).
P_QPOS, P_QVEL, P_CTRL, P_XFRC, P_FT_F, P_FT_T, P_XMAT, P_FL, P_MODEL, P_DATA = range(10)
N_PTR = 10


def _find_library() -> str:
    import mujoco

    here = os.path.dirname(mujoco.__file__)
    pats = {"win32": ["mujoco*.dll"], "darwin": ["libmujoco*.dylib"]}.get(sys.platform, ["libmujoco.so*"])
    for pat in pats:
        hits = sorted(p for p in glob.glob(os.path.join(here, pat)) if "filament" not in os.path.basename(p))
        if hits:
            return hits[0]
    raise OSError(f"no {' or '.join(pats)} in {here}")


def _open():
    try:
        lib = ctypes.CDLL(_find_library())
        fn = lib.mj_step
        return ctypes.cast(fn, ctypes.c_void_p).value, None
    except (OSError, AttributeError) as exc:
        return None, f"{type(exc).__name__}: {exc}"


step_fn_address, why_not = _open()
"""Address of the C ``mj_step`` (None where it could not be found: :data:`why_not` says why)."""
available = step_fn_address is not None


@intrinsic
def _f64_view_ptr(typingctx, addr):
    """An ``intp`` address as a ``float64*`` (for ``numba.carray``)."""
    sig = types.CPointer(types.float64)(types.intp)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return sig, codegen


@intrinsic
def _call_step(typingctx, fn, m, d):
    """Call ``void fn(const mjModel*, mjData*)`` at address ``fn``."""
    sig = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)])
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, fastmath=False, nogil=True)
def physics_chunk(fn, ptr, active, lo, hi, nsub, nu, n_xfrc, nq, nv, inp, flev, a2d, st, ft, rf):  # pragma: no cover - compiled
    """Step environments ``lo..hi-1`` one control period (``haptic.batch.BatchLoop._physics``).

    Args:
        fn: :data:`step_fn_address`.
        ptr: (N, N_PTR) int64 addresses: qpos, qvel, ctrl, xfrc_applied (float64 arrays of the
            environment's MjData), the grip F/T force and torque in ``sensordata``, the site's
            ``site_xmat`` row, the first of the six axes' ``dof_frictionloss`` (its MjModel), the
            MjModel and the MjData.
        active: (N,) bool; inactive environments are left alone.
        nsub: substeps per period. nu, n_xfrc, nq, nv: sizes of ctrl, xfrc_applied, qpos, qvel.
        inp: (N, nu + n_xfrc) the inputs (``mjSTATE_CTRL | mjSTATE_XFRC_APPLIED`` order).
        flev: (N, 6) the friction level per axis, or a (0, 6) array for none.
        a2d: (6,) each axis' dof offset from the first.
        st: (N, nq + nv) out: qpos then qvel after the period. ft: (N, 6) out: grip force, torque
            (sensor frame). rf: (N, 9) out: the site's rotation matrix.
    """
    set_fl = flev.shape[0] > 0
    for i in range(lo, hi):
        if not active[i]:
            continue
        p = ptr[i]
        ctrl = numba.carray(_f64_view_ptr(p[P_CTRL]), nu)
        for j in range(nu):
            ctrl[j] = inp[i, j]
        xf = numba.carray(_f64_view_ptr(p[P_XFRC]), n_xfrc)
        for j in range(n_xfrc):
            xf[j] = inp[i, nu + j]
        if set_fl:
            fl = numba.carray(_f64_view_ptr(p[P_FL]), 6 + a2d.max())
            for j in range(6):
                fl[a2d[j]] = flev[i, j]
        for _ in range(nsub):
            _call_step(fn, p[P_MODEL], p[P_DATA])
        qp = numba.carray(_f64_view_ptr(p[P_QPOS]), nq)
        for j in range(nq):
            st[i, j] = qp[j]
        qv = numba.carray(_f64_view_ptr(p[P_QVEL]), nv)
        for j in range(nv):
            st[i, nq + j] = qv[j]
        sf = numba.carray(_f64_view_ptr(p[P_FT_F]), 3)
        stq = numba.carray(_f64_view_ptr(p[P_FT_T]), 3)
        for j in range(3):
            ft[i, j] = sf[j]
            ft[i, 3 + j] = stq[j]
        xm = numba.carray(_f64_view_ptr(p[P_XMAT]), 9)
        for j in range(9):
            rf[i, j] = xm[j]


def address_table(models, datas, *, ft_force_adr: int, ft_torque_adr: int, site: int, dof_start: int) -> np.ndarray:
    """The (N, N_PTR) address table of :func:`physics_chunk` for these models and datas."""
    t = np.zeros((len(models), N_PTR), dtype=np.int64)
    for i, (m, d) in enumerate(zip(models, datas)):
        for col, arr in ((P_QPOS, d.qpos), (P_QVEL, d.qvel), (P_CTRL, d.ctrl), (P_XFRC, d.xfrc_applied),
                         (P_FT_F, d.sensordata[ft_force_adr:]), (P_FT_T, d.sensordata[ft_torque_adr:]),
                         (P_XMAT, d.site_xmat[site]), (P_FL, m.dof_frictionloss[dof_start:])):
            if arr.dtype != np.float64 or not arr.flags.c_contiguous:
                raise ValueError(f"environment {i}: a MuJoCo buffer is not contiguous float64")
            t[i, col] = arr.ctypes.data
        t[i, P_MODEL] = m._address
        t[i, P_DATA] = d._address
    return t
