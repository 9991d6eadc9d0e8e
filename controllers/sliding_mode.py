"""Sliding-mode friction compensation (Eqs. 28-30, Figs. 7-8) in several variants.

Sliding variable (Eq. 28): ``s = v - v_hat`` (measured minus reference velocity).
Relay (Eq. 29): ``gamma = Gamma sign(s)``. Mechanism input (Eq. 30): ``F_sys = F_in - gamma``;
the text's ``F_sys = F_in + F_comp`` and Eq. 43 are consistent with it only for
``F_comp = -gamma`` (docs/paper-errata.md), which is the convention used here.

The paper never states the exact structure of Fig. 8 ("filtering as shown in Figure 8 or by
generating an estimated equivalent compensating term [39]"). The variants, all behind one
interface:

``relay``
    ``F_comp[k] = -Gamma sign(s[k])``: the ideal relay of Eqs. 29-30, unfiltered.
``plain``
    ``F_comp = -LPF_relay(Gamma sign(s))``: "relay, then low-pass", bounded by Gamma. With the
    paper's Gamma = 0.5 N it can never exceed the 1.68 N breakaway force, so it cannot be what the
    paper ran (its joystick moves); kept for comparison.
``eqest`` (default)
    Equivalent-control estimator: the low-passed *compensation* is fed back and the relay is added
    on top, ``y[k] = a y[k-1] + b F_comp[k-1]``, ``F_comp[k] = y[k] - Gamma sign(s[k])``. Its
    continuous equivalent is ``-Gamma (1 + 1/(T_f s)) sign(s)``: a PI on sign(s) whose integral part
    tracks the equivalent control (Eq. 17-18) while the relay only corrects "the change in the
    equivalent control signal between two switches" (Sect. 4.2), and F_comp needs "a ramp-up
    time" (Sect. 6). It reproduces the paper's Figs. 10-23; see docs/paper-errata.md.
``boundary``
    ``eqest`` with ``sign(s)`` replaced by ``sat(s/phi)`` (boundary layer phi).
``super_twisting``
    Second-order sliding mode: ``F_comp = -lambda sqrt|s| sign(s) + w``, ``w' = -alpha sign(s)``,
    continuous in F_comp (chattering only through the sampling). Defaults: ``alpha`` equals the
    eqest integrator slope ``Gamma (1 - a)/Ts``, ``lambda = Gamma / sqrt(phi)``.

This module holds the compensator's settings and the per-axis constants they imply; the law
itself (velocity estimate, reference model, ``s``, the variants above, feed-forward, sliding flag)
is written once, per axis with explicit state, in ``controllers.law_kernel`` (translations in N,
rotations in N m), which the single tick and the batch both run compiled (``haptic.kernels``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers._checks import check_finite, check_positive
from controllers.filters import zoh_first_order
from controllers.reference_model import ReferenceModelParams
from controllers.velocity import VELOCITY_FILTER_FORMS

__all__ = [
    "COMPENSATOR_VARIANTS",
    "CompensatorParams",
    "SLIDING_WINDOW_STEPS",
]

#: A step counts as "in sliding mode" when sign(s) changed within this many samples (the state is
#: being held at the surface by switching) -- for ``boundary`` also when |s| <= phi.
SLIDING_WINDOW_STEPS: int = 8

COMPENSATOR_VARIANTS = ("relay", "plain", "eqest", "boundary", "super_twisting", "adaptive", "dob")


@dataclass(frozen=True, slots=True, kw_only=True)
class CompensatorParams:
    """Sliding-mode compensator settings (Eqs. 28-30, Fig. 8), one axis.

    Variants (see ``controllers.sliding_mode``):
        ``relay``: F_comp = -Gamma sign(s) (Eq. 29-30 literally, no filter).
        ``plain``: F_comp = -LPF(Gamma sign(s)) (Fig. 8 read literally: relay, then low-pass).
        ``eqest``: relay plus the low-passed compensation fed back, an equivalent-control estimator
            (reconstruction; the default, see docs/paper-errata.md).
        ``boundary``: ``eqest`` with sign(s) replaced by sat(s/phi).
        ``super_twisting``: second-order sliding mode, chattering-free.
    """

    variant: str = "eqest"
    """One of ``relay``, ``plain``, ``eqest``, ``boundary``, ``super_twisting``."""
    switching_gain_n: float = 0.5
    """Relay amplitude Gamma [N] (Eq. 29). Appendix A ``gamma=0.5`` is used, not Table 2's 0.7:
    Appendix A is the script the simulation ran; both are simulated in docs/paper-errata.md."""
    relay_filter_tau_s: float = 1.0e-3
    """Relay low-pass time constant T_f,relay [s] (Table 2, Appendix A)."""
    velocity_filter_tau_s: float = 1.0e-4
    """Velocity low-pass time constant T_f,vx [s] (Table 2, Appendix A)."""
    boundary_layer_m_per_s: float = 5.0e-3
    """Boundary-layer width phi [m/s] for the ``boundary`` variant."""
    velocity_filter_stages: int = 1
    """Number of identical first-order velocity filters in series (Sect. 4.2 mentions three; one
    reproduces the paper, see docs/paper-errata.md)."""
    super_twisting_gain: float = 0.0
    """Integral gain of the super-twisting law [N/s per sqrt(m/s)]; 0 picks a default from Gamma."""
    model_mass_kg: float = 0.0
    """Plant mass m [kg or kg m^2] of the model feed-forward (0: no feed-forward, the paper's
    model-free law). With it, F_comp gets ``(m - m_hat) dv_hat/dt + (nu - nu_hat) v_hat +
    F_f(v_hat) - F_off`` (the equivalent control of Eq. 18 predicted from the reference model), and
    the sliding-mode part only handles the residual. Required (> 0) by ``dob``."""
    model_damping_n_s_per_m: float = 0.0
    """Plant viscous damping nu [N s/m] of the feed-forward (used when ``model_mass_kg`` > 0)."""
    inertia_feedforward: bool = True
    """Include the linear terms ``(m - m_hat) dv_hat/dt + (nu - nu_hat) v_hat`` in the feed-forward.
    False keeps only friction and offset: the linear terms pass the operator's force to the motor
    at a gain ``m/m_hat`` (up to 53 on Y) with no roll-off, which destabilises the loop through
    the grip (``controllers.design``); ``dob`` still uses m and nu in its observer."""
    model_coulomb_n: float = 0.0
    """Coulomb level F_C [N] of the feed-forward friction model (Eq. 42)."""
    model_stribeck_n: float = 0.0
    """Stribeck excess F_S [N] of the feed-forward friction model (Eq. 42, Lorentzian)."""
    model_stribeck_velocity_m_per_s: float = 2.6e-3
    """Stribeck velocity v_s [m/s] of the feed-forward friction model."""
    model_friction_smoothing_m_per_s: float = 2.6e-3
    """Width of the smooth sign ``tanh(v/width)`` of the feed-forward friction [m/s]: the friction
    feed-forward of a reference velocity that reverses fades in over this band instead of
    jumping by 2 F_C (a step the lagging real axis could not follow)."""
    model_offset_n: float = 0.0
    """Electronics offset F_off [N] the feed-forward cancels (Appendix A, Fig. 9)."""
    adaptation_rate_n_per_m: float = 0.0
    """``adaptive``: gain adaptation rate kappa, ``dGamma/dt = kappa |s| sign(|s| - phi)`` [N/s per
    m/s]; 0 freezes Gamma at ``switching_gain_n``."""
    adaptive_gain_min_n: float = 0.0
    """``adaptive``: lower bound of the adapted Gamma [N]."""
    adaptive_gain_max_n: float = 0.0
    """``adaptive``: upper bound of the adapted Gamma [N] (0: 4 x ``switching_gain_n``)."""
    dob_tau_s: float = 2.0e-3
    """``dob``: time constant of the disturbance observer's Q filter [s]."""
    velocity_filter_form: str = "strictly_proper"
    """Discretisation of each velocity filter stage (``controllers.velocity``): ``strictly_proper``
    (one sample of delay per stage, the historical default), ``feedthrough`` (same pole, no
    delay) or ``tustin``. ``feedthrough`` with three stages reproduces the paper's pulses
    (docs/paper-errata.md, erratum 13)."""
    velocity_observer_rad_s: float = 0.0
    """Bandwidth of a model-based velocity observer [rad/s] that replaces the filtered difference (0:
    none, the filtered difference). Two states (x, v) with a double pole at ``exp(-w_o Ts)``; the
    prediction integrates the mechanism's input ``F_sys`` of ``velocity_observer_delay_samples``
    before (the force the motors apply over that period) minus the model friction (Eq. 42 at the
    estimate) and viscous damping over ``model_mass_kg``, and the position residual corrects it. The
    input's effect is predicted, not filtered: encoder counts reach the velocity through a
    second-order roll-off at ``w_o`` instead of a first-order one, without the filter's lag on the
    motion the motors cause (``controllers.design.observer_for_axis``). Needs ``model_mass_kg`` > 0."""
    velocity_observer_delay_samples: float = 0.0
    """Periods between the command and the period over which it acts, beyond the ZOH's one
    (fractional: linear interpolation between two past commands), i.e. the rig's dead time the
    observer's prediction takes in."""

    def __post_init__(self) -> None:
        if self.variant not in COMPENSATOR_VARIANTS:
            raise ValueError(
                f"unknown compensator variant {self.variant!r}; choose one of {', '.join(COMPENSATOR_VARIANTS)}"
            )
        check_positive("switching_gain_n (Gamma)", self.switching_gain_n, allow_zero=True)
        check_positive("relay_filter_tau_s", self.relay_filter_tau_s)
        check_positive("velocity_filter_tau_s", self.velocity_filter_tau_s)
        check_positive("boundary_layer_m_per_s", self.boundary_layer_m_per_s)
        check_positive("super_twisting_gain", self.super_twisting_gain, allow_zero=True)
        for name in ("model_mass_kg", "model_damping_n_s_per_m", "model_coulomb_n", "model_stribeck_n",
                     "adaptation_rate_n_per_m", "adaptive_gain_min_n", "adaptive_gain_max_n"):
            check_positive(name, getattr(self, name), allow_zero=True)
        check_positive("model_stribeck_velocity_m_per_s", self.model_stribeck_velocity_m_per_s)
        check_positive("model_friction_smoothing_m_per_s", self.model_friction_smoothing_m_per_s)
        check_finite("model_offset_n", self.model_offset_n)
        check_positive("dob_tau_s", self.dob_tau_s)
        if self.variant == "dob" and self.model_mass_kg <= 0.0:
            raise ValueError(f"variant 'dob' needs model_mass_kg > 0, got {self.model_mass_kg!r}")
        if self.velocity_filter_form not in VELOCITY_FILTER_FORMS:
            raise ValueError(f"unknown velocity_filter_form {self.velocity_filter_form!r}; "
                             f"choose one of {', '.join(VELOCITY_FILTER_FORMS)}")
        if not isinstance(self.velocity_filter_stages, int) or not 1 <= self.velocity_filter_stages <= 5:
            raise ValueError(f"velocity_filter_stages must be an int in 1..5, got {self.velocity_filter_stages!r}")
        check_positive("velocity_observer_rad_s", self.velocity_observer_rad_s, allow_zero=True)
        d = self.velocity_observer_delay_samples
        if not (isinstance(d, (int, float)) and math.isfinite(d) and 0.0 <= d <= 16.0):
            raise ValueError(f"velocity_observer_delay_samples must be in [0, 16], got {d!r}")
        if self.velocity_observer_rad_s > 0.0 and self.model_mass_kg <= 0.0:
            raise ValueError("a velocity observer (velocity_observer_rad_s > 0) needs model_mass_kg > 0, "
                             f"got {self.model_mass_kg!r}")

    @property
    def has_feedforward(self) -> bool:
        """True when the model feed-forward is on (``model_mass_kg`` > 0)."""
        return self.model_mass_kg > 0.0

    def replace(self, **changes) -> "CompensatorParams":
        """Return a copy with ``changes`` applied (validated)."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return CompensatorParams(**values)



def _adaptive_max(p: CompensatorParams) -> float:
    return p.adaptive_gain_max_n if p.adaptive_gain_max_n > 0.0 else 4.0 * p.switching_gain_n


def _feedforward_terms(p: CompensatorParams, r: ReferenceModelParams) -> tuple[float, ...]:
    """(dm, dnu, F_C, F_S, 1/v_s^2, 1/width, F_off) of the model feed-forward; zeros when it is off.

    ``dm = m - m_hat`` and ``dnu = nu - nu_hat``: the reference model already asks for ``F_in =
    m_hat dv_hat/dt + nu_hat v_hat``, the feed-forward adds what the heavier, stickier plant needs
    on top.
    """
    if not p.has_feedforward:
        return (0.0,) * 7
    lin = 1.0 if p.inertia_feedforward else 0.0
    return (
        lin * (p.model_mass_kg - r.mass_kg),
        lin * (p.model_damping_n_s_per_m - r.damping_n_s_per_m),
        p.model_coulomb_n,
        p.model_stribeck_n,
        1.0 / p.model_stribeck_velocity_m_per_s**2,
        1.0 / p.model_friction_smoothing_m_per_s,
        p.model_offset_n,
    )


def _gains(p: CompensatorParams, dt_s: float) -> tuple[float, float, float, float]:
    """(b, a, lambda, alpha) of one axis: relay filter ZOH and super-twisting gains."""
    b, a = zoh_first_order(p.relay_filter_tau_s, dt_s)
    lam = p.switching_gain_n / math.sqrt(p.boundary_layer_m_per_s)
    alpha = p.super_twisting_gain if p.super_twisting_gain > 0.0 else p.switching_gain_n * b / dt_s
    return b, a, lam, alpha
