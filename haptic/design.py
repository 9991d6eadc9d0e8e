"""The controller design: gain rules from the plant and a declared operating envelope, in one place.

Every entry point that runs the hand-in-the-loop controller (``haptic table1``, ``contact``,
``bilateral``, ``serve`` and ``serve --device``, ``sweep``) takes its gains from
:func:`default_design`; the pulse experiments (``haptic pulses``, ``haptic run``) take the paper's
Appendix A settings from :func:`pulse_compensator`. Experiments only run, evaluate and plot: they
never hold gain rules of their own (tests assert that each entry point's default is this design).

The rules are the pure maths of ``controllers.design`` (reasons and derivations there), fed here
with each axis' own plant (``haptic.params.MASTER_AXES`` plus the masses ``haptic calibrate``
fitted on Table 1's "no controller" row) and the declared envelope (:class:`DesignEnvelope`):

* **Sliding mode** (``controllers.design.compensator_for_axis``), variant ``boundary`` with
  friction and offset feed-forward, the velocity measured through one 0.1 ms stage with direct
  feedthrough: inside its layer the law is the PI ``K_v (1 + 1/(T_f s))`` with ``K_v = m w_c``
  (each axis' own mass; ``w_c`` the bandwidth the loop's delay allows at 60 deg of phase margin)
  and ``T_f = 5 / w_c``; ``Gamma`` is the paper's Eq. 36 bound over the envelope
  (``1.2 (F_C + F_S) + (m - m_hat) a_max + (nu - nu_hat) v_max``), ``phi = Gamma / K_v``.
* **PD** (``controllers.design.pd_params_for_axis``): ``K_p`` from the grip margin of the
  rendered reference mass (with PD + SM the grip sees the reference model, the same on every
  translation; 11.5), ``K_d = m_hat / (2 b_g)``, and a low-pass on the proportional term that
  keeps the cascade of the grip loop a factor 4 below ``w_c``.
* **Envelope**: spirals 0.6-1.6 Hz, radius <= 250 mm, any axis direction, freehand, |a| <= 16 m/s^2
  per axis (``controllers.design.TRANSLATION_ENVELOPE``); the wrist +-30 deg up to 1 Hz on each
  rotation (``ROTATION_ENVELOPE``); the hand of ``haptic.operator.HandParams``.

:func:`legacy_design` keeps the v0.1 rules (Gamma from the Table 1 spiral's jerk at 1.2x speed,
T_f 20 ms, K_d on the grip mode): the spine's regression test pins its numbers, and the compensator
comparison shows what the new rules changed (docs/paper-errata.md, "Compensator design").
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from controllers import CompensatorParams, PDParams
from controllers import design as rules
from haptic.kernels import law_step
from haptic.operator import HandParams, SpiralPath
from haptic.params import (
    AXIS_NAMES,
    COMPENSATOR_PRESETS,
    CONTROL_PERIOD_S,
    MASTER_AXES,
    REFERENCE_AXES,
    ReferenceModelParams,
)

__all__ = [
    "DesignEnvelope",
    "DEFAULT_ENVELOPE",
    "Design",
    "default_design",
    "legacy_design",
    "calibrated_mass_offsets",
    "kp_from_grip_margin",
    "kd_from_grip_mode",
    "pd_for_axis",
    "compensator_rule",
    "pulse_compensator",
    "PULSE_PLANT_DEFAULTS",
    "LEGACY_RELAY_FILTER_TAU_S",
    "design_for_rig",
    "rig_delay_s",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class DesignEnvelope:
    """The operating conditions the default design must hold in (the gains are derived from it)."""

    translation: rules.OperatingEnvelope = rules.TRANSLATION_ENVELOPE
    """Kinematic bounds of the hand's motion per translational axis."""
    rotation: rules.OperatingEnvelope = rules.ROTATION_ENVELOPE
    """Kinematic bounds of the wrist per rotational axis."""
    hand: HandParams = HandParams()
    """The hand the grip-loop rules assume (stiffness and damping of the grip)."""

    def describe(self) -> str:
        """One line per part (what ``haptic table1 --envelope`` prints)."""
        t, r = self.translation, self.rotation
        return (f"translations: {t.description} (v <= {t.max_velocity_m_per_s:.2f} m/s, a <= "
                f"{t.max_acceleration_m_per_s2:.1f} m/s^2, jerk <= {t.max_jerk_m_per_s3:.0f} m/s^3)\n"
                f"rotations: {r.description} (w <= {r.max_velocity_m_per_s:.2f} rad/s, alpha <= "
                f"{r.max_acceleration_m_per_s2:.1f} rad/s^2)\n"
                f"hand: grip {self.hand.grip_stiffness_n_per_m:g} N/m, {self.hand.grip_damping_n_s_per_m:g} N s/m, "
                f"mass {self.hand.mass_kg:g} kg")


