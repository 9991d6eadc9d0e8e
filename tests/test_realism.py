"""The realism model of the rig (haptic.rig), the design for a rig and the runtime safety net
(controllers.passivity): unit checks against hand-computed oracles, and short closed-loop runs.

Tolerances: the rig stage and the net are exact arithmetic on given inputs (compared exactly or to
1e-12); closed-loop felt forces are compared with margins of the physics (the must-show bounds of
the realism issue: 0.10 N felt on a realistic rig, PD + 10 % + 0.01 N), never with pinned digits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.passivity import AxisNet, NetParams
from haptic.bilateral import FREE_SPACE, BilateralLoop, BilateralParams, default_params
from haptic.design import default_design, design_for_rig
from haptic.operator import SpiralPath
from haptic.params import CONTROL_PERIOD_S as DT
from haptic.rig import RIG_PRESETS, RigParams, RigStage, rig_from_options

LIM = [60.0] * 3 + [1.0] * 3


# ------------------------------------------------------------------------------ the rig stage
def test_ideal_builds_no_stage_and_keeps_the_loop():
    assert RIG_PRESETS["ideal"].ideal
    loop = BilateralLoop(default_params("pd_sm"))
    assert loop.rig is None
    assert not RIG_PRESETS["lab-ethercat"].ideal


def test_integer_latency_delays_the_command_by_whole_periods():
    st = RigStage(RigParams(latency_samples=2.0), DT, LIM)
    out = [st.actuate([float(k)] * 6)[0] for k in range(1, 7)]
    assert out == [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]


def test_fractional_latency_interpolates_between_neighbours():
    st = RigStage(RigParams(latency_samples=0.25), DT, LIM)
    out = [st.actuate([float(k)] * 6)[0] for k in range(1, 5)]
    assert out == pytest.approx([0.75, 1.75, 2.75, 3.75], abs=1e-12)


def test_amplifier_limit_clips_and_reset_empties_the_delay_line():
    st = RigStage(RigParams(latency_samples=1.0, motor_limit_scale=0.5), DT, LIM)
    st.actuate([100.0] * 6)
    assert st.actuate([0.0] * 6) == [30.0] * 3 + [0.5] * 3
    st.reset()
    assert st.actuate([5.0] * 6) == [0.0] * 6


def test_encoder_rounds_the_pose_the_law_sees():
    st = RigStage(RigParams(encoder_um=1.0, encoder_urad=10.0), DT, LIM)
    x, _ = st.sense([1.4e-6, -2.6e-6, 0.0, 14e-6, 0.0, 0.0], [0.0] * 6)
    assert x == pytest.approx([1e-6, -3e-6, 0.0, 10e-6, 0.0, 0.0], abs=1e-15)


def test_ft_noise_has_its_rms_bias_and_seed():
    rig = RigParams(ft_noise_mn=5.0, ft_bias_mn=2.0, seed=3)
    a, b = RigStage(rig, DT, LIM), RigStage(rig, DT, LIM)
    fa = np.array([a.sense([0.0] * 6, [1.0] * 6)[1] for _ in range(8192)])
    fb = np.array([b.sense([0.0] * 6, [1.0] * 6)[1] for _ in range(8192)])
    assert np.array_equal(fa, fb)  # seeded: two stages agree bit for bit
    # 8192 samples: the RMS estimate's relative spread is 1/sqrt(2 n) = 0.8 %; 5 % is a wrong sigma
    assert np.std(fa[:, :3], axis=0) == pytest.approx([5e-3] * 3, rel=0.05)
    assert np.mean(fa[:, :3], axis=0) - 1.0 == pytest.approx([2e-3] * 3, abs=5 * 5e-3 / math.sqrt(8192))
    assert np.std(fa[:, 3:], axis=0) == pytest.approx([5e-3 * rig.torque_lever_m] * 3, rel=0.05)


@pytest.mark.parametrize("field,value", [("latency_samples", -1.0), ("encoder_um", math.nan), ("ft_noise_mn", -2.0),
                                         ("motor_limit_scale", 0.0), ("ft_bandwidth_hz", 0.0)])
def test_bad_rig_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        RigParams(**{field: value})


def test_options_override_a_preset():
    r = rig_from_options("lab-ethercat", latency_samples=2.0)
    assert r.name == "custom" and r.latency_samples == 2.0 and r.encoder_um == 1.0
    with pytest.raises(ValueError, match="unknown rig 'nope'"):
        rig_from_options("nope")


# ------------------------------------------------------------------------------ the net, one axis
def _net(**kw) -> AxisNet:
    return AxisNet(NetParams(**kw), DT, 60.0, (0.05, 0.2, 2.8))


def test_a_passive_port_never_trips():
    net = _net()
    rng = np.random.default_rng(0)
    for k in range(20000):  # a damper the hand pushes: power f v = b v^2 >= 0 always
        v = 0.5 * math.sin(2 * math.pi * 1.2 * k * DT) + 1e-3 * rng.standard_normal()
        net.step(10.0 * v, v, 1.0, 2.0, 0.0)
    assert net.trips == 0 and net.target == 0


def test_an_active_port_trips_on_energy_then_the_output_blends_to_pd():
    net = _net()
    k = 0
    while net.trips == 0 and k < 2500:  # a port that pushes the hand: power -b v^2
        v = 0.2
        net.step(-5.0 * v, v, 1.0, 2.0, 0.0)
        k += 1
    assert net.trips == 1 and net.last_trip == "energy" and net.target == 1
    # the credit starts at E_tol = 2 mJ; 0.2 W out of the port spends it in 10 ms = 25 ticks
    assert 25 <= k <= 27
    outs = [net.step(0.0, 0.0, 1.0, 2.0, 0.0) for _ in range(round(NetParams().ramp_s / DT) + 2)]
    assert outs[0] == pytest.approx(1.0 + (1.0 / round(NetParams().ramp_s / DT)), abs=1e-9)
    assert outs[-1] == 2.0  # blended linearly, ends on the PD command exactly


def test_saturation_steps_down_twice_and_the_compensator_returns_only_at_rest():
    net = _net(clear_s=0.1, rest_s=0.02)
    n_ramp = round(0.2 / DT)  # a slow ramp to the limit: no high-frequency content for the other detector
    for k in range(n_ramp + round(NetParams().saturation_s / DT) + 1):
        net.step(0.0, 0.0, 60.0 * min(1.0, k / n_ramp), 0.0, 0.0)
        if net.trips:
            break
    assert k >= n_ramp
    assert net.trips == 1 and net.last_trip == "saturation" and net.target == 1  # the compensator saturated: PD
    for _ in range(round(0.5 / DT)):  # PD stays saturated (ramp, settle, then pd_saturation_s): motors off
        net.step(0.0, 0.0, 0.0, 60.0, 0.0)
    assert net.trips == 2 and net.target == 2
    # moving: back to PD after the quiet time, never to the compensator
    for _ in range(round(1.0 / DT)):
        net.step(0.0, 0.5, 0.0, 0.0, 0.0)
    assert net.target == 1
    realigned = False
    for _ in range(round(1.0 / DT)):
        net.step(0.0, 0.0, 0.0, 0.0, 0.0)
        realigned |= net.realign
    assert net.target == 0 and realigned and net.transitions == 4


def test_a_pd_law_trips_to_motors_off_and_never_to_the_compensator():
    net = AxisNet(NetParams(), DT, 60.0, (0.05, 0.2, 2.8), floor=1)
    assert net.target == 1 and net.step(0.0, 0.0, 5.0, 3.0, -1.0) == 3.0
    for _ in range(200):
        net.step(-5.0, 1.0, 0.0, 3.0, -1.0)
    assert net.target == 2
    for _ in range(round(3.0 / DT)):
        net.step(0.0, 0.0, 0.0, 3.0, -1.0)
    assert net.target == 1  # back to PD, the floor


def _pd_net() -> AxisNet:
    return AxisNet(NetParams(), DT, 60.0, (0.05, 0.2, 2.8), floor=1)


def _saturate(net: AxisNet, hold_s: float) -> int:
    """A slow ramp to the limit (no content above 50 Hz), held ``hold_s``, a slow ramp back; trips."""
    n_ramp = round(0.2 / DT)
    seq = ([60.0 * k / n_ramp for k in range(n_ramp)] + [60.0] * round(hold_s / DT)
           + [60.0 * (1 - k / n_ramp) for k in range(n_ramp)])
    for f in seq:
        net.step(1.0, 0.1, 0.0, f, 0.0)  # the hand pushes along the motion: power in, no energy trip
    return net.trips


def test_a_pd_rides_through_a_fast_motions_saturation_and_not_through_a_lasting_one():
    p = NetParams()
    assert p.saturation_s < p.pd_saturation_s
    # a hand's periodic motion keeps the motors at the limit for part of a half period (0.13 s at 2.4 Hz)
    assert _saturate(_pd_net(), 0.5 * p.pd_saturation_s) == 0
    net = _pd_net()
    assert _saturate(net, 2.0 * p.pd_saturation_s) == 1 and net.target == 2 and net.last_trip == "saturation"


def test_the_oscillation_detector_sees_what_the_motors_can_apply():
    # a demand swinging far beyond the limit at a hand's frequency is clipped before the high-pass: a
    # 2.4 Hz, 300 N demand (unclipped, its slope leaks ~14 N through the 50 Hz high-pass) does not trip
    # it, a 20 N swing at 160 Hz does (the saturation detector held off: only this detector can trip)
    def run(freq, amp, ticks):
        net = AxisNet(NetParams(pd_saturation_s=1.0), DT, 60.0, (0.05, 0.2, 2.8), floor=1)
        for k in range(ticks):
            net.step(0.0, 0.0, 0.0, amp * math.sin(2 * math.pi * freq * k * DT), 0.0)
            if net.trips:
                return net.last_trip
        return ""

    assert run(2.4, 300.0, round(0.1 / DT)) == ""
    assert run(160.0, 20.0, round(0.1 / DT)) == "oscillation"


def test_after_a_fallback_the_lower_level_is_credited_what_the_mechanism_stores():
    # the compensator trips (energy) with the axis moving at 1 m/s; the PD level's observer restarts from
    # the energy its mechanism stores, 1/2 m_store v^2 + E_tol: handing that back is passive, more is not
    net = AxisNet(NetParams(), DT, 60.0, (0.05, 0.2, 2.8))
    while net.trips == 0:
        net.step(-5.0, 0.2, 0.0, 0.0, 0.0)
    v = 1.0
    for _ in range(net.settle):
        net.step(0.0, v, 0.0, 0.0, 0.0)
    credit = 0.5 * net.m_store[1] * v * v + net.e_tols[1]
    p_out = 10.0  # W back to the hand
    k = 0
    while net.trips == 1 and k < 10 * round(credit / p_out / DT):
        net.step(-p_out / v, v, 0.0, 0.0, 0.0)
        k += 1
    assert net.trips == 2 and net.last_trip == "energy"
    assert k == pytest.approx(credit / p_out / DT, abs=2)


# ------------------------------------------------------------------------------ closed loop
@pytest.fixture(scope="module")
def short_spiral():
    return SpiralPath(turns=1.0, frequency_hz=1.2, radius_start_m=0.05, radius_end_m=0.1, advance_m=0.05,
                      ramp_s=0.3).sample(DT)


def _felt(params, traj) -> tuple[np.ndarray, BilateralLoop]:
    loop = BilateralLoop(params, traj, environment=FREE_SPACE)
    rec = loop.run()
    return np.abs(rec.f_o[:, :3]).max(axis=0), loop


def test_the_net_never_changes_an_ideal_run(short_spiral):
    with_net, lw = _felt(default_params("pd_sm"), short_spiral)
    without, _ = _felt(default_params("pd_sm").replace(net=None), short_spiral)
    assert lw.law.net_summary()["fell_back"] is False
    assert np.array_equal(with_net, without)


def test_the_ideal_design_on_a_late_rig_falls_back_to_pd_and_feels_no_more(short_spiral):
    lab = RIG_PRESETS["lab-ethercat"]
    pd, _ = _felt(default_params("pd").replace(rig=lab), short_spiral)
    sm, loop = _felt(default_params("pd_sm").replace(rig=lab), short_spiral)
    unguarded, _ = _felt(default_params("pd_sm").replace(rig=lab, net=None), short_spiral)
    net = loop.law.net_summary()
    assert net["fell_back"] and set(net["last_cause"][:3]) <= {"energy", "saturation", "oscillation"}
    assert (sm <= 1.1 * pd + 0.01).all(), (sm, pd)
    assert unguarded.max() > 0.1  # unguarded, the same run limit-cycles beyond the realistic-rig bound


def test_a_design_for_the_rig_holds_it(short_spiral):
    lab = RIG_PRESETS["lab-ethercat"]
    d = design_for_rig(lab)
    sm, loop = _felt(BilateralParams.from_design("pd_sm", d, rig=lab), short_spiral)
    assert not loop.law.net_summary()["fell_back"]
    assert (sm <= 0.10).all(), sm


def test_the_lab_design_meets_the_realistic_rig_targets_on_the_table1_spiral():
    """The issue's realistic rig (lab-ethercat: one period, 1 um, 5 mN), the design made for it, the
    default spiral: PD + SM felt <= 0.10 N, felt above 50 Hz <= 5 mN and motor above 50 Hz <= 0.5 N
    on X, Y and Z. Y's motor carried 0.96 N with the filtered difference (encoder counts times K_v
    1238); the velocity observer of the rig design is what brings it under 0.5 N."""
    from haptic.experiments.table1 import run_table1

    lab = RIG_PRESETS["lab-ethercat"]
    d = design_for_rig(lab)
    assert all(c.velocity_observer_rad_s > 0 for c in d.compensator)
    from haptic.design import rig_delay_s

    assert all(c.velocity_observer_delay_samples == pytest.approx(rig_delay_s(lab) / DT) for c in d.compensator)
    c = run_table1(rig=lab, configs=("pd_sm",))["configs"]["pd_sm"]
    assert max(c["max"][:3]) <= 0.10, c["max"][:3]
    assert max(c["chatter_felt_rms_n"][:3]) <= 0.005, c["chatter_felt_rms_n"][:3]
    assert max(c["chatter_motor_rms_n"][:3]) <= 0.5, c["chatter_motor_rms_n"][:3]
    assert not c["net"]["fell_back"]


def test_design_for_the_ideal_rig_is_the_default_design_and_a_slow_rig_is_refused():
    assert design_for_rig(RIG_PRESETS["ideal"]) == default_design()
    with pytest.raises(ValueError, match=r"rig 'usb-1khz'.*too slow for the compensator on x"):
        design_for_rig(RIG_PRESETS["usb-1khz"])


def test_an_observer_design_keeps_its_compensator_where_the_linearised_loop_holds_the_stribeck_floor():
    """The 60 deg rule refuses a 2-period rig (X: K_v 304 < slope 329); with the observer the gain is raised
    to RIG_STRIBECK_GAIN_RATIO x the slope and kept because the linearised loop (the observer in it) holds
    RIG_DELAY_MARGIN_SAMPLES beyond the rig's latency; a 4-period rig fails that check and is refused."""
    from haptic.design import RIG_DELAY_MARGIN_SAMPLES, RIG_STRIBECK_GAIN_RATIO
    from haptic.experiments.stress import cell_rig
    from haptic.margins import axis_rho
    from haptic.params import MASTER_AXES

    two = cell_rig({"latency_samples": 2.0, "encoder_um": 3.0, "ft_noise_mn": 10.0})
    d = design_for_rig(two, grip_scale_max=3.0)
    for i in range(3):
        p = MASTER_AXES[i]
        kv = d.compensator[i].switching_gain_n / d.compensator[i].boundary_layer_m_per_s
        assert kv == pytest.approx(RIG_STRIBECK_GAIN_RATIO * 0.65 * p.stribeck_n / p.stribeck_velocity_m_per_s)
        for g in (0.5, 1.0, 3.0):  # what the rule checked, through the margins command's own function
            assert axis_rho(d, i, two, extra_samples=RIG_DELAY_MARGIN_SAMPLES, grip_scale=g)[0] < 1.0
    # the lab rig's gains come from the 60 deg rule as before (above the slope: the floor does not act;
    # Y's 1238 is 1.25 x its slope 992 only by coincidence of the rule)
    lab = design_for_rig(RIG_PRESETS["lab-ethercat"])
    for c, p in zip(lab.compensator[:3], MASTER_AXES[:3]):
        slope = 0.65 * p.stribeck_n / p.stribeck_velocity_m_per_s
        kv = c.switching_gain_n / c.boundary_layer_m_per_s
        assert kv > slope and kv != pytest.approx(RIG_STRIBECK_GAIN_RATIO * slope, rel=1e-9)
    four = cell_rig({"latency_samples": 4.0, "encoder_um": 10.0, "ft_noise_mn": 20.0})
    with pytest.raises(ValueError, match=r"too slow for the compensator on x.*linearised loop is unstable"):
        design_for_rig(four, grip_scale_max=3.0)


