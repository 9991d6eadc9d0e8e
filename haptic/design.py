"""The controller design: gain rules from the plant and a declared operating envelope, in one place.

Every entry point that runs the hand-in-the-loop controller (``haptic table1``, ``contact``,
``bilateral``, ``serve`` and ``serve --device``, ``sweep``) takes its gains from
:func:`default_design`; the pulse experiments (``haptic pulses``, ``haptic run``) take the paper's
Appendix A settings from :func:`pulse_compensator`. Experiments only run, evaluate and plot: they
never hold gain rules of their own (tests assert that each entry point's default is this design).

The rules (each a function below, fed by ``haptic.params`` and the envelope):

* **PD gain** ``K_p`` (:func:`kp_from_grip_margin`): the largest gain with a gain margin of 2
  (6 dB) on the sampled grip mode. With PD + SM the handle renders the reference mass
  ``m_hat/(1 + K_p)`` against the grip damper ``b_g``; a damper on a mass sampled at Ts is stable
  only for ``(1 + K_p) b_g Ts / m_hat < 2`` (notes section 10, the limit-cycle mechanism), so
  ``1 + K_p = m_hat / (b_g Ts)``: 11.5 for m_hat = 50 g, b_g = 10 N s/m, Ts = 0.4 ms; the rotations
  (1e-4 kg m^2, 0.02 N m s/rad) give 11.5 as well. The rule uses the *rendered* (reference) mass of
  each axis, which is what the grip sees once the compensator makes the axis follow the reference
  model; it is applied to the PD row too (one gain per axis for both configurations).
* **PD derivative gain** ``K_d = (1 + K_p) / w_r`` (:func:`kd_from_grip_mode`): the zero of
  ``(1 + K_p) + K_d s`` on the rendered grip mode ``w_r = sqrt((1 + K_p) k_g / m_hat)`` (56 Hz),
  45 deg of phase lead there, 4 deg at the operator's 1-8 Hz; derivative filter 1 ms.
* **Sliding mode**, variant ``boundary`` (eqest with a boundary layer), per axis
  ``Gamma = max(1.2 (F_C + F_S), T_f D)``: the relay can always break the axis free (Eq. 43 with a
  20 % margin), and the integrator slope ``Gamma / T_f`` keeps up with the rate of change D of
  the equivalent control over the envelope (Sect. 4.2: Gamma must exceed its change between
  switches), ``D = (m - m_hat) |jerk|max + (nu - nu_hat) |a|max`` on each axis;
  ``T_f = 20 ms`` (the paper's 1 ms integrator hunts with true stiction and limit-cycles through
  the grip; 20 ms puts its corner, 8 Hz, below the hand-grip mode); ``phi = 2 v_s`` (the boundary
  layer spans the Stribeck region).
* **Equivalent masses**: ``haptic.params.MASTER_AXES`` plus the offsets fitted on Table 1's
  "no controller" row by ``haptic calibrate`` (``haptic.calibration_data``).

The envelope (:class:`OperatingEnvelope`) is declared here; today its kinematic bound is the
Table 1 spiral at up to ``speed_scale_max`` times its 1.2 Hz, whose jerk and acceleration the
sliding-mode rule reads (see ``docs/notes-for-the-team.md``: the compensator issue replaces this
path-based bound by analytic envelope bounds).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from controllers import CompensatorParams, PDParams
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
    "OperatingEnvelope",
    "DEFAULT_ENVELOPE",
    "Design",
    "default_design",
    "calibrated_mass_offsets",
    "kp_from_grip_margin",
    "kd_from_grip_mode",
    "equivalent_control_rate",
    "compensator_rule",
    "pulse_compensator",
    "RELAY_FILTER_TAU_S",
    "PULSE_PLANT_DEFAULTS",
]

#: Relay-filter (integrator) time constant of every axis of the hand design [s] (module docstring).
RELAY_FILTER_TAU_S: float = 20e-3


@dataclass(frozen=True, slots=True, kw_only=True)
class OperatingEnvelope:
    """The operating conditions the default design must hold in (the gains are derived from it)."""

    speed_scale_max: float = 1.2
    """Fastest hand path: the Table 1 spiral (1.2 Hz) times this factor."""
    hand: HandParams = HandParams()
    """The hand the grip-mode rules assume (stiffness and damping of the grip)."""
    grip_gain_margin: float = 2.0
    """Gain margin kept on the sampled grip mode (2 = 6 dB)."""
    breakaway_margin: float = 1.2
    """Gamma >= this times the breakaway force F_C + F_S (Eq. 43 with margin)."""

    def __post_init__(self) -> None:
        for name in ("speed_scale_max", "grip_gain_margin", "breakaway_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OperatingEnvelope.{name} must be finite and > 0, got {v!r}")
        if self.grip_gain_margin < 1.0:
            raise ValueError(f"OperatingEnvelope.grip_gain_margin must be >= 1, got {self.grip_gain_margin!r}")


DEFAULT_ENVELOPE = OperatingEnvelope()


def kp_from_grip_margin(
    reference_mass_kg: float, grip_damping_n_s_per_m: float, dt_s: float = CONTROL_PERIOD_S, margin: float = 2.0
) -> float:
    """Largest PD force gain with a gain margin ``margin`` on the sampled grip mode.

    ``(1 + K_p) b_g Ts / m_hat < 2 / margin`` (module docstring), so ``1 + K_p = 2 m_hat / (margin b_g Ts)``.

    Args:
        reference_mass_kg: rendered (reference-model) mass m_hat [kg] (or inertia [kg m^2]).
        grip_damping_n_s_per_m: grip damping b_g [N s/m] (or [N m s/rad]).
        dt_s: control period [s].
        margin: gain margin (>= 1).
    """
    return 2.0 * reference_mass_kg / (margin * grip_damping_n_s_per_m * dt_s) - 1.0


def kd_from_grip_mode(kp: float, reference_mass_kg: float, grip_stiffness_n_per_m: float) -> float:
    """Derivative force gain ``K_d = (1 + K_p)/w_r`` with ``w_r = sqrt((1 + K_p) k_g / m_hat)`` [s].

    Args:
        kp: proportional force gain K_p.
        reference_mass_kg: rendered mass m_hat [kg] (or inertia [kg m^2]).
        grip_stiffness_n_per_m: grip stiffness k_g [N/m] (or [N m/rad]).
    """
    return math.sqrt((1.0 + kp) * reference_mass_kg / grip_stiffness_n_per_m)


def calibrated_mass_offsets() -> tuple[float, ...]:
    """Per-axis equivalent-mass offsets fitted by ``haptic calibrate`` (zeros without a fit) [kg, kg m^2]."""
    try:
        from haptic.calibration_data import AXIS_MASS_OFFSETS_KG
    except ImportError:
        return (0.0,) * 6
    return tuple(float(v) for v in AXIS_MASS_OFFSETS_KG)


@functools.lru_cache(maxsize=8)
def equivalent_control_rate(speed_scale: float = DEFAULT_ENVELOPE.speed_scale_max,
                            mass_offsets_kg: tuple[float, ...] | None = None) -> tuple[float, ...]:
    """Largest rate of change of the equivalent control per translational axis [N/s] over the envelope.

    With the master on its reference model the compensator must supply
    ``gamma_eq = (m - m_hat) a + (nu - nu_hat) v + F_f(v)``; away from the friction reversals (which
    the relay covers) it changes at ``D = (m - m_hat) |jerk|max + (nu - nu_hat) |a|max``, from each
    axis' mass (calibrated), damping and the envelope's fastest path (the spiral at ``speed_scale``).
    """
    offs = calibrated_mass_offsets() if mass_offsets_kg is None else mass_offsets_kg
    tr = SpiralPath(frequency_hz=1.2 * speed_scale).sample(CONTROL_PERIOD_S)
    jerk = np.abs(np.gradient(tr.acc, tr.dt_s, axis=0)).max(axis=0)
    acc = np.abs(tr.acc).max(axis=0)
    ref = REFERENCE_AXES[0]
    out = []
    for i in range(3):
        p = MASTER_AXES[i]
        m = p.mass_kg + offs[i]
        out.append((m - ref.mass_kg) * jerk[i] + (p.damping_n_s_per_m - ref.damping_n_s_per_m) * acc[i])
    return tuple(out)


def compensator_rule(switching_scale: float = 1.0, *, envelope: OperatingEnvelope = DEFAULT_ENVELOPE,
                     mass_offsets_kg: tuple[float, ...] | None = None) -> tuple[CompensatorParams, ...]:
    """Per-axis sliding-mode settings (module docstring), Gamma times ``switching_scale``.

    Rotations: the envelope's paths do not rotate the wrist, so only the breakaway term applies.
    """
    if not (isinstance(switching_scale, (int, float)) and switching_scale > 0 and math.isfinite(switching_scale)):
        raise ValueError(f"switching-gain scale must be > 0 and finite, got {switching_scale!r}")
    rate = equivalent_control_rate(envelope.speed_scale_max, mass_offsets_kg) + (0.0, 0.0, 0.0)
    out = []
    for i, p in enumerate(MASTER_AXES):
        gamma = max(envelope.breakaway_margin * p.breakaway_n, RELAY_FILTER_TAU_S * rate[i])
        out.append(CompensatorParams(
            variant="boundary",
            switching_gain_n=gamma * switching_scale,
            relay_filter_tau_s=RELAY_FILTER_TAU_S,
            boundary_layer_m_per_s=2.0 * p.stribeck_velocity_m_per_s,
        ))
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
    """Calibrated equivalent-mass offsets of the simulated master [kg, kg m^2] (not a controller
    gain: the plant the design was made for)."""
    envelope: OperatingEnvelope = DEFAULT_ENVELOPE
    """The envelope the gains were derived from."""

    def __post_init__(self) -> None:
        for name in ("pd", "compensator", "reference", "mass_offsets_kg"):
            v = tuple(getattr(self, name))
            if len(v) != 6:
                raise ValueError(f"Design.{name} needs six entries (AXIS_NAMES order), got {len(v)}")
            object.__setattr__(self, name, v)

    def summary(self) -> dict:
        """JSON-ready description (gains per axis)."""
        return {
            ax: {"kp": p.kp, "kd_s": p.kd_s, "variant": c.variant, "gamma_n": c.switching_gain_n,
                 "relay_filter_tau_s": c.relay_filter_tau_s, "phi_m_per_s": c.boundary_layer_m_per_s}
            for ax, p, c in zip(AXIS_NAMES, self.pd, self.compensator)
        }


def default_design(*, switching_scale: float = 1.0, hand: HandParams | None = None,
                   envelope: OperatingEnvelope = DEFAULT_ENVELOPE,
                   mass_offsets_kg: tuple[float, ...] | None = None,
                   kp: tuple[float, ...] | None = None, kd_s: tuple[float, ...] | None = None) -> Design:
    """The default design from the plant (``haptic.params``, calibration) and ``envelope``.

    Args:
        switching_scale: factor on every Gamma (sweeps).
        hand: the hand the grip rules assume (default: the envelope's).
        envelope: operating envelope.
        mass_offsets_kg: equivalent-mass offsets (default: ``haptic calibrate``'s fit).
        kp, kd_s: override the PD rules (six values each).
    """
    hand = envelope.hand if hand is None else hand
    offs = calibrated_mass_offsets() if mass_offsets_kg is None else tuple(mass_offsets_kg)
    ref = REFERENCE_AXES
    if kp is None:
        kt = kp_from_grip_margin(ref[0].mass_kg, hand.grip_damping_n_s_per_m, margin=envelope.grip_gain_margin)
        kr = kp_from_grip_margin(ref[3].mass_kg, hand.grip_damping_n_m_s_per_rad, margin=envelope.grip_gain_margin)
        kp = (kt,) * 3 + (kr,) * 3
    kp = tuple(kp)
    if kd_s is None:
        kd_s = tuple(
            kd_from_grip_mode(k, ref[i].mass_kg, hand.grip_stiffness_n_per_m if i < 3 else hand.grip_stiffness_n_m_per_rad)
            for i, k in enumerate(kp)
        )
    return Design(
        pd=tuple(PDParams(kp=g, kd_s=d) for g, d in zip(kp, kd_s)),
        compensator=compensator_rule(switching_scale, envelope=envelope, mass_offsets_kg=offs),
        reference=ref,
        hand=hand,
        mass_offsets_kg=offs,
        envelope=envelope,
    )


#: Pulse experiments (Figs. 10-23): plant -> (friction law, compensator preset) and why.
PULSE_PLANT_DEFAULTS: dict[str, tuple[str, str]] = {
    # The paper's own simulation law and its Appendix A settings: reproduces Figs. 10-15.
    "1dof": ("smooth", "paper"),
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
