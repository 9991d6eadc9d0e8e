"""PD force controller of the bilateral loop (Fig. 3).

``u[k] = K_p e[k] + K_d (e_f[k] - e_f[k-1]) / Ts`` where ``e_f`` is the force error passed through
an optional first-order ZOH low-pass (derivative filter, time constant ``derivative_tau_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers._checks import check_positive
from controllers.filters import zoh_first_order

__all__ = ["PDParams", "PDForceController"]


@dataclass(frozen=True, slots=True, kw_only=True)
class PDParams:
    """Gains of the PD force controller, one axis."""

    kp: float
    """Proportional gain K_p [N/N] (dimensionless force gain)."""
    kd_s: float = 0.0
    """Derivative gain K_d [N s/N]."""
    derivative_tau_s: float = 1.0e-3
    """Low-pass time constant on the error before differentiation [s]."""
    proportional_filter_tau_s: float = 0.0
    """Low-pass time constant on the proportional term, ``K_p LPF(e)`` [s]; 0 (default) is a pure
    gain. With PD + SM the force gain ``1 + K_p`` renders the reference mass ``m_hat/(1 + K_p)``;
    a light mass on the grip damper is a pole at ``(1 + K_p) b_g / m_hat`` (2.5 krad/s for the
    defaults), beyond what a sampled loop can render. Filtering K_p keeps ``m_hat/(1 + K_p)`` over
    the operator's motion band and renders ``m_hat`` above it (``controllers.design``). The filter
    has direct feedthrough, ``y[k] = a y[k-1] + (1 - a) e[k]``."""

    def __post_init__(self) -> None:
        check_positive("kp", self.kp, allow_zero=True)
        check_positive("kd_s", self.kd_s, allow_zero=True)
        check_positive("derivative_tau_s", self.derivative_tau_s)
        check_positive("proportional_filter_tau_s", self.proportional_filter_tau_s, allow_zero=True)


class PDForceController:
    """Vectorised PD on the force error ``e = F_o - alpha_f F_r`` (n_axes,) -> command."""

    __slots__ = ("kp", "kd", "b", "a", "dt_s", "n_axes", "_ef", "_ef_prev", "_e_prev", "_started", "out",
                 "pa", "_pfilt", "_pf")

    def __init__(self, params, dt_s: float, n_axes: int = 1) -> None:
        check_positive("dt_s", dt_s)
        plist = list(params) if isinstance(params, (list, tuple)) else [params] * n_axes
        if len(plist) != n_axes:
            raise ValueError(f"expected {n_axes} PD parameter sets, got {len(plist)}")
        self.kp = np.array([p.kp for p in plist])
        self.kd = np.array([p.kd_s for p in plist])
        coeffs = [zoh_first_order(p.derivative_tau_s, dt_s) for p in plist]
        self.b = np.array([c[0] for c in coeffs])
        self.a = np.array([c[1] for c in coeffs])
        # Proportional low-pass pole per axis; 0 means no filter (y = e exactly).
        self.pa = np.array([math.exp(-dt_s / p.proportional_filter_tau_s) if p.proportional_filter_tau_s > 0 else 0.0
                            for p in plist])
        self._pfilt = bool((self.pa > 0.0).any())
        self._pf = np.zeros(n_axes)
        self.dt_s = dt_s
        self.n_axes = n_axes
        self._ef = np.zeros(n_axes)
        self._ef_prev = np.zeros(n_axes)
        self._e_prev = np.zeros(n_axes)
        self._started = False
        self.out = np.zeros(n_axes)

    def reset(self) -> None:
        """Zero the derivative filter."""
        self._ef[:] = 0.0
        self._ef_prev[:] = 0.0
        self._e_prev[:] = 0.0
        self._pf[:] = 0.0
        self._started = False
        self.out[:] = 0.0

    def step(self, error) -> np.ndarray:
        """Force error (n_axes,) [N] -> PD output (n_axes,) [N]."""
        e = np.asarray(error, dtype=np.float64)
        if not self._started:
            self._ef[:] = e
            self._e_prev[:] = e
            self._ef_prev[:] = e
            self._pf[:] = e
            self._started = True
        self._ef_prev[:] = self._ef
        self._ef *= self.a
        self._ef += self.b * self._e_prev
        self._e_prev[:] = e
        if self._pfilt:
            self._pf *= self.pa
            self._pf += (1.0 - self.pa) * e
            np.multiply(self.kp, self._pf, out=self.out)
        else:
            np.multiply(self.kp, e, out=self.out)
        self.out += self.kd * (self._ef - self._ef_prev) / self.dt_s
        return self.out
