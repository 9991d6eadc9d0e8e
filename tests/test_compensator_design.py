"""Compensator design (issue 9): the pulses' measurement path, the gain rules, the chosen design."""

import pytest

from haptic.experiments.pulses import make_plant, run_pulse
from haptic.params import COMPENSATOR_PRESETS, PAPER_SIMULINK_COMPENSATOR


@pytest.mark.parametrize("amplitude_n, max_rel", [(0.1, 0.01), (0.01, 0.03)])
def test_paper_pulses_track_with_three_feedthrough_velocity_filters(amplitude_n, max_rel):
    # Paper settings (Gamma 0.5 N, T_f 1 ms, T_v 0.1 ms) on the 1-DOF smooth-friction model with the
    # three velocity filters of Sect. 4.2 in the feedthrough form (erratum 13).
    plant = make_plant("1dof", friction="smooth")
    cp = COMPENSATOR_PRESETS["paper_feedthrough"]
    assert cp is PAPER_SIMULINK_COMPENSATOR and cp.velocity_filter_stages == 3
    r = run_pulse(plant, amplitude_n, compensator=cp, keep_signals=False)
    assert r.tracking_error_rms_rel <= max_rel
    assert r.steady_velocity_m_per_s == pytest.approx(r.reference_velocity_m_per_s, rel=0.005)


def test_three_strictly_proper_velocity_filters_do_not_track():
    # The counter-example of erratum 13: the same law with one sample of delay per stage.
    plant = make_plant("1dof", friction="smooth")
    cp = COMPENSATOR_PRESETS["paper"].replace(velocity_filter_stages=3)
    r = run_pulse(plant, 0.1, compensator=cp, keep_signals=False)
    assert r.tracking_error_rms_rel > 0.2


# ---------------------------------------------------------------------------------------------
# controllers.design: the gain rules against closed forms and the linearised loop
import math

import numpy as np
from scipy import signal

from controllers import CompensatorParams, PDParams
from controllers.design import (
    ROTATION_ENVELOPE,
    TRANSLATION_ENVELOPE,
    OperatingEnvelope,
    check_envelope_feasible,
    compensator_for_axis,
    kp_from_grip_margin,
    linearised_loop_spectral_radius,
    pd_params_for_axis,
    spiral_envelope,
    velocity_loop_bandwidth_rad_s,
    velocity_loop_delay_s,
)
from controllers.velocity import velocity_filter_coefficients

TS = 4e-4
X = dict(mass_kg=0.883589, damping_n_s_per_m=2.553179, coulomb_n=0.35932, stribeck_n=1.32501,
         stribeck_velocity_m_per_s=0.002617, offset_n=0.069683)
REF = dict(reference_mass_kg=0.05, reference_damping_n_s_per_m=0.4)


@pytest.mark.parametrize("form, stages", [("feedthrough", 1), ("strictly_proper", 1), ("strictly_proper", 3)])
def test_velocity_loop_delay_is_the_low_frequency_group_delay(form, stages):
    # Oracle: the phase of the differencing + filters + ZOH at 1 Hz, converted to a dead time.
    a, bn, bp = velocity_filter_coefficients(1e-4, TS, form)
    w = 2 * math.pi * 1.0
    z = np.exp(1j * w * TS)
    h = ((1 - 1 / z) / TS) * ((bn + bp / z) / (1 - a / z)) ** stages * (1 - 1 / z) / (1j * w * TS)
    delay = -np.angle(h / (1j * w)) / w
    assert velocity_loop_delay_s(TS, 1e-4, stages, form) == pytest.approx(delay, rel=1e-3)


def test_bandwidth_gives_the_phase_margin():
    tau = velocity_loop_delay_s(TS)
    wc = velocity_loop_bandwidth_rad_s(tau, 60.0)
    phase = -90.0 - math.degrees(wc * tau)  # K_v e^{-s tau}/(m s) at w_c
    assert 180.0 + phase == pytest.approx(60.0)
    assert wc == pytest.approx(1285.0, rel=1e-3)


def test_pd_rules():
    pd = pd_params_for_axis(reference_mass_kg=0.05, grip_damping_n_s_per_m=10.0, dt_s=TS)
    assert pd.kp == pytest.approx(kp_from_grip_margin(0.05, 10.0, TS)) == pytest.approx(11.5)
    assert pd.kd_s * 10.0 / 0.05 == pytest.approx(0.5)  # derivative loop gain through the grip
    wc = velocity_loop_bandwidth_rad_s(velocity_loop_delay_s(TS))
    # the filtered K_p path crosses over a factor 4 below the velocity loop
    assert math.sqrt(pd.kp / pd.proportional_filter_tau_s * 10.0 / 0.05) == pytest.approx(wc / 4)
    rot = pd_params_for_axis(reference_mass_kg=1e-4, grip_damping_n_s_per_m=0.02, dt_s=TS)
    assert rot.kd_s == pytest.approx(pd.kd_s) and rot.proportional_filter_tau_s == pytest.approx(pd.proportional_filter_tau_s)


