"""Filippov analysis (Eqs. 36-39)."""

import numpy as np
import pytest

from haptic.analysis import (
    equivalent_control,
    equivalent_dynamics,
    minimum_switching_gain,
    pulse_envelope_demand,
    sliding_exists,
    zeta,
)
from haptic.cli import main
from haptic.params import REFERENCE_TRANSLATION as REF
from haptic.params import X_AXIS_IDENTIFIED as X


def test_equivalent_control_makes_the_plant_follow_the_reference():
    # With F_sys = F_in - gamma_eq the plant acceleration equals the reference model's (Eq. 39).
    v, f_in = 0.1, 0.05
    g = equivalent_control(v, f_in, X, REF, "smooth")
    from haptic.friction import friction_force

    acc_plant = (f_in - g + X.offset_n - X.damping_n_s_per_m * v - friction_force(v, X, "smooth")) / X.mass_kg
    assert acc_plant == pytest.approx(float(equivalent_dynamics(v, f_in, REF)), rel=1e-12)


def test_zeta_is_a_convex_weight_exactly_where_sliding_exists():
    g = np.linspace(-2, 2, 41)
    z = zeta(g, 1.0)
    inside = sliding_exists(g, 1.0)
    assert np.all((z[inside] > 0) & (z[inside] < 1))
    assert np.all((z[~inside] <= 0) | (z[~inside] >= 1))


def test_paper_gammas_violate_eq36_for_a_plain_relay():
    r = minimum_switching_gain(0.1, law="smooth")
    assert r["gamma_min_n"] > 0.7
    ideal = minimum_switching_gain(0.1, law="sign")
    assert ideal["gamma_min_n"] > r["gamma_min_n"]  # the ideal sign needs the full 1.68 N breakaway


def test_eqest_demand_in_steady_state_is_far_below_gamma():
    d = pulse_envelope_demand(0.01)
    assert d["max_delta_gamma_eq_n_steady"] < 0.01 * 0.5 < d["max_abs_gamma_eq_n"]


def test_analyze_command_prints_verdicts(capsys):
    assert main(["analyze"]) == 0
    out = capsys.readouterr().out
    assert "Gamma_min" in out and "violated" in out