DEFAULT_ENVELOPE = DesignEnvelope()


def kp_from_grip_margin(reference_mass_kg: float, grip_damping_n_s_per_m: float, dt_s: float = CONTROL_PERIOD_S,
                        margin: float = 2.0) -> float:
    """Largest PD force gain with gain margin ``margin`` on the sampled grip mode (``controllers.design``)."""
    return rules.kp_from_grip_margin(reference_mass_kg, grip_damping_n_s_per_m, dt_s, margin)


def kd_from_grip_mode(kp: float, reference_mass_kg: float, grip_stiffness_n_per_m: float) -> float:
    """The legacy K_d rule: the PD zero on the rendered grip mode, ``sqrt((1 + K_p) m_hat / k_g)`` [s]."""
    return math.sqrt((1.0 + kp) * reference_mass_kg / grip_stiffness_n_per_m)


def calibrated_mass_offsets() -> tuple[float, ...]:
    """Per-axis equivalent-mass offsets fitted by ``haptic calibrate`` (zeros without a fit) [kg, kg m^2].

    The first that exists: the JSON file ``$HAPTIC_CALIBRATION`` names, the user's
    ``$XDG_CONFIG_HOME/haptic/calibration.json`` (``haptic calibrate --write``), the packaged
    default ``haptic/calibration_data.py``. A named file that is missing or malformed is an error
    (a ValueError naming it), never silently replaced by the default.
    """
    import json
    import os
    from pathlib import Path

    named = os.environ.get("HAPTIC_CALIBRATION")
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    user = Path(base) / "haptic" / "calibration.json"
    path = Path(named) if named else (user if user.is_file() else None)
    if path is not None:
        what = f"HAPTIC_CALIBRATION={named!r}" if named else f"calibration file {str(path)!r}"
        hint = "unset HAPTIC_CALIBRATION or name a file" if named else "remove it or rewrite it"
        hint += " written by haptic calibrate --write"
        try:
            offs = json.loads(path.read_text())["axis_mass_offsets_kg"]
            out = tuple(float(v) for v in offs)
        except KeyError:
            raise ValueError(f"{what}: no axis_mass_offsets_kg ({hint})") from None
        except OSError as exc:
            raise ValueError(f"{what}: cannot read it: {exc.strerror or exc} ({hint})") from None
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{what}: not a calibration record: {exc} ({hint})") from None
        if len(out) != 6 or not all(math.isfinite(v) for v in out):
            raise ValueError(f"{what}: axis_mass_offsets_kg must be 6 finite numbers, got {offs!r} ({hint})")
        return out
    try:
        from haptic.calibration_data import AXIS_MASS_OFFSETS_KG
    except ImportError:
        return (0.0,) * 6
    return tuple(float(v) for v in AXIS_MASS_OFFSETS_KG)


def _grip_damping(hand: HandParams, i: int) -> float:
    return hand.grip_damping_n_s_per_m if i < 3 else hand.grip_damping_n_m_s_per_rad


def pd_for_axis(i: int, *, kp: float | None = None, hand: HandParams = HandParams()) -> PDParams:
    """The PD rule of axis ``i`` (AXIS_NAMES index), with an optional K_p override."""
    return rules.pd_params_for_axis(reference_mass_kg=REFERENCE_AXES[i].mass_kg,
                                    grip_damping_n_s_per_m=_grip_damping(hand, i), dt_s=CONTROL_PERIOD_S, kp=kp)


