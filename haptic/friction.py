"""Friction laws of one axis (Eq. 42, Eq. A1) and their characteristic numbers.

Two laws, chosen by name:

``smooth``
    The paper's simulation law: ``F_f(v) = sg(v) (F_C + F_S/(1 + (v/v_s)^2))`` with the smooth sign
    of Eq. A1, ``sg(v) = 2/(1 + exp(-1000 v)) - 1 = tanh(500 v)``. It has no true stiction: near
    v = 0 it is a stiff damper (500 (F_C + F_S) = 842 N s/m on X), so any force creeps, and the
    friction curve peaks at 0.911 N (X) at 2.06 mm/s instead of F_C + F_S = 1.684 N.
``stiction``
    Coulomb + Lorentzian Stribeck with true stiction (Karnopp): at rest the friction balances any
    applied force up to the breakaway level F_C + F_S; in motion it is ``sign(v) (F_C + F_S/(1 +
    (v/v_s)^2))``. In MuJoCo this is ``frictionloss`` scheduled per step with the Stribeck level.

Viscous friction ``nu v`` is separate (joint damping); the offset F_off enters the actuator channel.
"""

from __future__ import annotations

import math

import numpy as np

from haptic.params import AxisPlantParams

__all__ = [
    "FRICTION_LAWS",
    "check_law",
    "smooth_sign",
    "stribeck_level",
    "friction_force",
    "smooth_friction_peak",
]

FRICTION_LAWS: tuple[str, ...] = ("smooth", "stiction", "none")

#: Steepness of the smooth sign of Eq. A1: exp(-1000 v) -> tanh(500 v).
SMOOTH_SIGN_SLOPE_S_PER_M: float = 1000.0


def check_law(law: str) -> str:
    """Return ``law`` or raise ``ValueError`` naming it."""
    if law not in FRICTION_LAWS:
        raise ValueError(f"unknown friction law {law!r}; choose one of {', '.join(FRICTION_LAWS)}")
    return law


def smooth_sign(v):
    """Eq. A1: ``2/(1 + exp(-1000 v)) - 1`` written as ``tanh(500 v)`` (no overflow)."""
    if isinstance(v, float):
        return math.tanh(0.5 * SMOOTH_SIGN_SLOPE_S_PER_M * v)
    return np.tanh(0.5 * SMOOTH_SIGN_SLOPE_S_PER_M * np.asarray(v))


def stribeck_level(v, p: AxisPlantParams):
    """Sliding friction magnitude ``F_C + F_S/(1 + (v/v_s)^2)`` [N] (Eq. 42, Lorentzian)."""
    r = v / p.stribeck_velocity_m_per_s
    return p.coulomb_n + p.stribeck_n / (1.0 + r * r)


def friction_force(v, p: AxisPlantParams, law: str = "smooth"):
    """Non-viscous friction force opposing motion at velocity ``v`` (the sign follows ``v``).

    For ``stiction`` this is the sliding value; the sticking case (v = 0, force below breakaway) is
    handled by the integrator, which returns 0 here at v == 0.
    """
    if law == "smooth":
        return smooth_sign(v) * stribeck_level(v, p)
    if law == "stiction":
        return np.sign(v) * stribeck_level(v, p)
    if law == "none":
        return 0.0 * v
    check_law(law)
    raise AssertionError  # pragma: no cover


def smooth_friction_peak(p: AxisPlantParams) -> tuple[float, float]:
    """Peak ``(force_n, velocity_m_per_s)`` of the smooth law's curve (its effective breakaway).

    Found on a log-spaced grid refined around the maximum (the curve is unimodal for v > 0).
    """
    v = np.geomspace(1e-7, 1.0, 20001)
    f = friction_force(v, p, "smooth")
    i = int(np.argmax(f))
    lo, hi = v[max(i - 1, 0)], v[min(i + 1, v.size - 1)]
    v2 = np.linspace(lo, hi, 2001)
    f2 = friction_force(v2, p, "smooth")
    j = int(np.argmax(f2))
    return float(f2[j]), float(v2[j])
