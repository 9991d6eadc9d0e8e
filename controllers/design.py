"""Gain rules of the PD + sliding-mode master, from the plant and a declared envelope
(docs/paper-errata.md, "Compensator design").

Pure maths on plain floats: no haptic imports. The spine's design module calls
``pd_params_for_axis`` and ``compensator_for_axis`` once per axis with that axis' own plant numbers
(mass with calibration offset, damping, friction, offset), the reference model, the hand's grip
and the control period, and an ``OperatingEnvelope``; nothing here looks at a test path.

Why this structure (measured on the Table 1 spiral and a linear model of the whole loop, see
docs/paper-errata.md "Compensator design"):

* The chatter of the earlier design (115-160 Hz, motor 2.6-8.6 N RMS above 50 Hz) was not relay
  switching: the *linearised* loop hand - grip - PD - reference model - velocity loop - mechanism
  is unstable at ~220 Hz (spectral radius 1.33 for the earlier gains), and the boundary layer's
  saturation turns that into a limit cycle. The culprit is the outer loop through the grip: with
  PD + SM the motor renders ``m_hat/(1 + K_p)`` (4 g) on the grip damper, a pole at ``(1 + K_p)
  b_g/m_hat`` = 2.5 krad/s that no sampled loop with 1-2 samples of delay can render, and
  ``K_d = 35 ms`` adds a loop gain ``K_d b_g/m_hat`` = 7 that never rolls off.
* So: (1) the velocity loop is a linear PI (the ``boundary`` law inside its layer) as fast as its
  delay allows; (2) the proportional force gain is low-passed (``K_p LPF(F_e)``) so the light
  rendered mass holds over the operator's band only and the reference mass ``m_hat`` is rendered
  above it; (3) ``K_d`` is sized for a derivative-path loop gain of 1/2; (4) the friction and
  offset, which jump at every reversal faster than any such loop can follow, are fed forward
  from the reference velocity (``tanh``-smoothed sign); the inertial/viscous feed-forward is left
  out (it passes F_o to the motor at a gain m/m_hat with no roll-off and destabilises the loop).

Rules (each function's docstring gives the derivation):

``velocity_loop_delay_s``      tau_d = Ts/2 (differencing) + Ts/2 (ZOH) + per stage Ts (strictly
                               proper) or a Ts/(1 - a) (feedthrough).
``velocity_loop_bandwidth``    w_c = (90 deg - PM) / tau_d, PM = 60 deg: 1.29 krad/s at Ts = 0.4 ms
                               with one feedthrough stage.
``compensator_for_axis``       K_v = m w_c, phi = Gamma / K_v, T_f = 5 / w_c,
                               Gamma = max(Eq. 36 bound, D T_f): Eq. 36 bound = 1.2 (F_C + F_S) +
                               (m - m_hat) a_max + (nu - nu_hat) v_max, D = (m - m_hat) j_max +
                               (nu - nu_hat) a_max from the envelope; friction + offset feed-forward.
``pd_params_for_axis``         K_p: 6 dB margin of the direct grip term (the historical rule),
                               K_d = m_hat / (2 b_g), low-pass w_p = (w_c/4)^2 m_hat / (K_p b_g).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers._checks import check_finite, check_positive
from controllers.linearised import linearised_loop_spectral_radius  # noqa: F401 - part of the design rules' API
from controllers.pd import PDParams
from controllers.sliding_mode import COMPENSATOR_VARIANTS, CompensatorParams
from controllers.velocity import VELOCITY_FILTER_FORMS, velocity_filter_coefficients

__all__ = [
    "OperatingEnvelope",
    "TRANSLATION_ENVELOPE",
    "ROTATION_ENVELOPE",
    "spiral_envelope",
    "velocity_loop_delay_s",
    "velocity_loop_bandwidth_rad_s",
    "kp_from_grip_margin",
    "pd_params_for_axis",
    "compensator_for_axis",
    "check_envelope_feasible",
    "linearised_loop_spectral_radius",
]

#: Phase margin of the velocity loop [deg] (classical 60 deg: < 10 % overshoot, robust to a
#: factor ~2 on the delay).
VELOCITY_LOOP_PHASE_MARGIN_DEG: float = 60.0
#: PI zero of the velocity loop a factor 5 below its crossover (costs ~11 deg of phase).
INTEGRAL_CORNER_RATIO: float = 5.0
#: The force-gain path crosses over a factor 4 below the velocity loop (cascade separation).
CASCADE_SEPARATION: float = 4.0
#: Loop gain of the derivative path through the grip damper, K_d b_g / m_hat (6 dB margin).
DERIVATIVE_LOOP_GAIN: float = 0.5
#: Relay/boundary authority over the breakaway force (Eq. 43 with 20 % margin).
BREAKAWAY_MARGIN: float = 1.2
#: Bandwidth of the velocity observer of a rig with encoder counts, per velocity-loop crossover
#: (``w_o = ratio w_c``; ``CompensatorParams.velocity_observer_rad_s``). Chosen by measurement on
#: ``lab-ethercat`` (``haptic table1 --rig lab-ethercat``, docs/realism.md): see ``compensator_for_axis``.
OBSERVER_BANDWIDTH_RATIO: float = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class OperatingEnvelope:
    """The motions the design must handle, per axis (translations in m, rotations in rad).

    Declared, not measured on a test path: bounds of the operator's intended motion.
    """

    max_velocity_m_per_s: float
    """Largest speed per axis [m/s or rad/s]."""
    max_acceleration_m_per_s2: float
    """Largest acceleration per axis [m/s^2 or rad/s^2]."""
    max_jerk_m_per_s3: float
    """Largest jerk per axis [m/s^3 or rad/s^3]."""
    max_frequency_hz: float
    """Highest fundamental frequency of the operator's motion [Hz]."""
    description: str = ""
    """What the numbers cover (for reports)."""

    def __post_init__(self) -> None:
        for name in ("max_velocity_m_per_s", "max_acceleration_m_per_s2", "max_jerk_m_per_s3", "max_frequency_hz"):
            check_positive(f"OperatingEnvelope.{name}", getattr(self, name))