def compensator_rule(switching_scale: float = 1.0, *, envelope: DesignEnvelope = DEFAULT_ENVELOPE,
                     mass_offsets_kg: tuple[float, ...] | None = None, variant: str = "boundary"
                     ) -> tuple[CompensatorParams, ...]:
    """Per-axis sliding-mode settings (module docstring), Gamma times ``switching_scale``."""
    if not (isinstance(switching_scale, (int, float)) and switching_scale > 0 and math.isfinite(switching_scale)):
        raise ValueError(f"switching-gain scale must be > 0 and finite, got {switching_scale!r}")
    offs = calibrated_mass_offsets() if mass_offsets_kg is None else tuple(mass_offsets_kg)
    out = []
    for i, p in enumerate(MASTER_AXES):
        ref = REFERENCE_AXES[i]
        c = rules.compensator_for_axis(
            mass_kg=p.mass_kg + offs[i], damping_n_s_per_m=p.damping_n_s_per_m, coulomb_n=p.coulomb_n,
            stribeck_n=p.stribeck_n, stribeck_velocity_m_per_s=p.stribeck_velocity_m_per_s, offset_n=p.offset_n,
            reference_mass_kg=ref.mass_kg, reference_damping_n_s_per_m=ref.damping_n_s_per_m, dt_s=CONTROL_PERIOD_S,
            envelope=envelope.translation if i < 3 else envelope.rotation, variant=variant)
        if switching_scale != 1.0:
            c = c.replace(switching_gain_n=c.switching_gain_n * switching_scale)
        out.append(c)
    return tuple(out)


@dataclass(frozen=True, slots=True, kw_only=True)
class Design:
    """One controller design: per-axis PD, compensator and reference model, ``AXIS_NAMES`` order."""

    pd: tuple[PDParams, ...]
    """PD force gains per axis."""
    compensator: tuple[CompensatorParams, ...]
    """Sliding-mode settings per axis (one variant)."""
    reference: tuple[ReferenceModelParams, ...] = REFERENCE_AXES
    """Reference model per axis (Eq. 1 for the translations)."""
    hand: HandParams = HandParams()
    """The hand the design assumes (also the simulated operator of the experiments)."""
    mass_offsets_kg: tuple[float, ...] = (0.0,) * 6
    """Calibrated equivalent-mass offsets of the simulated master [kg, kg m^2] (the plant the design
    was made for, not a controller gain)."""
    name: str = "default"
    """``default`` or ``legacy``."""

    def __post_init__(self) -> None:
        for name in ("pd", "compensator", "reference", "mass_offsets_kg"):
            v = tuple(getattr(self, name))
            if len(v) != 6:
                raise ValueError(f"Design.{name} needs six entries (AXIS_NAMES order), got {len(v)}")
            object.__setattr__(self, name, v)

    def summary(self) -> dict:
        """JSON-ready description (gains per axis)."""
        return {
            ax: {"kp": p.kp, "kd_s": p.kd_s, "kp_filter_tau_s": p.proportional_filter_tau_s, "variant": c.variant,
                 "gamma_n": c.switching_gain_n, "relay_filter_tau_s": c.relay_filter_tau_s,
                 "phi_m_per_s": c.boundary_layer_m_per_s}
            for ax, p, c in zip(AXIS_NAMES, self.pd, self.compensator)
        }


def default_design(*, switching_scale: float = 1.0, hand: HandParams | None = None,
                   envelope: DesignEnvelope = DEFAULT_ENVELOPE, mass_offsets_kg: tuple[float, ...] | None = None,
                   kp: tuple[float, ...] | None = None, kd_s: tuple[float, ...] | None = None,
                   variant: str = "boundary") -> Design:
    """The default design from the plant (``haptic.params``, calibration) and ``envelope``.

    Args:
        switching_scale: factor on every Gamma (sweeps).
        hand: the hand the grip rules assume (default: the envelope's).
        envelope: operating envelope.
        mass_offsets_kg: equivalent-mass offsets (default: ``haptic calibrate``'s fit).
        kp: override the K_p rule (six values; K_d and the K_p low-pass follow their rules).
        kd_s: override K_d (six values).
        variant: compensator variant under the same rule set (``controllers.design``).
    """
    hand = envelope.hand if hand is None else hand
    offs = calibrated_mass_offsets() if mass_offsets_kg is None else tuple(mass_offsets_kg)
    pd = [pd_for_axis(i, kp=None if kp is None else kp[i], hand=hand) for i in range(6)]
    if kd_s is not None:
        pd = [p.__class__(kp=p.kp, kd_s=kd_s[i], derivative_tau_s=p.derivative_tau_s,
                          proportional_filter_tau_s=p.proportional_filter_tau_s) for i, p in enumerate(pd)]
    return Design(pd=tuple(pd), compensator=compensator_rule(switching_scale, envelope=envelope, mass_offsets_kg=offs,
                                                             variant=variant),
                  reference=REFERENCE_AXES, hand=hand, mass_offsets_kg=offs)


