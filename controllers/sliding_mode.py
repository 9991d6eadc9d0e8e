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

Everything is vectorised over ``n_axes`` (translations in N, rotations in N m), with a
plain-float single-axis twin (``AxisModelFollowing``) for the 2.5 kHz single-axis loops, where
numpy call overhead would dominate; tests check that the two agree sample by sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers._checks import check_finite, check_positive
from controllers.filters import zoh_first_order
from controllers.reference_model import ReferenceModelParams, reference_model_coefficients
from controllers.velocity import VELOCITY_FILTER_FORMS, velocity_filter_coefficients

__all__ = [
    "COMPENSATOR_VARIANTS",
    "CompensatorParams",
    "SlidingModeCompensator",
    "ModelFollowingCompensator",
    "AxisModelFollowing",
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



_CODES = {name: i for i, name in enumerate(COMPENSATOR_VARIANTS)}


def _common_variant(plist: list[CompensatorParams]) -> str:
    variants = {p.variant for p in plist}
    if len(variants) != 1:
        raise ValueError(f"all axes must use one compensator variant, got {sorted(variants)}")
    return variants.pop()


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


def _math_tanh(x: np.ndarray) -> np.ndarray:
    """``math.tanh`` element by element (the float twin's rounding; ``np.tanh`` may differ by an ulp)."""
    return np.fromiter(map(math.tanh, x.tolist()), dtype=np.float64, count=x.size)


def _gains(p: CompensatorParams, dt_s: float) -> tuple[float, float, float, float]:
    """(b, a, lambda, alpha) of one axis: relay filter ZOH and super-twisting gains."""
    b, a = zoh_first_order(p.relay_filter_tau_s, dt_s)
    lam = p.switching_gain_n / math.sqrt(p.boundary_layer_m_per_s)
    alpha = p.super_twisting_gain if p.super_twisting_gain > 0.0 else p.switching_gain_n * b / dt_s
    return b, a, lam, alpha


class SlidingModeCompensator:
    """The switching part of Fig. 8 over ``n_axes`` axes: ``s -> F_comp``.

    Args:
        params: one ``CompensatorParams`` for all axes or a sequence of ``n_axes`` (one variant).
        dt_s: sampling period [s].
        n_axes: number of axes.
    """

    __slots__ = (
        "variant", "code", "dt_s", "n_axes", "gamma", "b", "a", "phi", "lam", "alpha",
        "_y", "_f", "_w", "_last_sign", "_since", "sliding", "kappa", "gmin", "gmax", "_gam", "track_sliding",
    )

    def __init__(self, params, dt_s: float, n_axes: int = 1) -> None:
        check_positive("dt_s", dt_s)
        plist = list(params) if isinstance(params, (list, tuple)) else [params] * n_axes
        if len(plist) != n_axes:
            raise ValueError(f"expected {n_axes} compensator parameter sets, got {len(plist)}")
        self.variant = _common_variant(plist)
        self.code = _CODES[self.variant]
        self.dt_s = dt_s
        self.n_axes = n_axes
        g = [_gains(p, dt_s) for p in plist]
        self.gamma = np.array([p.switching_gain_n for p in plist])
        self.phi = np.array([p.boundary_layer_m_per_s for p in plist])
        self.b = np.array([x[0] for x in g])
        self.a = np.array([x[1] for x in g])
        self.lam = np.array([x[2] for x in g])
        self.alpha = np.array([x[3] for x in g])
        self.kappa = np.array([p.adaptation_rate_n_per_m for p in plist])
        self.gmin = np.array([p.adaptive_gain_min_n for p in plist])
        self.gmax = np.array([_adaptive_max(p) for p in plist])
        self._gam = self.gamma.copy()
        self._y = np.zeros(n_axes)
        self._f = np.zeros(n_axes)
        self._w = np.zeros(n_axes)
        self._last_sign = np.zeros(n_axes)
        self._since = np.full(n_axes, SLIDING_WINDOW_STEPS)
        self.sliding = np.zeros(n_axes, dtype=bool)
        """Per axis: is the state held at the sliding surface this sample (see SLIDING_WINDOW_STEPS)."""
        self.track_sliding = True
        """Keep ``sliding`` up to date (False: skip its bookkeeping, ``sliding`` stays False; the
        force is the same either way). Set it before ``reset``, not during a run."""

    def reset(self) -> None:
        """Zero all internal state."""
        self._y[:] = 0.0
        self._f[:] = 0.0
        self._w[:] = 0.0
        self._gam[:] = self.gamma
        self._last_sign[:] = 0.0
        self._since[:] = SLIDING_WINDOW_STEPS
        self.sliding[:] = False

    @property
    def adapted_gain(self) -> np.ndarray:
        """Current Gamma per axis (the ``adaptive`` variant changes it) [N or N m]."""
        return self._gam

    @property
    def force(self) -> np.ndarray:
        """The last F_comp, shape (n_axes,) [N or N m]."""
        return self._f

    def step(self, s: np.ndarray) -> np.ndarray:
        """Advance one sample with sliding variable ``s = v - v_hat`` (n_axes,) [m/s]; return F_comp."""
        code = self.code
        # boundary and dob act on sat(s / phi): sign(s) only feeds the sliding flags there
        sg = np.sign(s) if (self.track_sliding or (code != 3 and code != 6)) else None
        f = self._f
        if code == 0:  # relay
            np.multiply(-self.gamma, sg, out=f)
        elif code == 1:  # plain: low-pass of the relay
            self._y *= self.a
            self._y += self.b * (-self.gamma * self._last_sign)
            f[:] = self._y
        elif code == 2:  # eqest
            self._y *= self.a
            self._y += self.b * f
            f[:] = self._y - self.gamma * sg
        elif code == 3:  # boundary
            self._y *= self.a
            self._y += self.b * f
            # minimum/maximum: the values of np.clip at a third of its call cost
            f[:] = self._y - self.gamma * np.minimum(np.maximum(s / self.phi, -1.0), 1.0)
        elif code == 4:  # super-twisting
            self._w -= self.alpha * self.dt_s * sg
            f[:] = self._w - self.lam * np.sqrt(np.abs(s)) * sg
        elif code == 5:  # adaptive-gain eqest
            mag = np.abs(s)
            self._gam += self.dt_s * self.kappa * mag * np.sign(mag - self.phi)
            np.clip(self._gam, self.gmin, self.gmax, out=self._gam)
            self._y *= self.a
            self._y += self.b * f
            f[:] = self._y - self._gam * sg
        else:  # dob: the proportional (boundary-layer) part; the observer is added by the caller
            f[:] = -self.gamma * np.minimum(np.maximum(s / self.phi, -1.0), 1.0)
        if self.track_sliding:
            switched = (sg != self._last_sign) & (sg != 0.0)
            self._since += 1
            self._since[switched] = 0
            np.less(self._since, SLIDING_WINDOW_STEPS, out=self.sliding)
            if code == 3 or code == 6:
                self.sliding |= np.abs(s) <= self.phi
            self._last_sign[:] = sg
        elif code == 1:  # plain needs the last sign; the others only for the sliding flags
            self._last_sign[:] = sg
        return f


class ModelFollowingCompensator:
    """Fig. 7/8 over ``n_axes`` axes: ``(F_in, x) -> F_sys = F_in + F_comp``.

    Per sample k: velocity estimate from x[k] (``EncoderVelocity``), reference velocity from the
    reference model (Eq. 41 corrected), ``s = v - v_hat`` (Eq. 28), ``F_comp`` from the sliding-mode
    law, ``F_sys = F_in + F_comp`` (Eq. 30). The caller applies F_sys over [k, k+1) (ZOH).

    Args:
        compensator: ``CompensatorParams`` (one, or one per axis).
        reference: ``ReferenceModelParams`` (one, or one per axis).
        dt_s: sampling period [s].
        n_axes: number of axes.
        math_tanh: evaluate the friction feed-forward's tanh with ``math.tanh`` per element instead
            of ``np.tanh`` (they differ by up to one ulp): bit-identical to ``AxisModelFollowing``,
            which ``haptic.batch`` needs to reproduce single runs exactly (~60 ns per axis more).
    """

    __slots__ = ("n_axes", "dt_s", "velocity", "reference", "switching", "v_meas", "v_ref", "s", "f_sys", "_tanh",
                 "_ff", "_dob", "_ffk", "_ffk_rows", "_m", "_nu", "_qa", "_d", "_v_prev", "_ftot")

    def __init__(self, compensator, reference, dt_s: float, n_axes: int = 1, *, math_tanh: bool = False) -> None:
        from controllers.reference_model import ReferenceModel
        from controllers.velocity import EncoderVelocity

        clist = list(compensator) if isinstance(compensator, (list, tuple)) else [compensator] * n_axes
        rlist = list(reference) if isinstance(reference, (list, tuple)) else [reference] * n_axes
        if len(clist) != n_axes or len(rlist) != n_axes:
            raise ValueError(f"expected {n_axes} compensator and reference parameter sets, "
                             f"got {len(clist)} and {len(rlist)}")
        if len({(c.velocity_filter_tau_s, c.velocity_filter_stages, c.velocity_filter_form) for c in clist}) != 1:
            raise ValueError("all axes must share one velocity filter (tau, stages and form)")
        if any(c.velocity_observer_rad_s > 0.0 for c in clist):
            raise ValueError("the vectorised compensator has no velocity observer (velocity_observer_rad_s > 0): "
                             "use AxisModelFollowing (the spine's ForceLaw), or a design without it")
        self.n_axes = n_axes
        self._tanh = _math_tanh if math_tanh else np.tanh
        self.velocity = EncoderVelocity(
            dt_s, clist[0].velocity_filter_tau_s, clist[0].velocity_filter_stages, n_axes,
            clist[0].velocity_filter_form,
        )
        self.reference = ReferenceModel(reference, dt_s, n_axes)
        self.switching = SlidingModeCompensator(clist, dt_s, n_axes)
        self.dt_s = dt_s
        self._dob = self.switching.code == _CODES["dob"]
        self._ff = self._dob or any(c.has_feedforward for c in clist)
        # Feed-forward terms per axis, rows (dm, dnu, F_C, F_S, 1/v_s^2, 1/width, F_off).
        self._ffk = np.array([_feedforward_terms(c, r) for c, r in zip(clist, rlist)]).T.copy()
        self._ffk_rows = tuple(self._ffk)
        self._m = np.array([c.model_mass_kg for c in clist])
        self._nu = np.array([c.model_damping_n_s_per_m for c in clist])
        self._qa = np.array([math.exp(-dt_s / c.dob_tau_s) for c in clist])
        self._d = np.zeros(n_axes)
        self._v_prev = np.zeros(n_axes)
        self._ftot = np.zeros(n_axes)
        self.v_meas = np.zeros(n_axes)
        self.v_ref = np.zeros(n_axes)
        self.s = np.zeros(n_axes)
        self.f_sys = np.zeros(n_axes)

    def reset(self) -> None:
        """Return every block to rest."""
        self.velocity.reset()
        self.reference.reset()
        self.switching.reset()
        for arr in (self.v_meas, self.v_ref, self.s, self.f_sys, self._d, self._v_prev, self._ftot):
            arr[:] = 0.0

    def coefficients(self) -> dict:
        """Per-axis constants of :meth:`step` (arrays of ``n_axes`` unless scalar), for a compiled
        twin of it: ``variant``, ``dt_s``, velocity filter ``va``, ``vb_now``, ``vb``, ``stages``,
        reference ``ra``, ``rb``, switching ``gamma``, ``phi``, ``a``, ``b``, feed-forward
        ``ff`` (bool) and its rows ``dm, dnu, fc, fs, ivs2, iw, off``."""
        sw, ref, vel = self.switching, self.reference, self.velocity
        dm, dnu, fc, fs, ivs2, iw, off = self._ffk_rows
        return {"variant": sw.variant, "dt_s": self.dt_s, "va": vel.a, "vb_now": vel.b_now, "vb": vel.b,
                "stages": vel.stages, "ra": ref.a, "rb": ref.b, "gamma": sw.gamma, "phi": sw.phi, "a": sw.a,
                "b": sw.b, "ff": self._ff, "dob": self._dob, "dm": dm, "dnu": dnu, "fc": fc, "fs": fs,
                "ivs2": ivs2, "iw": iw, "off": off}

    @property
    def f_comp(self) -> np.ndarray:
        """The last compensation force F_comp (n_axes,) [N or N m]: sliding-mode part plus, when
        configured, the model feed-forward and the disturbance estimate."""
        return self._ftot if self._ff else self.switching.force

    @property
    def sliding(self) -> np.ndarray:
        """Per-axis sliding flag of the last sample."""
        return self.switching.sliding

    def step(self, force_in_n, pos) -> np.ndarray:
        """One sample: operator-side force F_in[k] (n_axes,) and measured position x[k] -> F_sys[k]."""
        f_prev = self.f_sys.copy() if self._dob else None
        self.v_meas[:] = self.velocity.step(pos)
        self.v_ref[:] = self.reference.step(force_in_n)
        np.subtract(self.v_meas, self.v_ref, out=self.s)
        f_comp = self.switching.step(self.s)
        if self._ff:
            dm, dnu, fc, fs, ivs2, iw, off = self._ffk_rows
            vr = self.v_ref
            vn = self.reference.a * vr + self.reference.b * np.asarray(force_in_n, dtype=np.float64)
            vm = 0.5 * (vr + vn)
            # the float twin's order of operations (AxisModelFollowing), so the two agree bit for bit
            tot = f_comp + (dm * (vn - vr) / self.dt_s + dnu * vm - off)
            tot += (fc + fs / (1.0 + vm * vm * ivs2)) * self._tanh(vm * iw)
            if self._dob:
                v = self.v_meas
                model = self._m * (v - self._v_prev) / self.dt_s + self._nu * v - off
                model += (fc + fs / (1.0 + v * v * ivs2)) * self._tanh(v * iw)
                self._d *= self._qa
                self._d += (1.0 - self._qa) * (f_prev - model)
                self._v_prev[:] = v
                tot += self._d
            self._ftot[:] = tot
            f_comp = self._ftot
        np.add(force_in_n, f_comp, out=self.f_sys)
        return self.f_sys


class AxisModelFollowing:
    """Single-axis ``ModelFollowingCompensator`` in plain floats (same maths, ~5x cheaper).

    Args:
        compensator: ``CompensatorParams``.
        reference: ``ReferenceModelParams``.
        dt_s: sampling period [s].
    """

    __slots__ = (
        "code", "dt_s", "gamma", "b", "a", "phi", "lam", "alpha", "rb", "ra", "vb", "va", "vb_now", "stages",
        "_x_prev", "_started", "_vy", "_vu", "_fin_prev", "_y", "_w", "_last_sign", "_since",
        "v_meas", "v_ref", "s", "f_comp", "f_sys", "sliding",
        "kappa", "gmin", "gmax", "gam", "ff", "dob", "ffk", "m", "nu", "qa", "_d", "_v_prev", "_fsm",
        "obs", "ol1", "ol2", "on", "oa", "_ox", "_ov", "_ohist", "_gap",
    )

    def __init__(self, compensator: CompensatorParams, reference: ReferenceModelParams, dt_s: float) -> None:
        check_positive("dt_s", dt_s)
        self.code = _CODES[compensator.variant]
        self.dt_s = dt_s
        self.gamma = compensator.switching_gain_n
        self.phi = compensator.boundary_layer_m_per_s
        self.b, self.a, self.lam, self.alpha = _gains(compensator, dt_s)
        self.rb, self.ra = reference_model_coefficients(reference, dt_s)
        self.va, self.vb_now, self.vb = velocity_filter_coefficients(
            compensator.velocity_filter_tau_s, dt_s, compensator.velocity_filter_form)
        self.stages = compensator.velocity_filter_stages
        self.kappa = compensator.adaptation_rate_n_per_m
        self.gmin = compensator.adaptive_gain_min_n
        self.gmax = _adaptive_max(compensator)
        self.dob = compensator.variant == "dob"
        self.ff = self.dob or compensator.has_feedforward
        self.ffk = _feedforward_terms(compensator, reference)
        self.m = compensator.model_mass_kg
        self.nu = compensator.model_damping_n_s_per_m
        self.qa = math.exp(-dt_s / compensator.dob_tau_s)
        self.obs = compensator.velocity_observer_rad_s > 0.0
        p = math.exp(-compensator.velocity_observer_rad_s * dt_s) if self.obs else 0.0
        # error dynamics (I - L C) A of the predictor-corrector, A = [[1, Ts], [0, 1]], C = [1, 0]:
        # trace 2 - l1 - l2 Ts, determinant 1 - l1 -> a double pole at p
        self.ol1 = 1.0 - p * p
        self.ol2 = (1.0 - p) * (1.0 - p) / dt_s
        d = compensator.velocity_observer_delay_samples
        self.on = int(d)
        self.oa = d - self.on
        self.reset()

    def reset(self) -> None:
        """Return every block to rest."""
        self._x_prev = 0.0
        self._started = False
        self._vy = [0.0] * self.stages
        self._vu = [0.0] * self.stages
        self._fin_prev = 0.0
        self._y = 0.0
        self._w = 0.0
        self.gam = self.gamma
        self._d = 0.0
        self._v_prev = 0.0
        self._fsm = 0.0
        self._last_sign = 0.0
        self._since = SLIDING_WINDOW_STEPS
        self.v_meas = 0.0
        self.v_ref = 0.0
        self.s = 0.0
        self.f_comp = 0.0
        self.f_sys = 0.0
        self.sliding = False
        self._ox = 0.0
        self._ov = 0.0
        self._ohist = [0.0] * (self.on + 2)
        self._gap = 1

    def align(self) -> None:
        """Restart the law from the present motion (bumpless re-entry after the safety net held PD):
        the reference model at the measured velocity, the integrators and the observer empty; the
        position history and velocity filter keep running."""
        self.v_ref = self.v_meas
        self._y = 0.0
        self._w = 0.0
        self._fsm = 0.0
        self._d = 0.0
        self.gam = self.gamma
        self._last_sign = 0.0
        self._since = SLIDING_WINDOW_STEPS
        self.s = 0.0

    def step(self, force_in_n: float, pos: float) -> float:
        """One sample: F_in[k] [N] and position x[k] [m] -> F_sys[k] [N]."""
        if not self._started:
            self._x_prev = pos
            self._ox = pos
            self._started = True
        if self.obs:
            v = self._observe(pos)
        else:
            dt = self.dt_s
            if self._gap != 1:  # the sample comes several periods after the last (elapsed())
                dt *= self._gap
                self._gap = 1
            u = (pos - self._x_prev) / dt
            self._x_prev = pos
            va, vb, vy, vu = self.va, self.vb, self._vy, self._vu
            vb_now = self.vb_now
            if self.stages == 1:  # the common case, unrolled (same arithmetic as the loop below)
                y = va * vy[0] + vb * vu[0]
                if vb_now != 0.0:
                    y += vb_now * u
                vy[0] = y
                vu[0] = u
                u = y
            else:
                for i in range(self.stages):
                    y = va * vy[i] + vb * vu[i]
                    if vb_now != 0.0:
                        y += vb_now * u
                    vy[i] = y
                    vu[i] = u
                    u = y
            v = u

        vr = self.ra * self.v_ref + self.rb * self._fin_prev
        self._fin_prev = force_in_n
        s = v - vr
        sg = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        code = self.code
        if code == 3:  # boundary, the default design's law: tested first
            self._y = self.a * self._y + self.b * self._fsm
            r = s / self.phi
            f = self._y - self.gamma * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        elif code == 0:
            f = -self.gamma * sg
        elif code == 1:
            self._y = self.a * self._y - self.b * self.gamma * self._last_sign
            f = self._y
        elif code == 2:
            self._y = self.a * self._y + self.b * self._fsm
            f = self._y - self.gamma * sg
        elif code == 4:
            self._w -= self.alpha * self.dt_s * sg
            f = self._w - self.lam * math.sqrt(abs(s)) * sg
        elif code == 5:
            mag = abs(s)
            g = self.gam + self.dt_s * self.kappa * mag * (1.0 if mag > self.phi else (-1.0 if mag < self.phi else 0.0))
            self.gam = g = self.gmin if g < self.gmin else (self.gmax if g > self.gmax else g)
            self._y = self.a * self._y + self.b * self._fsm
            f = self._y - g * sg
        else:
            r = s / self.phi
            f = -self.gamma * (1.0 if r > 1.0 else (-1.0 if r < -1.0 else r))
        # The eqest-type integrators above low-pass the sliding-mode part only (not the feed-forward).
        self._fsm = f
        if self.ff:
            dm, dnu, fc, fs, ivs2, iw, off = self.ffk
            vn = self.ra * vr + self.rb * force_in_n
            vm = 0.5 * (vr + vn)
            f += dm * (vn - vr) / self.dt_s + dnu * vm - off
            f += (fc + fs / (1.0 + vm * vm * ivs2)) * math.tanh(vm * iw)
            if self.dob:
                model = self.m * (v - self._v_prev) / self.dt_s + self.nu * v - off
                model += (fc + fs / (1.0 + v * v * ivs2)) * math.tanh(v * iw)
                self._d = self.qa * self._d + (1.0 - self.qa) * (self.f_sys - model)
                self._v_prev = v
                f += self._d
        if sg != 0.0 and sg != self._last_sign:
            self._since = since = 0
        else:
            self._since = since = self._since + 1
        self.sliding = since < SLIDING_WINDOW_STEPS or ((code == 3 or code == 6) and abs(s) <= self.phi)
        self._last_sign = sg
        self.v_meas = v
        self.v_ref = vr
        self.s = s
        self.f_comp = f
        self.f_sys = force_in_n + f
        if self.obs:
            h = self._ohist
            h.insert(0, self.f_sys)
            h.pop()
        return self.f_sys

    def _observe(self, pos: float) -> float:
        """The velocity observer (``CompensatorParams.velocity_observer_rad_s``): predict x and v
        over the last period from the force the motors applied over it, correct with the position."""
        dt, m = self.dt_s, self.m
        h = self._ohist
        n, a = self.on, self.oa
        f = h[n] if a == 0.0 else (1.0 - a) * h[n] + a * h[n + 1]
        v = self._ov
        dm, dnu, fc, fs, ivs2, iw, off = self.ffk
        f0 = f
        f = f - self.nu * v - (fc + fs / (1.0 + v * v * ivs2)) * math.tanh(v * iw) + off
        xp = self._ox + dt * v + 0.5 * dt * dt / m * f
        vp = v + dt / m * f
        for _ in range(self._gap - 1):  # periods without a sample (elapsed()): predict on, same force
            f = f0 - self.nu * vp - (fc + fs / (1.0 + vp * vp * ivs2)) * math.tanh(vp * iw) + off
            xp += dt * vp + 0.5 * dt * dt / m * f
            vp += dt / m * f
        self._gap = 1
        r = pos - xp
        self._ox = xp + self.ol1 * r
        self._ov = vp + self.ol2 * r
        self._x_prev = pos
        return self._ov

    def elapsed(self, periods: int) -> None:
        """The next sample comes ``periods`` sampling periods after the last one (a device whose
        samples the host skipped after a stall): the velocity estimate differentiates over the time
        that really passed (the observer predicts over it), instead of taking the position change
        of several periods for one. The rest of the law steps once, as always."""
        if not (isinstance(periods, int) and periods >= 1):
            raise ValueError(f"periods must be an int >= 1, got {periods!r}")
        self._gap = periods

    def applied(self, f_sys: float) -> None:
        """The mechanism input actually commanded this sample when it differs from :attr:`f_sys` (the
        safety net blends to PD or holds the motors off): the velocity observer predicts from it."""
        if self.obs:
            self._ohist[0] = f_sys