def spiral_envelope(max_frequency_hz: float, max_radius_m: float, max_acceleration_m_per_s2: float,
                    description: str = "") -> OperatingEnvelope:
    """Envelope of circular motion up to ``max_frequency_hz`` and ``max_radius_m``, capped in acceleration.

    A circle of radius R at f has per-axis amplitude R and speed/acceleration/jerk ``w R``,
    ``w^2 R``, ``w^3 R`` (w = 2 pi f). Large radii are only reachable at low frequency within the
    motor's force, so the acceleration cap ``a_max`` bounds R at high f: the radius at f is
    ``min(R_max, a_max / w^2)``; velocity and jerk are then the largest over the frequency range
    (``w R`` and ``w^3 R`` peak at f_max for the capped radius when R_max w_max^2 > a_max).

    Args:
        max_frequency_hz: highest spiral frequency [Hz].
        max_radius_m: largest radius [m].
        max_acceleration_m_per_s2: acceleration cap per axis [m/s^2].
        description: text for reports.
    """
    check_positive("max_frequency_hz", max_frequency_hz)
    check_positive("max_radius_m", max_radius_m)
    check_positive("max_acceleration_m_per_s2", max_acceleration_m_per_s2)
    w = 2.0 * math.pi * max_frequency_hz
    r = min(max_radius_m, max_acceleration_m_per_s2 / (w * w))
    w_knee = math.sqrt(max_acceleration_m_per_s2 / max_radius_m)  # frequency where the cap starts
    wv = min(w, w_knee)
    return OperatingEnvelope(
        max_velocity_m_per_s=max(wv * max_radius_m, w * r),
        max_acceleration_m_per_s2=min(w * w * max_radius_m, max_acceleration_m_per_s2),
        max_jerk_m_per_s3=w ** 3 * r,
        max_frequency_hz=max_frequency_hz,
        description=description,
    )


