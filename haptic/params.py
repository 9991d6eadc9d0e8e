"""Physical and control parameters, each number with its source.

Conventions: SI units in every name; per-axis parameters are given for one degree of freedom
(translations in N, m, kg; rotations in N m, rad, kg m^2 with the *same* field names, documented
as "force or torque").

Sources:
    * Appendix A of the paper (`fromAI` vector, MATLAB) -- the identified X axis.
    * Table 2 / Eq. 1 -- the reference model 20/(s+8).
    * `shared/notes/control-and-physics.md` section 10 -- proposed Y, Z and rotational axes, which the
      Table 1 issue calibrates on the "no controller" row. They are marked ``assumed`` here.

Where the paper contradicts itself the value used is stated once, in the field's docstring, and
listed in ``docs/paper-errata.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.reference_model import ReferenceModelParams
from controllers.sliding_mode import CompensatorParams
from controllers._checks import check_finite, check_positive

__all__ = [
    "AxisPlantParams",
    "ReferenceModelParams",
    "CompensatorParams",
    "X_AXIS_IDENTIFIED",
    "Y_AXIS_ASSUMED",
    "Z_AXIS_ASSUMED",
    "ROT_AXIS_ASSUMED",
    "MASTER_AXES",
    "AXIS_NAMES",
    "REFERENCE_TRANSLATION",
    "REFERENCE_ROTATION",
    "REFERENCE_AXES",
    "PAPER_COMPENSATOR",
    "ROBUST_COMPENSATOR",
    "PAPER_SIMULINK_COMPENSATOR",
    "DESIGN_COMPENSATOR_X",
    "COMPENSATOR_PRESETS",
    "CONTROL_PERIOD_S",
    "X_MOTOR_LIMIT_N",
    "check_positive",
    "check_finite",
]

#: Controller sampling period Ts = 0.4 ms (2.5 kHz), Section 5 and Appendix A ``Ts``.
CONTROL_PERIOD_S: float = 4.0e-4

#: The X motor's force limit [N]: assets/mjcf/master.xml, forcerange 0.1 x gear 600 (the drivers'
#: ``max_force_n`` too). The largest pulse amplitude and analysis envelope the CLI accepts.
X_MOTOR_LIMIT_N: float = 60.0

#: Axis order used everywhere in the project (handle frame = world frame at the home pose).
AXIS_NAMES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True, slots=True, kw_only=True)
class AxisPlantParams:
    """Equivalent 1-DOF dynamics of one master axis (Eqs. 25, 27, 42).

    ``m dv/dt = F_sys + F_off - damping*v - F_nlf(v)`` with
    ``F_nlf(v) = sg(v) * (F_C + F_S / (1 + (v/v_s)^2))``.
    For rotational axes read force as torque [N m], mass as inertia [kg m^2], velocity as rad/s.
    """

    name: str
    """Axis label, e.g. ``"x"``."""
    mass_kg: float
    """Equivalent moving mass m_eq [kg] (or inertia [kg m^2]) seen at the handle."""
    damping_n_s_per_m: float
    """Viscous friction coefficient nu_e [N s/m] (or [N m s/rad])."""
    coulomb_n: float
    """Coulomb friction level F_C [N] (or [N m]), Eq. 42."""
    stribeck_n: float
    """Stribeck excess F_S [N] (or [N m]) added at zero speed, Eq. 42 (Lorentzian decay)."""
    stribeck_velocity_m_per_s: float
    """Stribeck velocity v_s [m/s] (or [rad/s]), Eq. 42."""
    offset_n: float = 0.0
    """Electronics offset F_off [N] added to the actuator channel (Fig. 9, Appendix A)."""
    source: str = ""
    """Where the numbers come from."""

    def __post_init__(self) -> None:
        check_positive(f"{self.name}.mass_kg", self.mass_kg)
        check_positive(f"{self.name}.damping_n_s_per_m", self.damping_n_s_per_m, allow_zero=True)
        check_positive(f"{self.name}.coulomb_n", self.coulomb_n, allow_zero=True)
        check_positive(f"{self.name}.stribeck_n", self.stribeck_n, allow_zero=True)
        check_positive(f"{self.name}.stribeck_velocity_m_per_s", self.stribeck_velocity_m_per_s)
        check_finite(f"{self.name}.offset_n", self.offset_n)

    @property
    def breakaway_n(self) -> float:
        """Static friction level F_C + F_S [N] for an ideal sign function (Eq. 43)."""
        return self.coulomb_n + self.stribeck_n

    @property
    def time_constant_s(self) -> float:
        """Mechanical time constant m/nu [s] (inf without damping)."""
        return self.mass_kg / self.damping_n_s_per_m if self.damping_n_s_per_m > 0 else math.inf


# Appendix A: fromAI = [2.553179, 0.883589, 0.069683, 0.359320, 1.325010, 0.002617]
#             = [nu_e, m_eq, F_off_eq, F_c_eq, F_str_eq, v_s].
X_AXIS_IDENTIFIED = AxisPlantParams(
    name="x",
    mass_kg=0.883589,  # Appendix A fromAI(2); Table 2 0.8836
    damping_n_s_per_m=2.553179,  # Appendix A fromAI(1); Table 2's "v_eq 2.8896" is nu/m (erratum 4)
    coulomb_n=0.359320,  # Appendix A fromAI(4); Table 2 0.3593
    stribeck_n=1.325010,  # Appendix A fromAI(5); Table 2 1.3250
    stribeck_velocity_m_per_s=0.002617,  # Appendix A fromAI(6); Table 2 0.0026
    # Appendix A 0.069683 is used, not Table 2's 0.03: Appendix A is the vector the simulation ran
    # with and is printed to six digits, Table 2 rounds everything else to four (erratum 5).
    offset_n=0.069683,
    source="paper Appendix A (identified by machine learning on the real X axis)",
)

# Assumed: base axis carrying the Z and X carriages, ~3.2x the X mass. Calibrated on Table 1,
# "no controller" row (docs/models.md, "The Table 1 spiral and the calibration"), never on the PD
# or PD+SM rows.
Y_AXIS_ASSUMED = AxisPlantParams(
    name="y",
    mass_kg=2.80,
    damping_n_s_per_m=8.0,
    coulomb_n=1.10,
    stribeck_n=4.00,
    stribeck_velocity_m_per_s=0.0026,
    offset_n=0.0,
    source="assumed; calibrated on Table 1 row 'no controller' (docs/models.md)",
)

Z_AXIS_ASSUMED = AxisPlantParams(
    name="z",
    mass_kg=1.25,
    damping_n_s_per_m=3.6,
    coulomb_n=0.50,
    stribeck_n=1.90,
    stribeck_velocity_m_per_s=0.0026,
    offset_n=0.0,
    source="assumed, counterbalanced vertical axis; calibrated on Table 1 row 'no controller'",
)

# Rotational (gimbal) axes: the paper gives no number for them ("six DOF", +-60 deg, Sect. 2.1),
# and no experiment shows a torque. Stated assumptions, each order-of-magnitude only:
#   * inertia 2e-3 kg m^2 about each gimbal axis at home: three 50 g links and the handle at the
#     intersection (a few 1e-5 kg m^2) plus the reflected rotor inertia of a geared motor (gear 20,
#     the MJCF's armature makes the total 2.0e-3 on each axis; assets/mjcf/master.xml);
#   * friction F_C 4e-3 + F_S 1e-2 N m with v_s 0.05 rad/s and viscous 5e-3 N m s/rad: a small
#     planetary stage behind a +-1 N m motor: breakaway 1.4 % of the motor torque (X: 1.68 N of
#     60 N, 2.8 %); not identified; the Stribeck velocity is X's 2.6 mm/s at the ~50 mm lever of
#     a knob, 0.05 rad/s.
# The compensator design (controllers.design) and the wrist experiments (haptic.operator.WristPath)
# use these; replace them by identified values before quoting rotational results as a device's.
ROT_AXIS_ASSUMED = AxisPlantParams(
    name="rot",
    mass_kg=2.0e-3,  # inertia [kg m^2]
    damping_n_s_per_m=5.0e-3,  # [N m s/rad]
    coulomb_n=4.0e-3,  # [N m]
    stribeck_n=1.0e-2,  # [N m]
    stribeck_velocity_m_per_s=0.05,  # [rad/s]
    offset_n=0.0,
    source="assumed gimbal axis (the paper gives no rotational parameters)",
)


def _rot(name: str) -> AxisPlantParams:
    return AxisPlantParams(
        name=name,
        mass_kg=ROT_AXIS_ASSUMED.mass_kg,
        damping_n_s_per_m=ROT_AXIS_ASSUMED.damping_n_s_per_m,
        coulomb_n=ROT_AXIS_ASSUMED.coulomb_n,
        stribeck_n=ROT_AXIS_ASSUMED.stribeck_n,
        stribeck_velocity_m_per_s=ROT_AXIS_ASSUMED.stribeck_velocity_m_per_s,
        offset_n=0.0,
        source=ROT_AXIS_ASSUMED.source,
    )


#: Per-axis plant parameters in ``AXIS_NAMES`` order.
MASTER_AXES: tuple[AxisPlantParams, ...] = (
    X_AXIS_IDENTIFIED,
    Y_AXIS_ASSUMED,
    Z_AXIS_ASSUMED,
    _rot("roll"),
    _rot("pitch"),
    _rot("yaw"),
)


#: Eq. 1 / Table 2 reference model 20/(s+8).
REFERENCE_TRANSLATION = ReferenceModelParams(mass_kg=0.05, damping_n_s_per_m=0.4)
#: Assumed rotational reference: same pole (8 1/s), inertia 1e-4 kg m^2 (20x lighter than the gimbal).
REFERENCE_ROTATION = ReferenceModelParams(mass_kg=1.0e-4, damping_n_s_per_m=8.0e-4)
#: Reference model per axis in ``AXIS_NAMES`` order.
REFERENCE_AXES: tuple[ReferenceModelParams, ...] = (REFERENCE_TRANSLATION,) * 3 + (REFERENCE_ROTATION,) * 3

#: The paper's simulation settings (Appendix A): Gamma 0.5 N, T_f 1 ms, T_v 0.1 ms.
PAPER_COMPENSATOR = CompensatorParams()
#: Slower relay filter that tolerates true stiction without stick-slip hunting (docs/models.md, "Friction").
ROBUST_COMPENSATOR = CompensatorParams(relay_filter_tau_s=5.0e-3)

#: The paper's settings with its three velocity filters in series (Sect. 4.2, "three
#: series-connected low-pass filters") discretised with direct feedthrough, ``y[k] = a y[k-1] +
#: (1 - a) u[k]`` (no sample delay per stage): on the 1-DOF model this tracks the 0.1 / 0.01 N
#: pulses to 0.7 / 0.8 % RMS, where the strictly proper stages give 41 / 92 % (erratum 13).
PAPER_SIMULINK_COMPENSATOR = CompensatorParams(velocity_filter_stages=3, velocity_filter_form="feedthrough")

def _design_x() -> CompensatorParams:
    from controllers.design import TRANSLATION_ENVELOPE, compensator_for_axis

    x, r = X_AXIS_IDENTIFIED, REFERENCE_TRANSLATION
    return compensator_for_axis(
        mass_kg=x.mass_kg, damping_n_s_per_m=x.damping_n_s_per_m, coulomb_n=x.coulomb_n, stribeck_n=x.stribeck_n,
        stribeck_velocity_m_per_s=x.stribeck_velocity_m_per_s, offset_n=x.offset_n, reference_mass_kg=r.mass_kg,
        reference_damping_n_s_per_m=r.damping_n_s_per_m, dt_s=CONTROL_PERIOD_S, envelope=TRANSLATION_ENVELOPE)


#: The issue-9 design rule (``controllers.design.compensator_for_axis``) for the identified X axis:
#: feedthrough velocity filter, linear PI velocity loop at 1285 rad/s, Gamma from Eq. 36 over the
#: translational envelope, friction/offset feed-forward. Pulses on the 1-DOF model (no grip loop):
#: 0.1 % RMS error at 0.1 / 0.01 / 0.005 / 0.001 N (smooth friction).
DESIGN_COMPENSATOR_X = _design_x()

COMPENSATOR_PRESETS: dict[str, CompensatorParams] = {
    "paper": PAPER_COMPENSATOR,
    "paper_feedthrough": PAPER_SIMULINK_COMPENSATOR,
    "robust": ROBUST_COMPENSATOR,
    "design": DESIGN_COMPENSATOR_X,
}
