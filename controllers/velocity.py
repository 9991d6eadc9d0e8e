"""Velocity from encoder-like position samples (Sect. 4.2, Eq. 40).

``v_raw[k] = (x[k] - x[k-1]) / Ts`` (numerical differentiation of the incremental position
signal), then ``stages`` first-order low-passes ``1/(T_v s + 1)`` in series. Their discretisation
(``form``, see ``VELOCITY_FILTER_FORMS``):

``strictly_proper`` (default)
    ``y[k] = a y[k-1] + b u[k-1]``, Appendix A's ``filter3disc = 0.9817/(z - 0.01832)`` as a
    difference equation: the ZOH of the filter, one sample of delay per stage.
``feedthrough``
    ``y[k] = a y[k-1] + b u[k]``, the same pole and gain, ``b z/(z - a)``: what a discrete block
    fed by a continuous (or same-sample) signal computes when it is evaluated after its input in
    the same sample (Simulink's Discrete Filter / a "y = a y + (1-a) u" line of C code). No
    sample delay; with T_v = 0.1 ms (a = 0.018) it is almost a pass-through.
``tustin``
    bilinear transform ``y[k] = c y[k-1] + d (u[k] + u[k-1])``, ``c = (2T - Ts)/(2T + Ts)``,
    ``d = Ts/(2T + Ts)``; half a sample of delay, and for T_v < Ts/2 a negative pole (c = -1/3 at
    the paper's 0.1 ms / 0.4 ms) that rings at Nyquist.

Which one reproduces the paper's pulses is measured in docs/paper-errata.md (erratum 13).
"""

from __future__ import annotations

import numpy as np

from controllers._checks import check_positive
from controllers.filters import zoh_first_order

__all__ = ["EncoderVelocity", "VELOCITY_FILTER_FORMS", "velocity_filter_coefficients", "quantize"]

#: Discretisations of the velocity low-pass (module docstring).
VELOCITY_FILTER_FORMS: tuple[str, ...] = ("strictly_proper", "feedthrough", "tustin")


def velocity_filter_coefficients(tau_s: float, dt_s: float, form: str = "strictly_proper") -> tuple[float, float, float]:
    """``(a, b_now, b_prev)`` of ``y[k] = a y[k-1] + b_now u[k] + b_prev u[k-1]`` for ``1/(tau s + 1)``.

    Args:
        tau_s: time constant [s], > 0.
        dt_s: sampling period [s], > 0.
        form: one of ``VELOCITY_FILTER_FORMS``.

    Raises:
        ValueError: unknown form (named) or non-positive times.
    """
    if form == "tustin":
        check_positive("tau_s", tau_s)
        check_positive("dt_s", dt_s)
        d = dt_s / (2.0 * tau_s + dt_s)
        return (2.0 * tau_s - dt_s) / (2.0 * tau_s + dt_s), d, d
    b, a = zoh_first_order(tau_s, dt_s)
    if form == "strictly_proper":
        return a, 0.0, b
    if form == "feedthrough":
        return a, b, 0.0
    raise ValueError(f"unknown velocity filter form {form!r}; choose one of {', '.join(VELOCITY_FILTER_FORMS)}")


def quantize(pos: np.ndarray | float, resolution: float) -> np.ndarray | float:
    """Round a position to an encoder grid of ``resolution`` (0 disables quantisation)."""
    if resolution <= 0.0:
        return pos
    return np.round(np.asarray(pos) / resolution) * resolution


class EncoderVelocity:
    """Filtered finite-difference velocity over ``n_axes`` channels.

    Args:
        dt_s: sampling period [s].
        filter_tau_s: velocity filter time constant T_v [s] (Table 2: 1e-4 s).
        stages: number of identical filters in series (>= 1).
        n_axes: number of channels.
        form: discretisation of each stage (module docstring); the default is the historical one.
    """

    __slots__ = ("dt_s", "b", "a", "b_now", "form", "stages", "n_axes", "_x_prev", "_started", "_y", "_u")

    def __init__(self, dt_s: float, filter_tau_s: float, stages: int = 1, n_axes: int = 1,
                 form: str = "strictly_proper") -> None:
        check_positive("dt_s", dt_s)
        if stages < 1:
            raise ValueError(f"stages must be >= 1, got {stages!r}")
        self.dt_s = dt_s
        self.a, self.b_now, self.b = velocity_filter_coefficients(filter_tau_s, dt_s, form)
        self.form = form
        self.stages = stages
        self.n_axes = n_axes
        self._x_prev = np.zeros(n_axes)
        self._started = False
        self._y = np.zeros((stages, n_axes))
        self._u = np.zeros((stages, n_axes))

    def reset(self) -> None:
        """Forget the previous position and zero the filters."""
        self._started = False
        self._y[:] = 0.0
        self._u[:] = 0.0

    def step(self, pos: np.ndarray | float) -> np.ndarray:
        """Take position x[k] (shape (n_axes,)) and return the filtered velocity estimate."""
        if not self._started:
            self._x_prev[:] = pos
            self._started = True
        raw = (np.asarray(pos, dtype=np.float64) - self._x_prev) / self.dt_s
        self._x_prev[:] = pos
        u = raw
        for i in range(self.stages):
            y = self._y[i]
            y *= self.a
            y += self.b * self._u[i]
            if self.b_now != 0.0:
                y += self.b_now * u
            self._u[i] = u
            u = y
        return u