#: Declared translational envelope: spirals 0.6-1.6 Hz, radius up to 250 mm, any axis direction,
#: freehand variations, with the per-axis acceleration capped at 16 m/s^2 (the 1.6 Hz Table 1
#: spiral reaches 15.3 m/s^2). ``check_envelope_feasible``: Y's 60 N motor then needs
#: sqrt((2.65 kg x 16)^2 + (8 N s/m x 2 m/s)^2) + 5.1 N = 50 N.
TRANSLATION_ENVELOPE: OperatingEnvelope = spiral_envelope(
    1.6, 0.25, 16.0, "spirals 0.6-1.6 Hz, radius <= 250 mm, any axis, freehand; |a| <= 16 m/s^2 per axis")
#: Declared rotational envelope: wrist roll/pitch/yaw +-30 deg at up to 1 Hz (the issue asks 0.5 Hz).
ROTATION_ENVELOPE: OperatingEnvelope = OperatingEnvelope(
    max_velocity_m_per_s=math.radians(30.0) * 2.0 * math.pi,
    max_acceleration_m_per_s2=math.radians(30.0) * (2.0 * math.pi) ** 2,
    max_jerk_m_per_s3=math.radians(30.0) * (2.0 * math.pi) ** 3,
    max_frequency_hz=1.0,
    description="wrist +-30 deg up to 1 Hz on each rotation (rad, rad/s, ...)",
)


def velocity_loop_delay_s(dt_s: float, velocity_filter_tau_s: float = 1.0e-4, stages: int = 1,
                          form: str = "feedthrough") -> float:
    """Equivalent dead time of the measured-velocity loop [s].

    Backward differencing of the position is the mean velocity over the last period (Ts/2 late);
    the motor force is held over the next period (ZOH, Ts/2); each filter stage adds one sample
    (strictly proper, plus its own lag) or only its lag ``a Ts/(1 - a)`` (feedthrough; Tustin:
    ``Ts/2 + lag``), the low-frequency group delay of ``b z^-1/(1 - a z^-1)`` or ``b/(1 - a z^-1)``.

    Args:
        dt_s: control period Ts [s].
        velocity_filter_tau_s: time constant of each stage [s].
        stages: number of stages (>= 1).
        form: one of ``controllers.velocity.VELOCITY_FILTER_FORMS``.
    """
    check_positive("dt_s", dt_s)
    if not isinstance(stages, int) or stages < 1:
        raise ValueError(f"stages must be an int >= 1, got {stages!r}")
    a, b_now, b_prev = velocity_filter_coefficients(velocity_filter_tau_s, dt_s, form)
    # Group delay at DC of (b_now + b_prev z^-1)/(1 - a z^-1), in samples.
    gain = b_now + b_prev
    per_stage = (b_prev / gain) + a / (1.0 - a)
    return dt_s * (1.0 + stages * per_stage)


def velocity_loop_bandwidth_rad_s(delay_s: float, phase_margin_deg: float = VELOCITY_LOOP_PHASE_MARGIN_DEG) -> float:
    """Crossover of a proportional velocity loop on a mass behind ``delay_s`` with the given margin.

    ``L(s) = K_v e^{-s tau_d} / (m s)``: phase ``-90 deg - w tau_d``, so the margin PM holds at
    ``w_c = (90 deg - PM) / tau_d`` and ``K_v = m w_c``. PM = 60 deg gives ``w_c = (pi/6)/tau_d``.

    Args:
        delay_s: loop dead time [s] (``velocity_loop_delay_s``).
        phase_margin_deg: phase margin in (0, 90) [deg].
    """
    check_positive("delay_s", delay_s)
    if not (0.0 < phase_margin_deg < 90.0):
        raise ValueError(f"phase_margin_deg must be in (0, 90), got {phase_margin_deg!r}")
    return math.radians(90.0 - phase_margin_deg) / delay_s


