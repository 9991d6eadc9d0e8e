"""Bilateral loop: order of operations, transparency on short runs, bad input, bench keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptic.bench import bench_bilateral
from haptic.bilateral import BilateralLoop, BilateralParams, SlaveEnvironment
from haptic.design import kd_from_grip_mode, kp_from_grip_margin
from haptic.experiments.table1 import default_params
from haptic.operator import SpiralPath, Trajectory, hold_still
from haptic.scaling import AxisScaling, BilateralScaling, LinearScale

DT = 4e-4


@pytest.fixture(scope="module")
def short_spiral():
    return SpiralPath(turns=1.0, frequency_hz=1.2, radius_start_m=0.05, radius_end_m=0.1, advance_m=0.05,
                      ramp_s=0.3).sample(DT)


@pytest.fixture(scope="module")
def loop_pd(short_spiral):
    return BilateralLoop(default_params("pd"), short_spiral)


def test_slave_follows_scaled_master(loop_pd):
    log = loop_pd.run()
    assert log.n_steps == loop_pd.trajectory.n_steps
    ex = log.x_s[:, :3] - 1e-4 * log.x_m[:, :3]
    assert np.abs(ex).max() < 50e-9  # tens of nm on ~10 um of slave motion
    assert np.abs(log.x_s[:, :3]).max() > 5e-6
    assert log.slave_clamps == 0
    # Free space: nothing to feel from the slave.
    assert np.abs(log.f_rm).max() == 0.0


def test_force_reduction_ordering_on_a_short_spiral(short_spiral):
    peaks = {}
    for mode in ("none", "pd", "pd_sm"):
        log = BilateralLoop(default_params(mode), short_spiral).run()
        peaks[mode] = np.abs(log.f_o[:, :3]).max(axis=0)
    assert np.all(peaks["none"] > 3.0 * peaks["pd"])
    assert np.all(peaks["pd"] > 3.0 * peaks["pd_sm"])
    assert np.all(peaks["pd_sm"] < 0.2)  # the Table 1 band, on one short turn


def test_motors_off_means_no_current(short_spiral):
    loop = BilateralLoop(default_params("none"), hold_still(0.02, DT))
    loop.run()
    np.testing.assert_allclose(loop.sim.motor_force(), 0.0, atol=1e-12)


def test_wall_contact_feels_scaled_stiffness():
    # Push 2 cm past the wall (0.30 m of master travel) and hold; PD should render ~1 kN/m.
    n = int(2.5 / DT)
    t = np.arange(n) * DT
    u = np.clip(t / 1.5, 0, 1)
    x = 0.32 * u**3 * (10 - 15 * u + 6 * u * u)
    pos = np.zeros((n, 6))
    pos[:, 0] = x
    loop = BilateralLoop(default_params("pd"), Trajectory.from_positions(pos, DT))
    log = loop.run()
    fr = log.f_r[-1, 0]
    assert fr > 1e-3  # the slave pushes the wall with mN
    assert log.f_o[-1, 0] == pytest.approx(1e3 * fr, rel=0.05)  # F_o = alpha_f F_r
    pen_master = log.x_m[-1, 0] - 0.30
    assert log.f_o[-1, 0] / pen_master == pytest.approx(1000.0, rel=0.1)


def test_slave_command_beyond_stroke_is_clamped_and_reported():
    # alpha_p = 1e-3 makes 0.1 m of master travel 100 um: beyond the +-50 um stroke.
    sc = BilateralScaling(
        position=AxisScaling(translation=LinearScale(gain=1e-3), rotation=LinearScale(gain=4e-3)),
        force=AxisScaling(translation=LinearScale(gain=1e3), rotation=LinearScale(gain=1e3)),
    )
    pos = np.zeros((int(1.0 / DT), 6))
    u = np.clip(np.arange(pos.shape[0]) * DT / 0.8, 0, 1)
    pos[:, 1] = 0.1 * u**3 * (10 - 15 * u + 6 * u * u)
    p = default_params("pd").replace(scaling=sc)
    loop = BilateralLoop(p, Trajectory.from_positions(pos, DT), environment=SlaveEnvironment(enabled=False))
    log = loop.run()
    assert log.slave_clamps > 0
    assert np.abs(log.x_s_ref[:, 1]).max() <= 5e-5 * (1 + 1e-12)
    assert np.isfinite(log.x_s).all()


def test_bad_parameters_are_clear_errors():
    with pytest.raises(ValueError, match="mode"):
        BilateralParams(mode="pid")
    with pytest.raises(ValueError):
        BilateralParams(pd=(default_params("pd").pd[0],) * 5)
    with pytest.raises(ValueError):
        BilateralParams(slave_force_filter_tau_s=math.nan)
    with pytest.raises(ValueError, match="gain"):
        LinearScale(gain=0.0)
    with pytest.raises(ValueError, match="scene has no slave"):
        from haptic.master import MasterSim

        BilateralLoop(sim=MasterSim(scene="scene_master.xml"))


def test_gain_rules():
    assert kp_from_grip_margin(0.05, 10.0, 4e-4) == pytest.approx(11.5)
    assert kd_from_grip_mode(11.5, 0.05, 500.0) == pytest.approx(12.5 / math.sqrt(12.5 * 500.0 / 0.05))


def test_paper_compensator_limit_cycles_without_derivative_action(short_spiral):
    """The notes' pitfall, kept visible: Gamma 0.5 N / T_f 1 ms and K_d = 0 is worse than PD alone."""
    from controllers import PDParams

    # the safety net off: the pitfall itself (with the net the loop falls back to PD: tests/test_realism.py)
    p = BilateralParams(mode="pd_sm", pd=(PDParams(kp=11.5),) * 6, axis_mass_offsets_kg=default_params("pd").axis_mass_offsets_kg,
                        net=None)
    f_sm = np.abs(BilateralLoop(p, short_spiral).run().f_o[:, :3]).max()
    f_pd = np.abs(BilateralLoop(p.replace(mode="pd"), short_spiral).run().f_o[:, :3]).max()
    assert f_sm > f_pd


def test_bench_keys():
    r = bench_bilateral(n_steps=300)
    for k in ("bilateral_us_per_step", "physics_us_per_step_combined", "bilateral_over_physics"):
        assert math.isfinite(r[k]) and r[k] > 0


def test_calibrated_mass_offsets_are_not_applied_twice_on_a_shared_sim():
    p = default_params("pd")
    a = BilateralLoop(p, hold_still(0.01, DT))
    arm = a.model.dof_armature.copy()
    BilateralLoop(p, hold_still(0.01, DT), sim=a.sim)
    np.testing.assert_array_equal(a.model.dof_armature, arm)