# ------------------------------------------------------------------------------ legacy (v0.1) rules
#: Relay-filter time constant of the legacy design [s].
LEGACY_RELAY_FILTER_TAU_S: float = 20e-3


@functools.lru_cache(maxsize=8)
def _legacy_equivalent_control_rate(speed_scale: float, mass_offsets_kg: tuple[float, ...]) -> tuple[float, ...]:
    """Legacy: the equivalent control's rate of change on the Table 1 spiral at ``speed_scale``."""
    tr = SpiralPath(frequency_hz=1.2 * speed_scale).sample(CONTROL_PERIOD_S)
    jerk = np.abs(np.gradient(tr.acc, tr.dt_s, axis=0)).max(axis=0)
    acc = np.abs(tr.acc).max(axis=0)
    ref = REFERENCE_AXES[0]
    return tuple((MASTER_AXES[i].mass_kg + mass_offsets_kg[i] - ref.mass_kg) * jerk[i]
                 + (MASTER_AXES[i].damping_n_s_per_m - ref.damping_n_s_per_m) * acc[i] for i in range(3))


def legacy_design(*, switching_scale: float = 1.0, hand: HandParams = HandParams()) -> Design:
    """The v0.1 design: K_p 11.5, K_d on the grip mode, ``Gamma = max(1.2 (F_C + F_S), T_f D)`` with D
    from the Table 1 spiral at 1.2x speed, T_f 20 ms, phi = 2 v_s. Kept for the regression test and
    the comparison; it limit-cycles at ~150 Hz (``controllers.design`` linearised check)."""
    offs = calibrated_mass_offsets()
    kt = kp_from_grip_margin(REFERENCE_AXES[0].mass_kg, hand.grip_damping_n_s_per_m)
    kr = kp_from_grip_margin(REFERENCE_AXES[3].mass_kg, hand.grip_damping_n_m_s_per_rad)
    kp = (kt,) * 3 + (kr,) * 3
    kd = [kd_from_grip_mode(k, REFERENCE_AXES[i].mass_kg,
                            hand.grip_stiffness_n_per_m if i < 3 else hand.grip_stiffness_n_m_per_rad)
          for i, k in enumerate(kp)]
    rate = _legacy_equivalent_control_rate(1.2, offs) + (0.0, 0.0, 0.0)
    comp = tuple(CompensatorParams(
        variant="boundary",
        switching_gain_n=max(1.2 * p.breakaway_n, LEGACY_RELAY_FILTER_TAU_S * rate[i]) * switching_scale,
        relay_filter_tau_s=LEGACY_RELAY_FILTER_TAU_S,
        boundary_layer_m_per_s=2.0 * p.stribeck_velocity_m_per_s,
    ) for i, p in enumerate(MASTER_AXES))
    return Design(pd=tuple(PDParams(kp=g, kd_s=d) for g, d in zip(kp, kd)), compensator=comp,
                  reference=REFERENCE_AXES, hand=hand, mass_offsets_kg=offs, name="legacy")


# ------------------------------------------------------------------------------ pulses
#: Pulse experiments (Figs. 10-23): plant -> (friction law, compensator preset) and why.
PULSE_PLANT_DEFAULTS: dict[str, tuple[str, str]] = {
    # The paper's own simulation law and its Appendix A settings with its three velocity filters,
    # discretised with direct feedthrough (erratum 13): reproduces Figs. 10-15.
    "1dof": ("smooth", "paper_feedthrough"),
    # True stiction (MuJoCo frictionloss): with T_f = 1 ms the eqest integrator hunts in stick-slip
    # on true stiction (docs/paper-errata.md), 5 ms does not.
    "mujoco": ("stiction", "robust"),
    # A device behind --device URL (the emulator serves the MuJoCo master with true stiction).
    "device": ("stiction", "robust"),
}


def pulse_compensator(plant: str = "device") -> CompensatorParams:
    """The compensator of the square-pulse experiments on ``plant`` ("1dof", "mujoco", "device")."""
    if plant not in PULSE_PLANT_DEFAULTS:
        raise ValueError(f"unknown pulse plant {plant!r}; choose one of {', '.join(PULSE_PLANT_DEFAULTS)}")
    return COMPENSATOR_PRESETS[PULSE_PLANT_DEFAULTS[plant][1]]