def kp_from_grip_margin(reference_mass_kg: float, grip_damping_n_s_per_m: float, dt_s: float,
                        margin: float = 2.0) -> float:
    """Force gain K_p with a gain ``margin`` on the sampled grip damper (the historical rule).

    ``(1 + K_p) b_g Ts / m_hat = 2 / margin``: a damper b_g on the rendered mass m_hat/(1 + K_p)
    sampled at Ts is stable for a product below 2 (explicit-Euler bound). It sets the light
    rendered mass, and with it the PD row of Table 1 (felt ~ (m a + F_f)/(1 + K_p)); the low-pass
    of ``pd_params_for_axis`` is what makes it usable with the compensator.
    """
    check_positive("reference_mass_kg", reference_mass_kg)
    check_positive("grip_damping_n_s_per_m", grip_damping_n_s_per_m)
    check_positive("dt_s", dt_s)
    check_positive("margin", margin)
    return 2.0 * reference_mass_kg / (margin * grip_damping_n_s_per_m * dt_s) - 1.0


def pd_params_for_axis(
    *,
    reference_mass_kg: float,
    grip_damping_n_s_per_m: float,
    dt_s: float,
    velocity_loop_bandwidth_rad_s_: float | None = None,
    kp: float | None = None,
    derivative_tau_s: float = 1.0e-3,
) -> PDParams:
    """PD force gains of one axis for PD + SM (and PD alone).

    * ``K_p``: ``kp_from_grip_margin`` unless given.
    * ``K_d = DERIVATIVE_LOOP_GAIN m_hat / b_g``: the derivative term reaches the reference model
      as ``K_d s F_o`` and the grip damper returns ``b_g v``, a loop gain ``K_d b_g / m_hat`` that
      does not fall with frequency until the velocity loop rolls off; 1/2 keeps 6 dB (the earlier
      ``(1 + K_p)/w_r`` = 35 ms made it 7). It still damps the rendered mass on the grip spring.
    * Proportional low-pass ``w_p = (w_c / CASCADE_SEPARATION)^2 m_hat / (K_p b_g)``: through the
      grip damper the filtered gain ``K_p w_p/(s + w_p)`` on ``1/(m_hat s)`` crosses over at
      ``sqrt(K_p w_p b_g / m_hat)``; placing that a factor 4 below the velocity loop's ``w_c``
      keeps the cascade separated. For the defaults (w_c = 1.29 krad/s, K_p = 11.5, b_g = 10,
      m_hat = 50 g): w_p = 45 rad/s (tau 22 ms), 7 Hz, above the operator's motion (<= 1.6 Hz
      fundamentals).

    Args:
        reference_mass_kg: reference-model mass m_hat [kg] (inertia [kg m^2] for rotations).
        grip_damping_n_s_per_m: grip damping b_g [N s/m] (or [N m s/rad]).
        dt_s: control period [s].
        velocity_loop_bandwidth_rad_s_: w_c [rad/s]; default from one feedthrough velocity stage of
            0.1 ms (``velocity_loop_bandwidth_rad_s(velocity_loop_delay_s(dt_s))``).
        kp: force gain K_p (default ``kp_from_grip_margin``).
        derivative_tau_s: low-pass before the derivative [s] (PDParams default).

    Returns:
        ``PDParams(kp, kd_s, derivative_tau_s, proportional_filter_tau_s)``.
    """
    check_positive("reference_mass_kg", reference_mass_kg)
    check_positive("grip_damping_n_s_per_m", grip_damping_n_s_per_m)
    check_positive("dt_s", dt_s)
    k = kp_from_grip_margin(reference_mass_kg, grip_damping_n_s_per_m, dt_s) if kp is None else kp
    check_positive("kp", k)
    wc = (velocity_loop_bandwidth_rad_s(velocity_loop_delay_s(dt_s))
          if velocity_loop_bandwidth_rad_s_ is None else velocity_loop_bandwidth_rad_s_)
    check_positive("velocity_loop_bandwidth_rad_s", wc)
    kd = DERIVATIVE_LOOP_GAIN * reference_mass_kg / grip_damping_n_s_per_m
    wp = (wc / CASCADE_SEPARATION) ** 2 * reference_mass_kg / (k * grip_damping_n_s_per_m)
    return PDParams(kp=k, kd_s=kd, derivative_tau_s=derivative_tau_s, proportional_filter_tau_s=1.0 / wp)


