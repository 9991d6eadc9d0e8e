"""Controllers against slow, obviously correct oracles (scipy c2d / dlsim, closed forms)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from controllers import (
    CompensatorParams,
    EncoderVelocity,
    KernelLaw,
    LowPass,
    PDParams,
    ReferenceModel,
    ReferenceModelParams,
    reference_model_coefficients,
    zoh_first_order,
)
from controllers import law_kernel as lk

TS = 4e-4


def c2d_first_order(num, den):
    numd, dend, _ = signal.cont2discrete((num, den), TS, method="zoh")
    numd = np.ravel(numd)
    return numd[-1], -dend[-1]  # b/(z - a)


@pytest.mark.parametrize("tau, paper_b, paper_a", [(1e-3, 0.3297, 0.6703), (1e-4, 0.9817, 0.01832)])
def test_low_pass_coefficients_match_scipy_and_paper(tau, paper_b, paper_a):
    b, a = zoh_first_order(tau, TS)
    sb, sa = c2d_first_order([1.0], [tau, 1.0])
    assert b == pytest.approx(sb, abs=1e-12) and a == pytest.approx(sa, abs=1e-12)
    assert b == pytest.approx(paper_b, abs=5e-5) and a == pytest.approx(paper_a, abs=5e-5)


def test_reference_model_is_eq41_with_corrected_pole():
    b, a = reference_model_coefficients(ReferenceModelParams(), TS)
    sb, sa = c2d_first_order([20.0], [1.0, 8.0])
    assert (b, a) == pytest.approx((sb, sa), abs=1e-12)
    assert b == pytest.approx(0.007987, abs=5e-7)
    assert a == pytest.approx(0.9968, abs=5e-5)  # the paper prints -0.9968 (sign typo)
    assert b / (1 - a) == pytest.approx(2.5, rel=1e-12)  # DC gain 2.5 m/s per N


def test_reference_model_matches_dlsim_and_steady_state():
    ref = ReferenceModel(ReferenceModelParams(), TS, n_axes=1)
    n = 5000
    u = np.where(np.arange(n) < 2500, 0.1, -0.05)
    y = np.array([ref.step(np.array([ui]))[0] for ui in u])
    b, a = reference_model_coefficients(ReferenceModelParams(), TS)
    _, yd = signal.dlsim(([b], [1.0, -a], TS), u)
    np.testing.assert_allclose(y, np.ravel(yd), atol=1e-12)
    assert y[2499] == pytest.approx(0.25, rel=1e-3)  # 0.1 N -> 0.25 m/s ("2.5 m/s" is erratum 2)


def test_low_pass_matches_dlsim():
    lp = LowPass(1e-3, TS, n_axes=2)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(300, 2))
    y = np.array([lp.step(ui).copy() for ui in u])
    b, a = zoh_first_order(1e-3, TS)
    for j in range(2):
        _, yd = signal.dlsim(([b], [1.0, -a], TS), u[:, j])
        np.testing.assert_allclose(y[:, j], np.ravel(yd), atol=1e-12)


def test_encoder_velocity_of_a_ramp_settles_to_the_slope():
    est = EncoderVelocity(TS, 1e-4, stages=1)
    for k in range(20):
        v = est.step(np.array([0.3 * k * TS]))
    assert v[0] == pytest.approx(0.3, rel=1e-9)


def test_three_velocity_filters_add_delay():
    one, three = EncoderVelocity(TS, 1e-3, 1), EncoderVelocity(TS, 1e-3, 3)
    outs1, outs3 = [], []
    for k in range(40):
        x = np.array([0.1 * k * TS])
        outs1.append(one.step(x)[0])
        outs3.append(three.step(x)[0])
    assert outs3[5] < outs1[5] < 0.1


def _pd(params, mode=lk.MODE_PD, n_axes=1) -> KernelLaw:
    """The force-law kernel's PD (its output ``u`` for the force error ``F_o - F_rm``)."""
    return KernelLaw.from_params(params, CompensatorParams(), ReferenceModelParams(), TS, mode, n_axes)


def _pd_out(law: KernelLaw, e) -> np.ndarray:
    return law.step(e, 0.0, 0.0, 0.0)[lk.O_U].copy()


def test_pd_controller_proportional_and_derivative():
    pd = _pd(PDParams(kp=7.0, kd_s=0.0), n_axes=3)
    np.testing.assert_allclose(_pd_out(pd, np.array([1.0, -2.0, 0.0])), [7.0, -14.0, 0.0])
    pdd = _pd(PDParams(kp=0.0, kd_s=0.01, derivative_tau_s=1e-4))
    # Ramp error of slope 10 N/s: derivative term settles to kd*10 = 0.1 N.
    for k in range(200):
        out = _pd_out(pdd, 10.0 * k * TS)
    assert out[0] == pytest.approx(0.1, rel=1e-6)