def test_compensator_rule_for_x():
    c = compensator_for_axis(**X, **REF, dt_s=TS, envelope=TRANSLATION_ENVELOPE)
    wc = velocity_loop_bandwidth_rad_s(velocity_loop_delay_s(TS))
    assert c.variant == "boundary" and c.velocity_filter_form == "feedthrough"
    assert c.switching_gain_n / c.boundary_layer_m_per_s == pytest.approx(X["mass_kg"] * wc)
    assert c.relay_filter_tau_s == pytest.approx(5.0 / wc)
    env = TRANSLATION_ENVELOPE
    assert c.switching_gain_n == pytest.approx(  # Eq. 36 over the envelope
        1.2 * (X["coulomb_n"] + X["stribeck_n"]) + (X["mass_kg"] - 0.05) * env.max_acceleration_m_per_s2
        + (X["damping_n_s_per_m"] - 0.4) * env.max_velocity_m_per_s)
    assert c.has_feedforward and not c.inertia_feedforward
    assert (c.model_coulomb_n, c.model_stribeck_n, c.model_offset_n) == (X["coulomb_n"], X["stribeck_n"], X["offset_n"])
    # a fast envelope makes the integrator-rate term win
    fast = OperatingEnvelope(max_velocity_m_per_s=2.0, max_acceleration_m_per_s2=16.0, max_jerk_m_per_s3=10000.0,
                             max_frequency_hz=2.0)
    cf = compensator_for_axis(**X, **REF, dt_s=TS, envelope=fast)
    assert cf.switching_gain_n == pytest.approx((X["mass_kg"] - 0.05) * 10000.0 * cf.relay_filter_tau_s
                                                + (X["damping_n_s_per_m"] - 0.4) * 16.0 * cf.relay_filter_tau_s)


def test_design_is_stable_and_the_old_gains_are_not_in_the_linearised_loop():
    pd = pd_params_for_axis(reference_mass_kg=0.05, grip_damping_n_s_per_m=10.0, dt_s=TS)
    c = compensator_for_axis(**X, **REF, dt_s=TS, envelope=TRANSLATION_ENVELOPE)
    stribeck = X["damping_n_s_per_m"] - 0.65 * X["stribeck_n"] / X["stribeck_velocity_m_per_s"]
    for nu in (X["damping_n_s_per_m"], stribeck):  # also with the Stribeck curve's negative slope
        for kg, bg, mh in ((500.0, 10.0, 0.5), (1000.0, 10.0, 2.0), (250.0, 10.0, 0.3)):
            rho, _ = linearised_loop_spectral_radius(
                mass_kg=X["mass_kg"], damping_n_s_per_m=nu, pd=pd, compensator=c, **REF, dt_s=TS,
                hand_mass_kg=mh, grip_stiffness_n_per_m=kg, grip_damping_n_s_per_m=bg)
            assert rho < 1.0
    old = CompensatorParams(variant="boundary", switching_gain_n=2.70, relay_filter_tau_s=0.02,
                            boundary_layer_m_per_s=2 * 0.002617)
    rho, f = linearised_loop_spectral_radius(mass_kg=X["mass_kg"], damping_n_s_per_m=X["damping_n_s_per_m"],
                                             pd=PDParams(kp=11.5, kd_s=0.0354), compensator=old, **REF, dt_s=TS)
    assert rho > 1.2 and 150.0 < f < 300.0  # the measured 115-160 Hz chatter is this mode, saturated


def test_envelope_helpers():
    e = spiral_envelope(1.6, 0.25, 16.0)
    w = 2 * math.pi * 1.6
    assert e.max_acceleration_m_per_s2 == 16.0
    assert e.max_jerk_m_per_s3 == pytest.approx(w * 16.0)
    assert e.max_velocity_m_per_s == pytest.approx(0.25 * math.sqrt(16.0 / 0.25))
    need = check_envelope_feasible(mass_kg=2.653, damping_n_s_per_m=8.0, coulomb_n=1.1, stribeck_n=4.0,
                                   motor_limit_n=60.0, envelope=TRANSLATION_ENVELOPE)
    assert need == pytest.approx(math.hypot(2.653 * 16.0, 8.0 * 2.0) + 5.1)
    with pytest.raises(ValueError, match="60 N limit"):
        check_envelope_feasible(mass_kg=5.0, damping_n_s_per_m=8.0, coulomb_n=1.1, stribeck_n=4.0,
                                motor_limit_n=60.0, envelope=TRANSLATION_ENVELOPE)
    assert ROTATION_ENVELOPE.max_frequency_hz == 1.0