def check_envelope_feasible(*, mass_kg: float, damping_n_s_per_m: float, coulomb_n: float, stribeck_n: float,
                            motor_limit_n: float, envelope: OperatingEnvelope) -> float:
    """Motor force the envelope needs, ``sqrt((m a_max)^2 + (nu v_max)^2) + F_C + F_S`` [N]; raise if over.

    With PD + SM the motor supplies nearly all of the mechanism's force (the operator only the
    reference model's), so this is the saturation bound of the declared envelope. For periodic
    (spiral) motion the inertial and viscous parts are in quadrature, hence the root sum square.

    Raises:
        ValueError: the envelope needs more than ``motor_limit_n`` (message gives both numbers).
    """
    check_positive("motor_limit_n", motor_limit_n)
    need = (math.hypot(mass_kg * envelope.max_acceleration_m_per_s2, damping_n_s_per_m * envelope.max_velocity_m_per_s)
            + coulomb_n + stribeck_n)
    if need > motor_limit_n:
        raise ValueError(f"envelope needs {need:.1f} N of motor force per axis, above the {motor_limit_n:g} N limit "
                         f"(mass {mass_kg:g} kg at {envelope.max_acceleration_m_per_s2:g} m/s^2)")
    return need


def compensator_for_axis(
    *,
    mass_kg: float,
    damping_n_s_per_m: float,
    coulomb_n: float,
    stribeck_n: float,
    stribeck_velocity_m_per_s: float,
    offset_n: float = 0.0,
    reference_mass_kg: float,
    reference_damping_n_s_per_m: float,
    dt_s: float,
    envelope: OperatingEnvelope,
    variant: str = "boundary",
    feedforward: bool = True,
    velocity_filter_form: str = "feedthrough",
    velocity_filter_tau_s: float = 1.0e-4,
    velocity_filter_stages: int = 1,
    extra_delay_s: float = 0.0,
    max_velocity_gain_n_s_per_m: float = math.inf,
    velocity_observer_ratio: float = 0.0,
    min_velocity_gain_n_s_per_m: float = 0.0,
) -> CompensatorParams:
    """Sliding-mode compensator of one axis from its plant and the envelope (the default design).

    * Velocity measurement: one stage of T_v (0.1 ms, Table 2) with direct feedthrough: one sample
      less delay than the strictly proper stage (erratum 13).
    * ``w_c = velocity_loop_bandwidth_rad_s(velocity_loop_delay_s(...))`` and ``K_v = m w_c``: the
      same bandwidth on every axis, the gain scaled by the axis' own mass. Checked against the
      Stribeck curve's negative slope ``0.65 F_S / v_s`` (the loop must out-damp it at low speed).
    * ``boundary`` law: ``-Gamma (1 + 1/(T_f s)) sat(s / phi)`` with ``Gamma / phi = K_v`` is the PI
      ``K_v (1 + 1/(T_f s))`` inside the layer, ``T_f = INTEGRAL_CORNER_RATIO / w_c``.
    * ``Gamma = max(1.2 (F_C + F_S) + (m - m_hat) a_max + (nu - nu_hat) v_max, D T_f)``: the paper's
      sufficient condition Eq. 36 over the envelope (the P part alone can hold the state at the
      surface: |gamma_eq| < Gamma), and an integrator slope ``Gamma / T_f`` that covers the rate of
      change of the equivalent control, ``D = (m - m_hat) j_max + (nu - nu_hat) a_max`` (Sect.
      4.2). Gamma is a saturation level, not a force the motor applies: with ``phi = Gamma / K_v``
      the loop stays linear (``|s| < phi``) over the envelope. The narrower layer of
      ``Gamma = 1.2 (F_C + F_S)`` saturated the P part at a wrist reversal and the outer loop then
      wound up (0.033 N m felt on roll instead of 0.001).
    * Feed-forward: friction (Eq. 42 with the axis' F_C, F_S, v_s, sign smoothed over v_s) and
      F_off from the reference velocity; no inertial/viscous term (module docstring).

    Other variants get the same w_c, Gamma, phi, T_f, so they compare under one rule set:
    ``relay``/``eqest``/``plain`` use Gamma and T_f; ``super_twisting`` its defaults from Gamma and
    phi (``lambda = Gamma/sqrt(phi)``, ``alpha = Gamma (1 - a)/Ts``); ``adaptive`` adapts Gamma in
    [0.1, 2] x Gamma at a rate that doubles it in 10 ms at ``|s| = 2 phi``; ``dob`` uses
    ``-Gamma sat(s/phi)`` plus a disturbance observer with Q time constant T_f.

    Args:
        mass_kg ... offset_n: the axis' plant (Eq. 42 parameters; mass incl. calibration offset).
        reference_mass_kg, reference_damping_n_s_per_m: the reference model (Eq. 1).
        dt_s: control period [s].
        envelope: declared operating envelope of the axis.
        variant: one of ``COMPENSATOR_VARIANTS``.
        feedforward: include the friction/offset feed-forward.
        velocity_filter_form: ``feedthrough`` (default) or another ``VELOCITY_FILTER_FORMS``.
        velocity_filter_tau_s: velocity filter time constant [s].
        velocity_filter_stages: number of identical velocity filter stages.
        max_velocity_gain_n_s_per_m: cap on K_v from the encoder-noise budget (the bandwidth
            follows: ``w_c = K_v / m``).
        extra_delay_s: dead time of the rig beyond the ZOH (latency, jitter, amplifier lag) [s]:
            the bandwidth rule takes it in (``haptic.design.design_for_rig``).
        velocity_observer_ratio: > 0: the velocity comes from the model-based observer
            (``CompensatorParams.velocity_observer_rad_s``) at ``ratio w_c``, its prediction delayed
            by ``extra_delay_s``, instead of the filtered difference (``K_v`` and ``w_c`` are still set
            by the filter's delay: the observer changes the noise, not the rule). Needs
            ``feedforward`` (the observer's model is the feed-forward's plant). Encoder counts reach
            the velocity through a second-order roll-off at ``w_o`` instead of the filter's
            first-order one, and the motion the motors cause is predicted, not lagged.

    Returns:
        ``CompensatorParams``.

    Raises:
        ValueError: bad numbers (named), unknown variant or form, or a loop that cannot out-damp
            the Stribeck slope.
    """
    for name, v in (("mass_kg", mass_kg), ("stribeck_velocity_m_per_s", stribeck_velocity_m_per_s),
                    ("reference_mass_kg", reference_mass_kg), ("dt_s", dt_s)):
        check_positive(name, v)
    for name, v in (("damping_n_s_per_m", damping_n_s_per_m), ("coulomb_n", coulomb_n), ("stribeck_n", stribeck_n),
                    ("reference_damping_n_s_per_m", reference_damping_n_s_per_m)):
        check_positive(name, v, allow_zero=True)
    check_finite("offset_n", offset_n)
    if variant not in COMPENSATOR_VARIANTS:
        raise ValueError(f"unknown compensator variant {variant!r}; choose one of {', '.join(COMPENSATOR_VARIANTS)}")
    if velocity_filter_form not in VELOCITY_FILTER_FORMS:
        raise ValueError(f"unknown velocity_filter_form {velocity_filter_form!r}")
    check_positive("extra_delay_s", extra_delay_s, allow_zero=True)
    wc = velocity_loop_bandwidth_rad_s(
        velocity_loop_delay_s(dt_s, velocity_filter_tau_s, velocity_filter_stages, velocity_filter_form) + extra_delay_s)
    if not max_velocity_gain_n_s_per_m > 0:
        raise ValueError(f"max_velocity_gain_n_s_per_m must be > 0, got {max_velocity_gain_n_s_per_m!r}")
    kv = mass_kg * wc
    if kv < min_velocity_gain_n_s_per_m:  # a floor the caller checked on the linearised loop
        kv = min_velocity_gain_n_s_per_m
        wc = kv / mass_kg
    if kv > max_velocity_gain_n_s_per_m:  # the sensing noise budget, not the delay, sets the bandwidth
        kv = max_velocity_gain_n_s_per_m
        wc = kv / mass_kg
    stribeck_slope = 0.65 * stribeck_n / stribeck_velocity_m_per_s
    if kv <= stribeck_slope:
        raise ValueError(f"velocity gain {kv:.3g} cannot out-damp the Stribeck slope {stribeck_slope:.3g} "
                         f"(F_S {stribeck_n:g}, v_s {stribeck_velocity_m_per_s:g})")
    tf = INTEGRAL_CORNER_RATIO / wc
    rate = ((mass_kg - reference_mass_kg) * envelope.max_jerk_m_per_s3
            + (damping_n_s_per_m - reference_damping_n_s_per_m) * envelope.max_acceleration_m_per_s2)
    # Eq. 36 over the envelope: |gamma_eq| <= (m - m_hat) a + (nu - nu_hat) v + F_C + F_S.
    eq36 = (BREAKAWAY_MARGIN * (coulomb_n + stribeck_n)
            + max(mass_kg - reference_mass_kg, 0.0) * envelope.max_acceleration_m_per_s2
            + max(damping_n_s_per_m - reference_damping_n_s_per_m, 0.0) * envelope.max_velocity_m_per_s)
    gamma = max(eq36, rate * tf)
    if gamma <= 0.0:  # a frictionless, massless axis: keep a finite layer
        gamma = kv * stribeck_velocity_m_per_s
    phi = gamma / kv
    kw: dict = dict(variant=variant, switching_gain_n=gamma, relay_filter_tau_s=tf, boundary_layer_m_per_s=phi,
                    velocity_filter_tau_s=velocity_filter_tau_s, velocity_filter_form=velocity_filter_form,
                    velocity_filter_stages=velocity_filter_stages)
    if variant == "adaptive":
        kw.update(adaptation_rate_n_per_m=gamma / (0.01 * 2.0 * phi), adaptive_gain_min_n=0.1 * gamma,
                  adaptive_gain_max_n=2.0 * gamma)
    if variant == "dob":
        kw.update(dob_tau_s=tf)
    check_positive("velocity_observer_ratio", velocity_observer_ratio, allow_zero=True)
    if velocity_observer_ratio > 0.0:
        if not feedforward:
            raise ValueError("a velocity observer needs the feed-forward's plant model (feedforward=True)")
        kw.update(velocity_observer_rad_s=velocity_observer_ratio * wc,
                  velocity_observer_delay_samples=extra_delay_s / dt_s)
    if feedforward or variant == "dob":
        kw.update(
            model_mass_kg=mass_kg,
            model_damping_n_s_per_m=damping_n_s_per_m,
            inertia_feedforward=False,
            model_coulomb_n=coulomb_n if feedforward else 0.0,
            model_stribeck_n=stribeck_n if feedforward else 0.0,
            model_stribeck_velocity_m_per_s=stribeck_velocity_m_per_s,
            model_friction_smoothing_m_per_s=stribeck_velocity_m_per_s,
            model_offset_n=offset_n if feedforward else 0.0,
        )
    return CompensatorParams(**kw)
