"""Friction laws and the paper's 1-DOF plant: breakaway, curve peak, Coulomb level, creep."""

import math

import pytest

from haptic.friction import smooth_friction_peak, smooth_sign, stribeck_level
from haptic.params import X_AXIS_IDENTIFIED as X
from haptic.params import AxisPlantParams
from haptic.plant import OneDofPlant


def test_smooth_sign_is_eq_a1():
    for v in (-0.01, -1e-4, 0.0, 2e-4, 0.003):
        assert smooth_sign(v) == pytest.approx(2 / (1 + math.exp(-1000 * v)) - 1, abs=1e-12)


def test_stribeck_curve_limits():
    assert stribeck_level(0.0, X) == pytest.approx(X.coulomb_n + X.stribeck_n)  # 1.684 N at rest
    assert stribeck_level(1.0, X) == pytest.approx(X.coulomb_n, rel=1e-4)  # Coulomb level at speed
    assert stribeck_level(X.stribeck_velocity_m_per_s, X) == pytest.approx(X.coulomb_n + X.stribeck_n / 2)


def test_smooth_law_peak_is_below_the_ideal_breakaway():
    f_peak, v_peak = smooth_friction_peak(X)
    assert f_peak == pytest.approx(0.9112, abs=1e-3)  # not 1.684 N: erratum 10
    assert v_peak == pytest.approx(2.064e-3, rel=0.01)


def test_stiction_breakaway_is_coulomb_plus_stribeck_minus_offset():
    p = OneDofPlant(X, friction="stiction")
    rate_n_per_s = 1.0
    f = 0.0
    for k in range(int(3.0 / p.dt_s)):
        f = rate_n_per_s * k * p.dt_s
        p.step(f)
        if p.v != 0.0:
            break
    # Eq. 43 with the offset: |F_sys + F_off| > F_C + F_S, to one sample of the 1 N/s ramp.
    assert f == pytest.approx(X.breakaway_n - X.offset_n, abs=1e-3)


def test_stiction_holds_below_breakaway_and_smooth_creeps():
    stuck = OneDofPlant(X, friction="stiction")
    creep = OneDofPlant(X, friction="smooth")
    for _ in range(2500):  # 1 s at 0.1 N
        stuck.step(0.1 - X.offset_n)
        creep.step(0.1 - X.offset_n)
    assert stuck.x == 0.0 and stuck.v == 0.0
    # Smooth law: a stiff damper 500 (F_C + F_S) near v = 0, creep ~ F/842 N s/m = 0.119 mm/s.
    assert creep.v == pytest.approx(0.1 / (500 * X.breakaway_n + X.damping_n_s_per_m), rel=0.02)


@pytest.mark.parametrize("law", ["smooth", "stiction"])
def test_coulomb_level_at_high_speed(law):
    p = OneDofPlant(X, friction=law)
    force = 2.0
    for _ in range(int(3.0 / p.dt_s)):  # 8.7 time constants
        p.step(force)
    # F + F_off = nu v + F_C + F_S/(1+(v/v_s)^2), Stribeck part negligible at v >> v_s.
    v_expected = (force + X.offset_n - X.coulomb_n) / X.damping_n_s_per_m
    assert p.v == pytest.approx(v_expected, rel=2e-3)


def test_viscous_only_plant_matches_closed_form():
    p = OneDofPlant(X, friction="none")
    for _ in range(2500):
        p.step(1.0)
    tau = X.mass_kg / X.damping_n_s_per_m
    v_inf = (1.0 + X.offset_n) / X.damping_n_s_per_m
    assert p.v == pytest.approx(v_inf * (1 - math.exp(-1.0 / tau)), rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, needle",
    [(dict(mass_kg=-1.0), "mass_kg"), (dict(mass_kg=math.nan), "mass_kg"),
     (dict(stribeck_velocity_m_per_s=0.0), "stribeck_velocity"), (dict(coulomb_n=-0.1), "coulomb_n")],
)
def test_bad_axis_params_name_the_value(kwargs, needle):
    base = dict(name="x", mass_kg=1.0, damping_n_s_per_m=1.0, coulomb_n=0.1, stribeck_n=0.1,
                stribeck_velocity_m_per_s=0.01)
    base.update(kwargs)
    with pytest.raises(ValueError, match=needle):
        AxisPlantParams(**base)


def test_bad_plant_arguments():
    with pytest.raises(ValueError, match="friction law 'viscousish'"):
        OneDofPlant(friction="viscousish")
    with pytest.raises(ValueError, match="too coarse"):
        OneDofPlant(friction="smooth", substep_s=1e-4)
    with pytest.raises(ValueError, match="force_n"):
        OneDofPlant().step(math.nan)