# ------------------------------------------------------------------------------ a design for a rig
#: Velocity filter of a rig design with encoder counts [s]: 0.4 ms (one stage, feedthrough). Chosen by
#: measurement on ``lab-ethercat`` (``haptic table1 --rig lab-ethercat``): 0.1 ms passed the counts to
#: the motors (Z motor > 50 Hz 0.83 N), 0.8 ms leaves X too little gain to out-damp its Stribeck slope.
RIG_VELOCITY_FILTER_TAU_S: float = 0.4e-3
#: Velocity observer of a rig design with encoder counts (``controllers.design.compensator_for_axis``'s
#: ``velocity_observer_ratio``; 0: the filtered difference alone). Measured on ``lab-ethercat``
#: (docs/realism.md): with the 0.4 ms filter alone Y's motor carried 0.96 N above 50 Hz (the counts
#: times K_v 1238, and breakaway hunting); the observer with its friction model brings every axis under
#: 0.5 N.
RIG_OBSERVER_RATIO: float = rules.OBSERVER_BANDWIDTH_RATIO
#: Factor on the PD's proportional low-pass of a rig design with latency or F/T noise: 2 halved the
#: felt force above 50 Hz on ``lab-ethercat`` (0.0063-0.0074 -> 0.0034-0.0040 N) for +0.001 N of peak.
RIG_PROPORTIONAL_FILTER_SCALE: float = 2.0
#: Rendered mass per grip damping and velocity-loop bandwidth: ``m_hat >= ratio b_g,max / w_c``. The grip
#: damper on the rendered mass is a pole at ``b_g / m_hat`` that the compensator must be faster than;
#: the linearised loop (``haptic analyze --design``) is unstable for a firm grip (x3: 30 N s/m) with the
#: paper's 0.05 kg on the lab-ethercat rig (w_c 468 rad/s) and stable from ~1.6 x 30 / 468 kg; 2 keeps a margin.
GRIP_MASS_RATIO: float = 2.0
#: Where the 60 deg rule (on the filtered difference's delay plus the rig's) leaves an axis' velocity
#: gain at or below its Stribeck slope and the rig's velocity comes from the observer, the gain is
#: raised to this factor on the slope (``compensator_for_axis``'s ``min_velocity_gain_n_s_per_m``) and
#: kept only if the axis' linearised loop with the observer (``controllers.design.
#: linearised_loop_spectral_radius``) is stable with ``RIG_DELAY_MARGIN_SAMPLES`` of latency beyond the
#: rig's over the declared grip range; otherwise the rig is refused as before. The 60 deg rule assumes
#: the filter's lag; the observer predicts the motion the motors cause over the dead time, so the loop
#: keeps more margin than the rule credits (the lab design ran on a 2-period rig with 2.3 periods of
#: margin, ``docs/realism.md`` section 2).
RIG_STRIBECK_GAIN_RATIO: float = 1.25
#: Delay margin [control periods, beyond the rig's declared latency] an observer design whose gain the
#: Stribeck floor set must keep on the linearised loop (the realism issue: the printed margin agrees
#: with the simulated onset within one period, so one period is what the check can promise).
RIG_DELAY_MARGIN_SAMPLES: float = 1.0


def rig_delay_s(rig, dt_s: float = CONTROL_PERIOD_S) -> float:
    """Dead time a rig adds to the velocity loop [s]: latency plus half the jitter (periods) and the
    amplifier's first-order lag ``1 / (2 pi f_m)`` at low frequency."""
    amp = 0.0 if math.isinf(rig.motor_bandwidth_hz) else 1.0 / (2.0 * math.pi * rig.motor_bandwidth_hz)
    return rig.delay_samples() * dt_s + amp