def test_a_felt_limit_cycle_trips_and_a_step_does_not():
    net = _net()
    for k in range(200):  # a 0.1 N step into the port (a contact): one swing, no alternation
        net.step(0.1 if k > 20 else 0.0, 0.0, 0.0, 0.0, 0.0)
    assert net.trips == 0
    k = 0
    while net.trips == 0 and k < 500:  # 0.3 N at 125 Hz: a limit cycle as the hand would feel it
        net.step(0.3 * math.sin(2 * math.pi * 125.0 * k * DT), 0.0, 0.0, 0.0, 0.0)
        k += 1
    assert net.last_trip == "oscillation" and k < round(0.04 / DT)  # caught within five cycles (40 ms)


# ------------------------------------------------------------------------------ margins
def test_margins_of_the_lab_design_and_the_firm_grip_design():
    from haptic.margins import axis_rho, design_margins

    lab = RIG_PRESETS["lab-ethercat"]
    d1, d3 = design_for_rig(lab), design_for_rig(lab, grip_scale_max=3.0)
    m1, m3 = design_margins(d1, lab), design_margins(d3, lab)
    # the design hand's grip: stable at the rig's own latency with at least half a period to spare
    assert all(r["stable"] and r["delay_margin_samples"]["grip x1"] > 0.5 for r in m1["axes"].values())
    # a firm grip (x3) is beyond the lab design and within the firm-grip design (heavier rendered mass)
    assert all(r["delay_margin_samples"]["grip x3"] is None for r in m1["axes"].values())
    assert m3["worst_delay_margin_samples"] is not None and m3["worst_delay_margin_samples"] > 0.5
    assert all(r.mass_kg > 0.1 for r in d3.reference[:3])
    # the margin is where the linearised loop crosses 1: just inside stable, just beyond not
    dm = m3["axes"]["x"]["delay_margin_samples"]["grip x1"]
    assert axis_rho(d3, 0, lab, extra_samples=dm)[0] < 1.0 < axis_rho(d3, 0, lab, extra_samples=dm + 0.05)[0]


