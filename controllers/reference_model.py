"""The reference model the compensated master must follow (Eq. 1, Eq. 41, Table 2).

``m_hat dv_hat/dt = F_in - nu_hat v_hat``, i.e. ``V/F = b2/(s + a22)`` with b2 = 1/m_hat and
a22 = nu_hat/m_hat. The paper's 20/(s+8) sampled by ZOH at Ts = 0.4 ms is
``0.0079872/(z - 0.9968051)``; the paper prints ``z + 0.9968`` (Eq. 41), a sign typo: that pole
alternates the sign of the output every sample and has a DC gain of 0.004 instead of 2.5 m/s/N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers._checks import check_positive

__all__ = ["ReferenceModelParams", "ReferenceModel", "reference_model_coefficients"]


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceModelParams:
    """Light virtual dynamics the compensated device must follow (Eq. 1, Table 2).

    ``m_hat dv_hat/dt = F_in - damping * v_hat``; translational default 20/(s+8):
    m_hat = 1/20 = 0.05 kg, damping = 8/20 = 0.4 N s/m, DC gain 2.5 m/s per N.
    """

    mass_kg: float = 0.05
    """Reference mass m_hat = 1/b_hat2 [kg] (Table 2: b_hat2 = 20)."""
    damping_n_s_per_m: float = 0.4
    """Reference damping a_hat22/b_hat2 [N s/m] (Table 2: a_hat22 = 8)."""

    def __post_init__(self) -> None:
        check_positive("reference mass_kg", self.mass_kg)
        check_positive("reference damping_n_s_per_m", self.damping_n_s_per_m, allow_zero=True)

    @property
    def pole_1_per_s(self) -> float:
        """Continuous pole magnitude a_hat22 = damping/mass [1/s] (8 for Eq. 1)."""
        return self.damping_n_s_per_m / self.mass_kg

    @property
    def gain_1_per_kg(self) -> float:
        """Input gain b_hat2 = 1/mass [1/kg] (20 for Eq. 1)."""
        return 1.0 / self.mass_kg

    @property
    def dc_gain_m_per_s_per_n(self) -> float:
        """Steady velocity per unit force [m/s/N] (2.5 for Eq. 1)."""
        return 1.0 / self.damping_n_s_per_m if self.damping_n_s_per_m > 0 else math.inf



def reference_model_coefficients(params: ReferenceModelParams, dt_s: float) -> tuple[float, float]:
    """ZOH coefficients ``(b, a)`` of ``v_hat[k] = a v_hat[k-1] + b F_in[k-1]`` (Eq. 41 corrected)."""
    check_positive("dt_s", dt_s)
    pole = params.pole_1_per_s
    if pole == 0.0:  # pure integrator 1/(m s)
        return dt_s / params.mass_kg, 1.0
    a = math.exp(-pole * dt_s)
    return params.gain_1_per_kg * (1.0 - a) / pole, a


class ReferenceModel:
    """Discrete reference model over ``n_axes`` axes (Eq. 41 with the corrected pole).

    Args:
        params: one ``ReferenceModelParams`` or a sequence of ``n_axes`` of them.
        dt_s: sampling period [s].
        n_axes: number of axes.
    """

    __slots__ = ("b", "a", "n_axes", "_v", "_f")

    def __init__(self, params, dt_s: float, n_axes: int = 1) -> None:
        plist = list(params) if isinstance(params, (list, tuple)) else [params] * n_axes
        if len(plist) != n_axes:
            raise ValueError(f"expected {n_axes} reference-model parameter sets, got {len(plist)}")
        coeffs = [reference_model_coefficients(p, dt_s) for p in plist]
        self.b = np.array([c[0] for c in coeffs])
        self.a = np.array([c[1] for c in coeffs])
        self.n_axes = n_axes
        self._v = np.zeros(n_axes)
        self._f = np.zeros(n_axes)

    def reset(self) -> None:
        """Return to rest (zero velocity, zero stored input)."""
        self._v[:] = 0.0
        self._f[:] = 0.0

    @property
    def velocity(self) -> np.ndarray:
        """Current reference velocity v_hat[k], shape (n_axes,) [m/s or rad/s]."""
        return self._v

    def step(self, force_in_n: np.ndarray | float) -> np.ndarray:
        """Advance one sample; ``force_in_n`` is F_in[k] (stored for the next sample).

        Returns:
            v_hat[k] (depends on F_in up to k-1), shape (n_axes,).
        """
        v = self._v
        v *= self.a
        v += self.b * self._f
        self._f[:] = force_in_n
        return v