def design_for_rig(rig, *, switching_scale: float = 1.0, hand: HandParams | None = None,
                   envelope: DesignEnvelope = DEFAULT_ENVELOPE, variant: str = "boundary",
                   grip_scale_max: float = 1.0) -> Design:
    """The default rules fed with a rig (``haptic.rig.RigParams``): the velocity loop's bandwidth from
    the ZOH *plus* the rig's dead time (:func:`rig_delay_s`) at the same 60 deg phase margin, a slower
    velocity filter where the encoder has counts, a slower proportional low-pass where the F/T sensor
    is noisy or the loop is late. ``ideal`` gives :func:`default_design` exactly.

    ``grip_scale_max`` declares the firmest grip the design must hold, as a factor on the design
    hand's grip damping and stiffness (1: the design hand; 3: a firm grasp): the rendered mass rises
    to ``GRIP_MASS_RATIO b_g,max / w_c`` where that exceeds the paper's (its time constant kept), and
    the K_p rule takes the firm grip's damping. The cost is felt force, roughly in proportion to
    ``m_hat / (1 + K_p)`` (``haptic table1 --design-grip-max``).

    Raises:
        ValueError: the rig is too slow for the compensator (its velocity gain cannot out-damp an
            axis' Stribeck slope), naming the rig, the axis and the ways out.
    """
    if not (isinstance(grip_scale_max, (int, float)) and math.isfinite(grip_scale_max) and 1.0 <= grip_scale_max <= 10.0):
        raise ValueError(f"the design's grip range (grip_scale_max, --design-grip-max) must be in [1, 10], "
                         f"got {grip_scale_max!r}")
    if rig.ideal and grip_scale_max == 1.0:
        return default_design(switching_scale=switching_scale, hand=hand, envelope=envelope, variant=variant)
    hand = envelope.hand if hand is None else hand
    offs = calibrated_mass_offsets()
    extra = rig_delay_s(rig)
    counts = rig.encoder_um > 0 or rig.encoder_urad > 0
    tau_v = RIG_VELOCITY_FILTER_TAU_S if counts else 1.0e-4
    observer = RIG_OBSERVER_RATIO if counts else 0.0
    comp, refs = [], []
    floored: dict[int, str] = {}  # axes whose gain the Stribeck floor set -> the 60 deg rule's refusal
    for i, p in enumerate(MASTER_AXES):
        ref = REFERENCE_AXES[i]
        for _ in range(2):  # the bandwidth depends on the plant only; a heavier reference changes Gamma
            try:
                c = _rig_compensator(i, p, ref, offs, envelope, variant, tau_v, extra, observer,
                                     kv_min=_stribeck_floor(p) if i in floored else 0.0)
            except ValueError as exc:
                if observer <= 0.0 or i in floored:
                    raise _too_slow(rig, extra, i, str(exc)) from None
                floored[i] = str(exc)
                c = _rig_compensator(i, p, ref, offs, envelope, variant, tau_v, extra, observer,
                                     kv_min=_stribeck_floor(p))
            wc = c.switching_gain_n / c.boundary_layer_m_per_s / (p.mass_kg + offs[i])
            m_min = GRIP_MASS_RATIO * _grip_damping(hand, i) * grip_scale_max / wc
            if ref.mass_kg >= m_min * (1 - 1e-12):
                break
            ref = ReferenceModelParams(mass_kg=m_min, damping_n_s_per_m=ref.damping_n_s_per_m * m_min / ref.mass_kg)
        refs.append(ref)
        if switching_scale != 1.0:
            c = c.replace(switching_gain_n=c.switching_gain_n * switching_scale)
        comp.append(c)
    scale = RIG_PROPORTIONAL_FILTER_SCALE if (rig.ft_noise_mn > 0 or rig.delay_samples() > 0) else 1.0
    firm = _scaled_hand(hand, grip_scale_max)
    pd = []
    for i in range(6):
        b = rules.pd_params_for_axis(reference_mass_kg=refs[i].mass_kg, grip_damping_n_s_per_m=_grip_damping(firm, i),
                                     dt_s=CONTROL_PERIOD_S)
        pd.append(b.__class__(kp=b.kp, kd_s=b.kd_s, derivative_tau_s=b.derivative_tau_s,
                              proportional_filter_tau_s=b.proportional_filter_tau_s * scale))
    name = f"rig {rig.name}" + (f", grip to x{grip_scale_max:g}" if grip_scale_max != 1.0 else "")
    design = Design(pd=tuple(pd), compensator=tuple(comp), reference=tuple(refs), hand=hand, mass_offsets_kg=offs,
                    name=name)
    for i, why in floored.items():
        rho = _floor_check(design, i, rig, grip_scale_max)
        if rho >= 1.0:
            raise _too_slow(rig, extra, i, f"{why}; at {RIG_STRIBECK_GAIN_RATIO:g}x the slope the observer's "
                            f"linearised loop is unstable with {RIG_DELAY_MARGIN_SAMPLES:g} period of margin "
                            f"(rho {rho:.3f})")
    return design


