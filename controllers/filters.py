"""First-order discrete low-pass filters designed by zero-order hold (Eq. 40, Appendix A).

A continuous ``K/(tau s + 1)`` sampled with a ZOH at ``dt`` becomes ``b/(z - a)`` with
``a = exp(-dt/tau)`` and ``b = K (1 - a)`` (MATLAB ``c2d`` default, scipy ``cont2discrete``
method ``zoh``). The filter is strictly proper: ``y[k] = a y[k-1] + b u[k-1]``, one sample of
delay, exactly as the paper's Simulink blocks ``filter1disc = 0.3297/(z - 0.6703)`` (T = 1 ms)
and ``filter3disc = 0.9817/(z - 0.01832)`` (T = 0.1 ms) at Ts = 0.4 ms.
"""

from __future__ import annotations

import math

import numpy as np

from controllers._checks import check_positive

__all__ = ["zoh_first_order", "LowPass"]


def zoh_first_order(tau_s: float, dt_s: float, gain: float = 1.0) -> tuple[float, float]:
    """ZOH discretisation of ``gain/(tau_s s + 1)``.

    Args:
        tau_s: time constant [s], > 0.
        dt_s: sampling period [s], > 0.
        gain: DC gain.

    Returns:
        ``(b, a)`` of ``b/(z - a)``: numerator and pole.
    """
    check_positive("tau_s", tau_s)
    check_positive("dt_s", dt_s)
    a = math.exp(-dt_s / tau_s)
    return gain * (1.0 - a), a


class LowPass:
    """Strictly proper first-order low-pass ``y[k] = a y[k-1] + b u[k-1]`` over ``n_axes`` channels.

    ``step(u)`` returns the output for the current sample (which depends on inputs up to the
    previous sample) and stores ``u``.
    """

    __slots__ = ("b", "a", "gain", "n_axes", "_y", "_u")

    def __init__(self, tau_s: float, dt_s: float, n_axes: int = 1, gain: float = 1.0) -> None:
        self.b, self.a = zoh_first_order(tau_s, dt_s, gain)
        self.gain = gain
        self.n_axes = n_axes
        self._y = np.zeros(n_axes)
        self._u = np.zeros(n_axes)

    def reset(self, value: float | np.ndarray = 0.0) -> None:
        """Set the output and the stored input to ``value`` (steady state)."""
        self._y[:] = value
        self._u[:] = value / self.gain if self.gain != 0.0 else 0.0

    def step(self, u: np.ndarray | float) -> np.ndarray:
        """Advance one sample with input ``u`` (shape (n_axes,) or scalar); return y[k]."""
        y = self._y
        y *= self.a
        y += self.b * self._u
        self._u[:] = u
        return y