def test_analyze_design_prints_margins_and_table1_rig_options_are_checked(capsys):
    from haptic.cli import main
    assert main(["analyze", "--design", "--rig", "lab-ethercat"]) == 0
    out = capsys.readouterr().out
    assert "delay margin [periods]" in out and "predicted onset" in out and "UNSTABLE at the firmest grip" in out
    for argv, opt in ((["table1", "--latency-samples", "-1"], "--latency-samples"),
                      (["table1", "--encoder-um", "nan"], "--encoder-um"),
                      (["table1", "--rig", "usb-1khz", "--quiet"], "usb-1khz"),
                      (["table1", "--grip-damping-scale", "0"], "--grip-damping-scale"),
                      (["table1", "--design-grip-max", "0"], "--design-grip-max"),
                      (["table1", "--rig", "lab-ethercat", "--rig-seed", "-5"], "--rig-seed")):
        assert main(argv) == 2, argv
        assert opt in capsys.readouterr().err


# ------------------------------------------------------------------------------ the stress grid
def test_stress_verdicts_and_one_real_cell():
    from haptic.experiments.stress import (
        cell_verdict,
        print_stress,
        run_stress,
        stress_cells,
    )
    from haptic.experiments.table1 import HandPathSpec, run_table1

    def cfg(sm, pd, off):
        return {"pd_sm": {"max": sm}, "pd": {"max": pd}, "none": {"max": off}}

    assert cell_verdict(cfg([0.05] * 3, [0.7] * 3, [9.0] * 3)) == (True, [])
    ok, why = cell_verdict(cfg([0.8, 0.05, math.nan], [0.7] * 3, [9.0] * 3))
    assert not ok and why[0].startswith("X 0.800 N > 1.1 x PD") and why[1] == "Z diverged"
    assert len(stress_cells()) == 48
    lab = RIG_PRESETS["lab-ethercat"]
    cell = {"latency_samples": 1.0, "encoder_um": 1.0, "ft_noise_mn": 5.0, "grip_damping_scale": 1.0,
            "grip_stiffness_scale": 1.0, "spiral_freq_hz": 1.2}
    res = run_stress(lambda c, rig: run_table1(path=HandPathSpec(turns=1.0), rig=rig, design_rig=lab)["configs"],
                     design_rig=lab, cells=[cell], design_grip_max=1.0)
    assert res["n"] == 1 and res["passed"] == 1, res["cells"][0]["why"]
    import io

    buf = io.StringIO()
    print_stress(res, buf)
    assert "stress verdict: 1/1 PASS" in buf.getvalue()


def test_the_page_shows_the_net():
    from viewer.server import _net_line

    assert _net_line(None, "pd_sm") == "" and _net_line((0, 0, 0), "none") == ""
    assert _net_line((0, 1, 2), "pd_sm") == "safety net: x compensator · y **PD** (fell back) · z **motors off** (fell back)  \n"
    assert _net_line((1, 1, 2), "pd") == "safety net: x PD · y PD · z **motors off** (fell back)  \n"