def _stribeck_floor(p) -> float:
    """The velocity gain an observer design may take where the 60 deg rule gives less: ``RIG_STRIBECK_GAIN_RATIO``
    x the Stribeck curve's negative slope ``0.65 F_S / v_s`` (the loop must out-damp it at breakaway)."""
    return RIG_STRIBECK_GAIN_RATIO * 0.65 * p.stribeck_n / p.stribeck_velocity_m_per_s


def _floor_check(design: Design, i: int, rig, grip_scale_max: float) -> float:
    """Largest spectral radius of axis ``i``'s linearised loop (sliding, with the observer) at the rig's latency
    plus ``RIG_DELAY_MARGIN_SAMPLES`` over the grips x0.5, x1 and ``grip_scale_max``; rotations use the hand's
    rotational grip and the same muscle (the loop's structure is the same, scaled)."""
    p = MASTER_AXES[i]
    h = design.hand
    amp = 0.0 if math.isinf(rig.motor_bandwidth_hz) else math.exp(-2 * math.pi * rig.motor_bandwidth_hz * CONTROL_PERIOD_S)
    sen = 0.0 if math.isinf(rig.ft_bandwidth_hz) else math.exp(-2 * math.pi * rig.ft_bandwidth_hz * CONTROL_PERIOD_S)
    kg, bg = ((h.grip_stiffness_n_per_m, h.grip_damping_n_s_per_m) if i < 3 else
              (h.grip_stiffness_n_m_per_rad, h.grip_damping_n_m_s_per_rad))
    worst = 0.0
    for g in sorted({0.5, 1.0, float(grip_scale_max)}):
        rho, _ = rules.linearised_loop_spectral_radius(
            mass_kg=p.mass_kg + design.mass_offsets_kg[i], damping_n_s_per_m=p.damping_n_s_per_m, pd=design.pd[i],
            compensator=design.compensator[i], reference_mass_kg=design.reference[i].mass_kg,
            reference_damping_n_s_per_m=design.reference[i].damping_n_s_per_m, dt_s=CONTROL_PERIOD_S,
            hand_mass_kg=h.mass_kg, muscle_stiffness_n_per_m=h.muscle_stiffness_n_per_m,
            muscle_damping_n_s_per_m=h.muscle_damping_n_s_per_m, grip_stiffness_n_per_m=kg * g,
            grip_damping_n_s_per_m=bg * g, delay_samples=rig.delay_samples() + RIG_DELAY_MARGIN_SAMPLES,
            amplifier_pole=amp, sensor_pole=sen, step=law_step)
        worst = max(worst, rho)
    return worst


def _too_slow(rig, extra: float, i: int, why: str) -> ValueError:
    return ValueError(f"rig {rig.name!r} ({extra * 1e3:.2f} ms of dead time beyond the ZOH) is too slow "
                      f"for the compensator on {AXIS_NAMES[i]}: {why}; run PD there (--mode pd / table1's "
                      f"PD row) or a faster rig (--rig lab-ethercat)")


def _scaled_hand(hand: HandParams, k: float) -> HandParams:
    """``hand`` with its grip stiffness and damping (translations and rotations) times ``k``."""
    import dataclasses

    return dataclasses.replace(hand, grip_damping_n_s_per_m=hand.grip_damping_n_s_per_m * k,
                               grip_damping_n_m_s_per_rad=hand.grip_damping_n_m_s_per_rad * k,
                               grip_stiffness_n_per_m=hand.grip_stiffness_n_per_m * k,
                               grip_stiffness_n_m_per_rad=hand.grip_stiffness_n_m_per_rad * k)


def _rig_compensator(i, p, ref, offs, envelope, variant, tau_v, extra, observer=0.0, kv_min=0.0) -> CompensatorParams:
    return rules.compensator_for_axis(
        mass_kg=p.mass_kg + offs[i], damping_n_s_per_m=p.damping_n_s_per_m, coulomb_n=p.coulomb_n,
        stribeck_n=p.stribeck_n, stribeck_velocity_m_per_s=p.stribeck_velocity_m_per_s, offset_n=p.offset_n,
        reference_mass_kg=ref.mass_kg, reference_damping_n_s_per_m=ref.damping_n_s_per_m,
        dt_s=CONTROL_PERIOD_S, envelope=envelope.translation if i < 3 else envelope.rotation,
        variant=variant, velocity_filter_tau_s=tau_v, extra_delay_s=extra, velocity_observer_ratio=observer,
        min_velocity_gain_n_s_per_m=kv_min)

