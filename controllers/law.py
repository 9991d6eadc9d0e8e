"""An object around rows of the one force-law kernel (``controllers.law_kernel``), for callers that
want ``reset`` / ``step`` and named fields rather than arrays: the conformance check's
compensator, the bench's compensator lines, tests. It holds the ``coef`` / ``state`` / ``out``
arrays and calls a ``law_step``; it has no maths of its own (the twins this replaces,
``AxisModelFollowing``, ``ModelFollowingCompensator``, ``SlidingModeCompensator`` and
``PDForceController``, each had a copy).

``step=`` picks the form: the interpreted ``controllers.law_kernel.law_step`` (default, here in
the numpy-only layer) or the compiled ``haptic.kernels.law_step`` (what ``haptic`` passes).
"""

from __future__ import annotations

import numpy as np

from controllers import law_kernel as lk
from controllers._checks import check_positive

__all__ = ["KernelLaw"]


def _per_axis(value, n: int, what: str) -> list:
    items = list(value) if isinstance(value, (list, tuple)) else [value] * n
    if len(items) != n:
        raise ValueError(f"expected {n} {what} parameter sets, got {len(items)}")
    return items


class KernelLaw:
    """``n`` axes of the force law as one kernel's rows.

    Args:
        coef: (n, N_COEF) coefficient rows (``law_kernel.coefficients``).
        mode: ``law_kernel.MODE_*`` the rows were built for.
        step: the ``law_step`` to call (interpreted by default).
    """

    def __init__(self, coef, mode: int, *, step=lk.law_step) -> None:
        self.coef = np.ascontiguousarray(np.atleast_2d(np.asarray(coef, dtype=np.float64)))
        self.n_axes = n = self.coef.shape[0]
        self.mode = int(mode)
        self._step = step
        self.state = lk.rest_state(self.coef)
        """(n, N_STATE) state rows; ``law_kernel.S_*`` name the columns."""
        self.inp = np.zeros((lk.N_IN, n))
        self.out = np.zeros((lk.N_OUT, n))
        """(N_OUT, n): the last step's outputs; ``law_kernel.OUT_FIELDS`` name the rows."""
        self._axes = np.arange(n, dtype=np.int64)

    @classmethod
    def from_params(cls, pd, compensator, reference, dt_s: float, mode: int, n_axes: int = 1, *,
                    step=lk.law_step) -> "KernelLaw":
        """PD + compensator + motor command of ``mode`` on ``n_axes`` axes (one parameter set for
        all or one per axis), each axis choosing its own PD branch."""
        check_positive("dt_s", dt_s)
        rows = zip(_per_axis(pd, n_axes, "PD"), _per_axis(compensator, n_axes, "compensator"),
                   _per_axis(reference, n_axes, "reference-model"))
        return cls(np.array([lk.coefficients(p, c, r, dt_s, mode) for p, c, r in rows]), mode, step=step)

    @classmethod
    def compensator(cls, compensator, reference, dt_s: float, n_axes: int = 1, *, step=lk.law_step) -> "KernelLaw":
        """The model-following compensator alone (Fig. 7/8): :meth:`step_compensator` maps
        ``(F_in, x)`` to ``F_sys = F_in + F_comp``. It is the kernel with a zero PD and F_in fed as
        the input force: ``F_in = 0 * 0 + 0 + F_ext`` is F_ext exactly."""
        from controllers.pd import PDParams

        return cls.from_params(PDParams(kp=0.0), compensator, reference, dt_s, lk.MODE_PD_SM, n_axes, step=step)

    def reset(self) -> None:
        """Every row at rest (``law_kernel.rest_state``)."""
        self.state[...] = lk.rest_state(self.coef)
        self.out[...] = 0.0

    def step(self, f_o, f_rm, f_ext, x) -> np.ndarray:
        """One period of every axis (scalars or (n,) each); returns :attr:`out`."""
        inp = self.inp
        inp[lk.I_F_O] = f_o
        inp[lk.I_F_RM] = f_rm
        inp[lk.I_F_EXT] = f_ext
        inp[lk.I_X] = x
        self._step(self.coef, self.state, self._axes, inp, self.mode, self.out)
        return self.out

    def step_compensator(self, force_in_n, pos) -> np.ndarray:
        """One sample of a :meth:`compensator`: F_in[k] and x[k] -> F_sys[k] ((n,) view of :attr:`out`)."""
        return self.step(0.0, 0.0, force_in_n, pos)[lk.O_F_SYS]

    def output(self, name: str) -> np.ndarray:
        """The last step's ``name`` (one of ``law_kernel.OUT_FIELDS``), (n,) view."""
        return self.out[lk.OUT_FIELDS.index(name)]

    def get(self, name: str) -> np.ndarray:
        """State field ``name`` (one of ``law_kernel.STATE_FIELDS``) of every axis, (n,) view."""
        return self.state[:, lk.STATE_FIELDS.index(name)]

    def set(self, name: str, value) -> None:
        """Write state field ``name`` of every axis (a scalar or (n,))."""
        self.state[:, lk.STATE_FIELDS.index(name)] = value

    # the per-axis operations the safety net and the device loop use (``haptic.force_law.ForceLaw``)
    def align(self, axis: int = 0) -> None:
        """Bumpless re-entry of ``axis`` (``law_kernel.align``)."""
        lk.align(self.coef[axis], self.state[axis])

    def applied(self, f_sys: float, axis: int = 0) -> None:
        """The mechanism input really commanded on ``axis``: a velocity observer predicts from it."""
        if self.coef[axis, lk.C_OBS] != 0.0:
            self.state[axis, lk.S_OH] = float(f_sys)

    def elapsed(self, periods: int, axis: int = 0) -> None:
        """The next sample of ``axis`` comes ``periods`` sampling periods after the last one."""
        lk.elapsed(self.state[axis], periods)

    @property
    def f_sys(self) -> np.ndarray:
        """Mechanism input F_sys of the last step, (n,)."""
        return self.out[lk.O_F_SYS]

    @property
    def f_comp(self) -> np.ndarray:
        """Compensation force F_comp of the last step, (n,)."""
        return self.out[lk.O_F_COMP]

    @property
    def v_meas(self) -> np.ndarray:
        """Velocity estimate of the last step, (n,)."""
        return self.out[lk.O_V_MEAS]

    @property
    def v_ref(self) -> np.ndarray:
        """Reference velocity v_hat of the last step, (n,)."""
        return self.out[lk.O_V_HAT]

    @property
    def s(self) -> np.ndarray:
        """Sliding variable of the last step, (n,)."""
        return self.out[lk.O_S]

    @property
    def sliding(self) -> np.ndarray:
        """Sliding flag of the last step (1.0 / 0.0), (n,)."""
        return self.out[lk.O_SLIDING]
