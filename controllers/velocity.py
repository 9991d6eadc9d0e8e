"""Velocity from encoder-like position samples (Sect. 4.2, Eq. 40).

``v_raw[k] = (x[k] - x[k-1]) / Ts`` (numerical differentiation of the incremental position
signal), then ``stages`` first-order ZOH low-passes ``1/(T_v s + 1)`` in series, each strictly
proper (one sample of delay), as Appendix A's ``filter3disc = 0.9817/(z - 0.01832)``.
"""

from __future__ import annotations

import numpy as np

from controllers._checks import check_positive
from controllers.filters import zoh_first_order

__all__ = ["EncoderVelocity", "quantize"]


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
    """

    __slots__ = ("dt_s", "b", "a", "stages", "n_axes", "_x_prev", "_started", "_y", "_u")

    def __init__(self, dt_s: float, filter_tau_s: float, stages: int = 1, n_axes: int = 1) -> None:
        check_positive("dt_s", dt_s)
        if stages < 1:
            raise ValueError(f"stages must be >= 1, got {stages!r}")
        self.dt_s = dt_s
        self.b, self.a = zoh_first_order(filter_tau_s, dt_s)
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
            self._u[i] = u
            u = y
        return u
