"""PD force controller of the bilateral loop (Fig. 3).

``u[k] = K_p e[k] + K_d (e_f[k] - e_f[k-1]) / Ts`` where ``e_f`` is the force error passed through
an optional first-order ZOH low-pass (derivative filter, time constant ``derivative_tau_s``).
The law itself is the PD part of ``controllers.law_kernel.law_step`` (one definition, run by the
single tick and the batch); this module holds its settings.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers._checks import check_positive

__all__ = ["PDParams"]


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
