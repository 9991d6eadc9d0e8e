"""controllers.linearised: the stability check runs the law's own kernel. Its spectral radius
equals a hand-written model of the same loop (tests/oracle_linear_loop.py, the check before it
moved onto the kernel) over the designs, filters, observers, gains and rigs the design rules
use; the compiled step gives the same matrix; what the linearisation refuses."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from oracle_linear_loop import hand_written_loop_spectral_radius

from controllers import CompensatorParams, PDParams
from controllers.design import linearised_loop_spectral_radius
from controllers.linearised import kernel_loop_matrix
from haptic import kernels

TS = 4e-4
#: X axis of the default design (haptic.params / default_design): mass with its calibration offset,
#: its viscous damping and the Stribeck slope (negative) the margins use.
X = dict(mass_kg=2.65, reference_mass_kg=0.05, reference_damping_n_s_per_m=0.4, dt_s=TS)
PDS = (PDParams(kp=11.5, kd_s=0.0025, derivative_tau_s=1e-3, proportional_filter_tau_s=0.022),
       PDParams(kp=3.0), PDParams(kp=6.0, kd_s=0.004, derivative_tau_s=2e-3))


def _comp(stages: int, form: str, obs: float, delay: float) -> CompensatorParams:
    return CompensatorParams(variant="boundary", switching_gain_n=19.7, relay_filter_tau_s=3.9e-3,
                             boundary_layer_m_per_s=0.0173, velocity_filter_stages=stages, velocity_filter_form=form,
                             velocity_filter_tau_s=1e-4, velocity_observer_rad_s=obs,
                             velocity_observer_delay_samples=delay,
                             model_mass_kg=2.65 if obs else 0.0, model_damping_n_s_per_m=2.5 if obs else 0.0,
                             model_coulomb_n=0.36, model_stribeck_n=1.3)


# Each case: (filter stages and form, observer and its delay, PD, damping, rig, gain scale, grip).
CASES = list(itertools.islice(itertools.product(
    ((1, "feedthrough"), (2, "strictly_proper"), (3, "tustin")),
    ((0.0, 0.0), (300.0, 1.5), (600.0, 3.0)),
    PDS,
    (2.5, -150.0),
    ({}, {"delay_samples": 1.0}, {"delay_samples": 2.5, "amplifier_pole": 0.3, "sensor_pole": 0.2}),
    (1.0, 2.0),
    ((500.0, 10.0, 0.5), (1500.0, 30.0, 1.0)),
), 0, None, 7))


@pytest.mark.parametrize("case", CASES, ids=[str(i) for i in range(len(CASES))])
def test_the_kernel_loop_equals_the_hand_written_model(case):
    (stages, form), (obs, delay), pd, nu, rig, kv, (kg, bg, mh) = case
    kw = dict(X, damping_n_s_per_m=nu, pd=pd, compensator=_comp(stages, form, obs, delay), kv_scale=kv,
              grip_stiffness_n_per_m=kg, grip_damping_n_s_per_m=bg, hand_mass_kg=mh, **rig)
    want, f_want = hand_written_loop_spectral_radius(**kw)
    got, f_got = linearised_loop_spectral_radius(**kw)
    # Both are eigenvalues of the same linear map: one written as a matrix by hand, one read off the
    # kernel by central differences whose rounding is ~1e-10 of a column. A simple eigenvalue moves by
    # about that; 1e-7 leaves room for the observer's double pole (a defective pair moves as the square
    # root of a perturbation) and is still a million times finer than any gain or delay change the
    # design rules resolve (a 1 % gain change moves rho by >= 1e-4 here).
    assert got == pytest.approx(want, abs=1e-7), (got, want)
    if want > 0.5 and f_want > 1.0:  # the frequency of a dominant oscillatory mode
        assert f_got == pytest.approx(f_want, rel=1e-6, abs=1e-3)


def test_the_compiled_step_gives_the_same_matrix_and_a_regression_moves_rho():
    kw = dict(X, damping_n_s_per_m=2.5, pd=PDS[0], compensator=_comp(1, "feedthrough", 300.0, 1.5),
              delay_samples=1.0)
    a = kernel_loop_matrix(**kw)
    b = kernel_loop_matrix(**kw, step=kernels.law_step)
    assert a.shape == b.shape and np.array_equal(a, b)
    rho = linearised_loop_spectral_radius(**kw)[0]
    # the check sees the law: a 10 % larger gain inside the layer is a different radius
    assert abs(linearised_loop_spectral_radius(**kw, kv_scale=1.1)[0] - rho) > 1e-4


def test_what_the_linearisation_refuses():
    kw = dict(X, damping_n_s_per_m=2.5, pd=PDS[1])
    with pytest.raises(ValueError, match="boundary law"):
        kernel_loop_matrix(**kw, compensator=CompensatorParams(variant="relay"))
    with pytest.raises(ValueError, match="delay_samples"):
        kernel_loop_matrix(**kw, compensator=_comp(1, "feedthrough", 0.0, 0.0), delay_samples=100.0)
    with pytest.raises(ValueError, match="sensor_pole"):
        kernel_loop_matrix(**kw, compensator=_comp(1, "feedthrough", 0.0, 0.0), sensor_pole=1.0)