@pytest.mark.parametrize("kwargs, needle", [
    (dict(mass_kg=-1.0), "mass_kg"),
    (dict(variant="bogus"), "bogus"),
    (dict(stribeck_n=50.0), "Stribeck slope"),
    (dict(offset_n=math.nan), "offset_n"),
])
def test_compensator_rule_rejects_bad_input(kwargs, needle):
    args = dict(X, **REF, dt_s=TS, envelope=TRANSLATION_ENVELOPE)
    args.update(kwargs)
    with pytest.raises(ValueError, match=needle):
        compensator_for_axis(**args)


@pytest.mark.parametrize("variant", ["relay", "plain", "eqest", "boundary", "super_twisting", "adaptive", "dob"])
def test_every_variant_gets_params_from_the_one_rule_set(variant):
    c = compensator_for_axis(**X, **REF, dt_s=TS, envelope=TRANSLATION_ENVELOPE, variant=variant)
    assert c.variant == variant
    if variant == "adaptive":
        assert c.adaptive_gain_min_n < c.switching_gain_n < c.adaptive_gain_max_n


def _design_params(mode):
    from haptic.experiments.table1 import default_params
    from haptic.params import MASTER_AXES, REFERENCE_AXES

    base = default_params(mode)
    hand = base.hand
    offs = base.axis_mass_offsets_kg  # calibrated extra mass per axis
    comp, pds = [], []
    for i, p in enumerate(MASTER_AXES):
        r = REFERENCE_AXES[i]
        comp.append(compensator_for_axis(
            mass_kg=p.mass_kg + offs[i], damping_n_s_per_m=p.damping_n_s_per_m, coulomb_n=p.coulomb_n,
            stribeck_n=p.stribeck_n, stribeck_velocity_m_per_s=p.stribeck_velocity_m_per_s, offset_n=p.offset_n,
            reference_mass_kg=r.mass_kg, reference_damping_n_s_per_m=r.damping_n_s_per_m, dt_s=TS,
            envelope=TRANSLATION_ENVELOPE if i < 3 else ROTATION_ENVELOPE))
        bg = hand.grip_damping_n_s_per_m if i < 3 else hand.grip_damping_n_m_s_per_rad
        pds.append(pd_params_for_axis(reference_mass_kg=r.mass_kg, grip_damping_n_s_per_m=bg, dt_s=TS))
    return base.replace(compensator=tuple(comp), pd=tuple(pds))


@pytest.mark.slow
def test_design_beats_table1_without_chatter_on_the_default_spiral():
    from haptic.experiments.table1 import PAPER_TABLE1_N, run_config, spiral_trajectory
    from haptic.metrics import high_frequency_rms

    _, log = run_config("pd_sm", spiral_trajectory(), _design_params("pd_sm"))
    felt = np.abs(log.f_o[:, :3]).max(axis=0)
    assert (felt <= np.array(PAPER_TABLE1_N["pd_sm"])).all(), felt
    assert (high_frequency_rms(log.f_o[:, :3], log.dt_s) <= 0.005).all()
    assert (high_frequency_rms(log.f_act[:, :3], log.dt_s) <= 0.5).all()


def test_design_preset_tracks_pulses_down_to_one_millinewton():
    # No grip loop in the pulse experiment: the design's fast linear velocity loop + friction
    # feed-forward tracks where the paper's relay law breaks down (65.8 % at 0.005 N, 40.8 % at 0.001 N).
    plant = make_plant("1dof", friction="smooth")
    r = run_pulse(plant, 0.001, compensator=COMPENSATOR_PRESETS["design"], keep_signals=False)
    assert r.tracking_error_rms_rel < 0.01
    assert r.steady_velocity_m_per_s == pytest.approx(r.reference_velocity_m_per_s, rel=0.005)


def test_rotational_design_is_stable_with_the_wrist_hand():
    pd = pd_params_for_axis(reference_mass_kg=1e-4, grip_damping_n_s_per_m=0.02, dt_s=TS)
    c = compensator_for_axis(mass_kg=2e-3, damping_n_s_per_m=5e-3, coulomb_n=4e-3, stribeck_n=1e-2,
                             stribeck_velocity_m_per_s=0.05, reference_mass_kg=1e-4, reference_damping_n_s_per_m=8e-4,
                             dt_s=TS, envelope=ROTATION_ENVELOPE)
    for inertia in (2e-3, 5e-4):  # the assumed gimbal inertia, and 4x lighter
        rho, _ = linearised_loop_spectral_radius(
            mass_kg=inertia, damping_n_s_per_m=5e-3 - 0.65 * 1e-2 / 0.05, pd=pd, compensator=c,
            reference_mass_kg=1e-4, reference_damping_n_s_per_m=8e-4, dt_s=TS, hand_mass_kg=5e-4,
            muscle_stiffness_n_per_m=2.0, muscle_damping_n_s_per_m=0.1, grip_stiffness_n_per_m=1.0,
            grip_damping_n_s_per_m=0.02)
        assert rho < 1.0