# The switching laws against their oracles (relay sign, plain bounded, eqest recursion,
# super-twisting continuity), the sliding window and the twins' other behaviours:
# tests/test_law_kernel.py, on the one kernel.


@settings(max_examples=50, deadline=None)
@given(st.floats(0.01, 5.0), st.floats(1e-4, 0.05))
def test_compensator_params_accept_valid_values(gamma, tau):
    cp = CompensatorParams(switching_gain_n=gamma, relay_filter_tau_s=tau)
    assert cp.replace(variant="plain").variant == "plain"


@pytest.mark.parametrize(
    "kwargs, needle",
    [
        (dict(switching_gain_n=math.nan), "switching_gain_n"),
        (dict(switching_gain_n=-1.0), "switching_gain_n"),
        (dict(relay_filter_tau_s=0.0), "relay_filter_tau_s"),
        (dict(relay_filter_tau_s=-1e-3), "relay_filter_tau_s"),
        (dict(variant="bangbang"), "bangbang"),
        (dict(velocity_filter_stages=0), "velocity_filter_stages"),
    ],
)
def test_bad_compensator_params_name_the_value(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        CompensatorParams(**kwargs)


@pytest.mark.parametrize("kwargs", [dict(mass_kg=-0.05), dict(mass_kg=0.0), dict(damping_n_s_per_m=math.nan)])
def test_bad_reference_params(kwargs):
    with pytest.raises(ValueError, match="reference"):
        ReferenceModelParams(**kwargs)


def test_bad_time_constant_names_value():
    with pytest.raises(ValueError, match="tau_s"):
        zoh_first_order(-1.0, TS)
    with pytest.raises(ValueError, match="dt_s"):
        zoh_first_order(1e-3, math.nan)


@pytest.mark.parametrize("form", ["strictly_proper", "feedthrough", "tustin"])
def test_velocity_filter_forms_match_dlsim(form):
    from controllers.velocity import velocity_filter_coefficients

    tau = 1e-4
    b, a = zoh_first_order(tau, TS)
    # Oracles: ZOH b/(z - a); the same pole with feedthrough b z/(z - a); scipy's bilinear transform.
    if form == "strictly_proper":
        num, den = [b], [1.0, -a]
    elif form == "feedthrough":
        num, den = [b, 0.0], [1.0, -a]
    else:
        nd, dd, _ = signal.cont2discrete(([1.0], [tau, 1.0]), TS, method="bilinear")
        num, den = np.ravel(nd), np.ravel(dd)
    rng = np.random.default_rng(3)
    u = rng.normal(size=200)
    ca, cn, cp = velocity_filter_coefficients(tau, TS, form)
    y, yp, up = [], 0.0, 0.0
    for ui in u:
        yp = ca * yp + cn * ui + cp * up
        up = ui
        y.append(yp)
    _, yd = signal.dlsim((num, den, TS), u)
    np.testing.assert_allclose(y, np.ravel(yd), atol=1e-12)


def test_feedthrough_velocity_stages_add_no_sample_delay():
    # A position ramp of slope 0.3 m/s: the differenced velocity is exact from sample 1 on; strictly
    # proper stages need one sample each to pass it, feedthrough stages pass most of it at once.
    sp = EncoderVelocity(TS, 1e-4, 3)
    ft = EncoderVelocity(TS, 1e-4, 3, form="feedthrough")
    out_sp = [sp.step(np.array([0.3 * k * TS]))[0] for k in range(6)]
    out_ft = [ft.step(np.array([0.3 * k * TS]))[0] for k in range(6)]
    assert out_sp[1] == 0.0 and out_sp[3] == 0.0 and out_sp[4] > 0.25
    assert out_ft[1] > 0.3 * 0.94 and out_ft[5] == pytest.approx(0.3, rel=1e-6)


@pytest.mark.parametrize("form, stages", [("strictly_proper", 1), ("feedthrough", 3), ("tustin", 3), ("tustin", 5)])
def test_the_kernels_velocity_estimate_is_the_encoder_velocity_filter(form, stages):
    """The force-law kernel's filtered difference against ``EncoderVelocity`` (stage by stage)."""
    cp = CompensatorParams(velocity_filter_stages=stages, velocity_filter_form=form)
    law = KernelLaw.compensator(cp, ReferenceModelParams(), TS)
    oracle = EncoderVelocity(TS, cp.velocity_filter_tau_s, stages, form=form)
    rng = np.random.default_rng(2)
    x = 0.0
    for k in range(300):
        x += rng.normal(scale=1e-5) + 2e-5
        law.step_compensator(0.05, x)
        assert law.v_meas[0] == pytest.approx(oracle.step(np.array([x]))[0], abs=1e-12)


def test_bad_velocity_filter_form_is_named():
    with pytest.raises(ValueError, match="bogus"):
        CompensatorParams(velocity_filter_form="bogus")


def test_pd_proportional_filter_is_a_feedthrough_low_pass_and_off_by_default():
    tau = 20e-3
    pd = _pd(PDParams(kp=3.0, proportional_filter_tau_s=tau), mode=lk.MODE_PD_SM)  # the low-pass acts in pd_sm
    rng = np.random.default_rng(4)
    e = rng.normal(size=300)
    out = [_pd_out(pd, ei)[0] for ei in e]
    a = math.exp(-TS / tau)
    # oracle: y[0] = e[0] (the filter starts at the first sample), then y = a y + (1 - a) e
    y = [e[0]]
    for ei in e[1:]:
        y.append(a * y[-1] + (1 - a) * ei)
    np.testing.assert_allclose(out, 3.0 * np.array(y), atol=1e-12)
    plain = _pd(PDParams(kp=3.0), mode=lk.MODE_PD_SM)
    np.testing.assert_allclose([_pd_out(plain, ei)[0] for ei in e[:20]], 3.0 * e[:20], atol=1e-12)
    outside = _pd(PDParams(kp=3.0, proportional_filter_tau_s=tau), mode=lk.MODE_PD)  # no low-pass in pd
    np.testing.assert_allclose([_pd_out(outside, ei)[0] for ei in e[:20]], 3.0 * e[:20], atol=1e-12)


# ------------------------------------------------------------------------------ velocity observer
def _observer_run(obs_rad_s: float, *, q: float = 0.0, delay: int = 0, n: int = 2500, skip=()):
    """An axis of mass 2 kg (no friction) under its own compensator; the command reaches the mass
    ``delay`` periods late (ZOH, exact integration); positions rounded to ``q`` before the law.
    Samples ``skip`` never reach the law (the mass keeps its command; the law is told ``elapsed``).
    Returns the true and estimated velocities."""
    m = 2.0
    cp = CompensatorParams(variant="boundary", switching_gain_n=2.0, boundary_layer_m_per_s=2e-3,
                           relay_filter_tau_s=5e-3, velocity_filter_tau_s=4e-4, velocity_filter_form="feedthrough",
                           model_mass_kg=m, inertia_feedforward=False, velocity_observer_rad_s=obs_rad_s,
                           velocity_observer_delay_samples=float(delay))
    c = KernelLaw.compensator(cp, ReferenceModelParams(), TS)
    x = v = 0.0
    line = [0.0] * (delay + 1)
    vs, vh = [], []
    gap = 1
    f = 0.0
    for k in range(n):
        f_in = 0.02 * math.sin(2 * math.pi * 1.5 * k * TS)  # the operator's push into the reference model
        xm = round(x / q) * q if q > 0 else x
        if k in skip:
            gap += 1
        else:
            if gap > 1:
                c.elapsed(gap)
                gap = 1
            f = float(c.step_compensator(f_in, xm)[0])
            vs.append(v)
            vh.append(float(c.v_meas[0]))
        line = [f] + line[:-1]
        u = line[-1]
        x += v * TS + 0.5 * u / m * TS * TS
        v += u / m * TS
    return np.array(vs), np.array(vh)


@pytest.mark.parametrize("delay", [0, 2])
def test_the_velocity_observer_is_exact_on_its_own_model(delay):
    """The observer predicts the motion from the force the motors applied (``delay`` periods late):
    on a plant that is its model, with exact positions, its velocity is the true one."""
    v, vh = _observer_run(300.0, delay=delay)
    assert np.abs(v).max() > 0.01  # the axis really moved
    assert np.abs(vh - v).max() < 1e-9 * np.abs(v).max() + 1e-12


def test_the_velocity_observer_rolls_encoder_counts_off_better_than_the_filtered_difference():
    """1 um counts: the velocity noise (estimate minus truth) of the observer at 300 rad/s is far
    below that of the 0.4 ms filtered difference, and the motion is still tracked."""
    v, v_fd = _observer_run(0.0, q=1e-6)
    v2, v_ob = _observer_run(300.0, q=1e-6)
    e_fd, e_ob = np.std(v_fd - v), np.std(v_ob - v2)
    assert e_ob < 0.3 * e_fd, (e_ob, e_fd)
    assert np.abs(v2).max() > 0.01


def test_the_velocity_observer_predicts_over_skipped_samples():
    """Samples that never arrive (``elapsed``): the mass kept its last command, and the observer,
    told how many periods passed, predicts over them with that command: still exact."""
    v, vh = _observer_run(300.0, skip=set(range(700, 703)) | {1500, 1900, 1901})
    assert len(v) == 2500 - 6 and np.abs(v).max() > 0.01
    assert np.abs(vh - v).max() < 1e-9 * np.abs(v).max() + 1e-12


def test_velocity_observer_needs_a_model():
    with pytest.raises(ValueError, match="needs model_mass_kg"):
        CompensatorParams(velocity_observer_rad_s=300.0)
    with pytest.raises(ValueError, match="velocity_observer_delay_samples"):
        CompensatorParams(model_mass_kg=1.0, velocity_observer_rad_s=300.0, velocity_observer_delay_samples=-1.0)
