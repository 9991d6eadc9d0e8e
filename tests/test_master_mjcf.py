"""The master MJCF and MasterSim: the model compiles and steps cleanly, the X axis reproduces the
identified plant (Appendix A), the other axes match their (assumed) parameters, and the friction
laws behave as measured in the notes (section 6)."""

from __future__ import annotations

import math
import re

import mujoco
import numpy as np
import pytest

from haptic.assets import load_model, mjcf_path
from haptic.friction import friction_force
from haptic.master import MasterSim
from haptic.params import AXIS_NAMES, MASTER_AXES, X_AXIS_IDENTIFIED

X = 0
OFF_X = X_AXIS_IDENTIFIED.offset_n


def _axis_dofs(model) -> list[int]:
    return [int(model.jnt_dofadr[model.joint(n).id]) for n in AXIS_NAMES]


def _full_mass_matrix(model, data) -> np.ndarray:
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


# ---------------------------------------------------------------------------- the files


@pytest.mark.parametrize("name", ["master.xml", "scene_master.xml"])
def test_files_compile(name):
    model = load_model(name)
    assert model.nv == 6 and model.nu == 6
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "home") >= 0


def test_scene_options():
    model = load_model("scene_master.xml")
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.timestep == pytest.approx(1e-4)


def test_random_controls_step_without_warnings():
    model = load_model("scene_master.xml")
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    lo, hi = model.actuator_ctrlrange.T
    for _ in range(200):
        data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data, 20)
    assert [w.number for w in data.warning] == [0] * len(data.warning)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()


def test_names_follow_convention():
    model = load_model("master.xml")
    names = lambda obj, n: [mujoco.mj_id2name(model, obj, i) for i in range(n)]  # noqa: E731
    O = mujoco.mjtObj
    assert sorted(names(O.mjOBJ_JOINT, model.njnt)) == sorted(AXIS_NAMES)
    assert names(O.mjOBJ_ACTUATOR, model.nu) == [f"motor_{a}" for a in AXIS_NAMES]
    sensors = names(O.mjOBJ_SENSOR, model.nsensor)
    assert sensors == (
        [f"{a}_pos" for a in AXIS_NAMES]
        + [f"{a}_vel" for a in AXIS_NAMES]
        + [f"motor_{a}_frc" for a in AXIS_NAMES]
        + ["ft_force", "ft_torque"]
    )
    snake = re.compile(r"^[a-z][a-z0-9_]*$")
    for obj, n in [(O.mjOBJ_BODY, model.nbody), (O.mjOBJ_GEOM, model.ngeom), (O.mjOBJ_SITE, model.nsite)]:
        for i, name in enumerate(names(obj, n)):
            if obj == O.mjOBJ_BODY and i == 0:
                continue  # world
            assert name and snake.match(name), (obj, i, name)
    # Every sensor of a joint or motor sits on the one its name says.
    for a in AXIS_NAMES:
        assert model.sensor(f"{a}_pos").objid[0] == model.joint(a).id
        assert model.actuator(f"motor_{a}").trnid[0] == model.joint(a).id


def test_joint_ranges():
    model = load_model("master.xml")
    for a in ("x", "y", "z"):
        assert model.jnt_type[model.joint(a).id] == mujoco.mjtJoint.mjJNT_SLIDE
        np.testing.assert_allclose(model.joint(a).range, [-0.4, 0.4])
    for a in ("roll", "pitch", "yaw"):
        assert model.jnt_type[model.joint(a).id] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(model.joint(a).range, [-math.pi / 3, math.pi / 3], rtol=1e-9)


def test_model_parameters_match_params():
    """The MJCF carries the same damping and static friction as haptic.params (for standalone use)."""
    model = load_model("master.xml")
    for a, p in zip(AXIS_NAMES, MASTER_AXES):
        dof = model.jnt_dofadr[model.joint(a).id]
        assert model.dof_damping[dof] == pytest.approx(p.damping_n_s_per_m, rel=1e-9)
        assert model.dof_frictionloss[dof] == pytest.approx(p.breakaway_n, rel=1e-5)


# ---------------------------------------------------------------------------- inertia, damping


def test_equivalent_masses_at_home():
    model = load_model("scene_master.xml")
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    M = _full_mass_matrix(model, data)
    dofs = _axis_dofs(model)
    diag = M[dofs, dofs]
    np.testing.assert_allclose(diag, [p.mass_kg for p in MASTER_AXES], rtol=1e-6)
    # Every COM on the gimbal centre: the whole mass matrix is diagonal at home.
    assert np.abs(M - np.diag(np.diag(M))).max() < 1e-12


def test_x_mass_from_acceleration_under_1n():
    sim = MasterSim(friction="none")
    sim.set_motor_force(np.array([1.0 - OFF_X, 0, 0, 0, 0, 0]))
    mujoco.mj_forward(sim.model, sim.data)
    dof = sim.model.jnt_dofadr[sim.model.joint("x").id]
    m_eq = 1.0 / sim.data.qacc[dof]
    assert m_eq == pytest.approx(0.8836, rel=1e-2)
    assert m_eq == pytest.approx(X_AXIS_IDENTIFIED.mass_kg, rel=1e-6)
    # The motor sensor reads the motor-side torque: 1 N / gear 600.
    assert sim.data.sensor("motor_x_frc").data[0] == pytest.approx(1.0 / 600.0, rel=1e-9)


def test_x_damping_from_1n_step():
    """1 N step, viscous only: v(3 s) -> 1/nu (3 s = 8.7 time constants) and t63 -> m/nu.

    The free response travels 1.1 m in 3 s, more than the +-0.4 m stroke, so the joint limits are
    switched off for this measurement (as in the notes' 1-DOF run).
    """
    sim = MasterSim(friction="none")
    sim.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    sim.reset()
    sim.set_motor_force(np.array([1.0 - OFF_X, 0, 0, 0, 0, 0]))
    n = round(3.0 / sim.control_period_s)
    v = np.empty(n)
    for k in range(n):
        sim.step()
        v[k] = sim.vel[X]
    p = X_AXIS_IDENTIFIED
    nu = 1.0 / v[-1]
    assert nu == pytest.approx(2.553, rel=1e-2)
    assert nu == pytest.approx(p.damping_n_s_per_m, rel=1e-3)
    t = (np.arange(n) + 1) * sim.control_period_s
    t63 = float(np.interp((1 - math.exp(-1)) * v[-1], v, t))
    assert t63 == pytest.approx(p.mass_kg / p.damping_n_s_per_m, rel=1e-2)
    # Nothing else moved: the axes are decoupled.
    assert np.abs(np.delete(sim.pos, X)).max() < 1e-9


# ---------------------------------------------------------------------------- friction laws


def _ramp_breakaway(sim: MasterSim, start_n: float, rate_n_per_s: float, v_threshold: float) -> float:
    """Net force on X (command + F_off) at which |v| first exceeds ``v_threshold``."""
    cmd = np.zeros(6)
    dt = sim.control_period_s
    for k in range(round(1.0 / (rate_n_per_s * dt))):
        cmd[X] = start_n + rate_n_per_s * k * dt - OFF_X
        sim.set_motor_force(cmd)
        sim.step()
        if abs(sim.vel[X]) > v_threshold:
            return float(sim.motor_force()[X])
    return math.inf


def test_stiction_breakaway_on_slow_ramp():
    """1 N/s ramp from 1.5 N: breaks away near F_C + F_S = 1.684 N (notes: 1.698 N at 0.1 mm/s)."""
    sim = MasterSim(friction="stiction")
    f_break = _ramp_breakaway(sim, start_n=1.5, rate_n_per_s=1.0, v_threshold=1e-4)
    brk = X_AXIS_IDENTIFIED.breakaway_n
    assert brk == pytest.approx(1.684, abs=1e-3)
    assert brk * 0.995 < f_break < brk * 1.03, f_break


def test_stiction_holds_below_breakaway():
    sim = MasterSim(friction="stiction")
    sim.set_motor_force(np.array([1.2 - OFF_X, 0, 0, 0, 0, 0]))
    for _ in range(round(1.0 / sim.control_period_s)):
        sim.step()
    assert abs(sim.pos[X]) < 1e-6  # notes: 0.08 um/s creep at 1 N
    assert abs(sim.vel[X]) < 1e-6


def test_stiction_sliding_velocity_at_2n():
    """Sliding at 2 N: nu v + F_C + F_S/(1+(v/v_s)^2) = 2 N (notes: 0.6416 m/s, exact 0.6426 m/s)."""
    sim = MasterSim(friction="stiction")
    sim.set_motor_force(np.array([2.0 - OFF_X, 0, 0, 0, 0, 0]))
    for _ in range(round(0.5 / sim.control_period_s)):  # 0.24 m: stays inside the +-0.4 m range
        sim.step()
    p = X_AXIS_IDENTIFIED
    v_inf = (2.0 - p.coulomb_n) / p.damping_n_s_per_m  # Stribeck term is gone at 0.6 m/s
    v_expected = v_inf * (1 - math.exp(-0.5 / p.time_constant_s))
    assert sim.vel[X] == pytest.approx(v_expected, rel=1e-2)


def test_smooth_law_creeps_under_0p1n():
    """Eq. A1 has no stiction: 0.1 N creeps at 0.1 N / (842 + nu) N s/m = 0.118 mm/s (notes 0.119)."""
    sim = MasterSim(friction="smooth")
    assert sim.physics_timestep_s == pytest.approx(4e-5)
    sim.set_motor_force(np.array([0.1 - OFF_X, 0, 0, 0, 0, 0]))
    for _ in range(round(0.1 / sim.control_period_s)):  # 100 time constants of m / 844 N s/m
        sim.step()
    p = X_AXIS_IDENTIFIED
    from scipy.optimize import brentq

    v_exact = brentq(lambda v: float(friction_force(v, p, "smooth")) + p.damping_n_s_per_m * v - 0.1, 0, 1e-3)
    assert v_exact == pytest.approx(0.1187e-3, rel=1e-2)
    assert sim.vel[X] == pytest.approx(v_exact, rel=1e-2)


def test_none_law_has_no_frictionloss_rows():
    sim = MasterSim(friction="none")
    sim.step()
    assert sim.data.nefc == 0


# ---------------------------------------------------------------------------- motor, sensor


def test_motor_force_offset_and_limit():
    sim = MasterSim()
    sim.set_motor_force(np.array([100.0, -100.0, 0.5, 5.0, -5.0, 0.2]))
    applied = sim.motor_force()
    np.testing.assert_allclose(sim.motor_limit, [60, 60, 60, 1, 1, 1])
    np.testing.assert_allclose(applied, [60.0, -60.0, 0.5, 1.0, -1.0, 0.2])
    sim.set_motor_force(np.zeros(6))
    assert sim.motor_force()[X] == pytest.approx(OFF_X)  # F_off even at zero command
    sim.step()
    # What MuJoCo applied at the joint equals motor_force().
    gear = sim.model.actuator_gear[:, 0]
    np.testing.assert_allclose(sim.data.actuator_force * gear, sim.motor_force(), rtol=1e-12)


def test_step_axis_matches_step():
    a, b = MasterSim(friction="stiction"), MasterSim(friction="stiction")
    cmd = np.zeros(6)
    for k in range(500):
        f = 3.0 * math.sin(2 * math.pi * k / 500)
        cmd[X] = f
        a.set_motor_force(cmd)
        a.step()
        x = b.step_axis(X, f)
        assert x == a.pos[X]
    assert b.axis_velocity(X) == a.vel[X]


@pytest.mark.parametrize("law", ["stiction", "none", "smooth"])
def test_handle_wrench_reads_operator_wrench(law):
    sim = MasterSim(friction=law)
    # A tilted handle checks the site-to-world rotation.
    q = sim.data.qpos
    for name, angle in (("roll", 0.3), ("pitch", -0.4), ("yaw", 0.5)):
        q[sim.model.jnt_qposadr[sim.model.joint(name).id]] = angle
    mujoco.mj_forward(sim.model, sim.data)
    w = np.array([1.0, -2.0, 1.5, 0.005, -0.008, 0.01])  # below every breakaway level
    sim.set_operator_wrench(w)
    sim.set_motor_force(np.zeros(6) - np.array([p.offset_n for p in MASTER_AXES]))
    sim.step()
    sim.step()
    measured = sim.handle_wrench()
    if law == "stiction":  # stuck: the sensor sees exactly the operator wrench
        np.testing.assert_allclose(measured, w, atol=1e-9)
    else:  # accelerating: off only by the 1 g grip's inertia, m_grip * a
        np.testing.assert_allclose(measured, w, rtol=5e-3, atol=1e-6)
        assert sim.vel[X] > 0 and sim.vel[1] < 0 and sim.vel[2] > 0  # the force pushes the handle


def test_handle_wrench_zero_at_rest():
    sim = MasterSim()
    np.testing.assert_allclose(sim.handle_wrench(), np.zeros(6), atol=1e-7)  # F_off vs stiction: 1 g x tiny creep


def test_operator_force_moves_x_like_the_motor():
    """An operator force on the grip acts like the same motor force on X (no gimbal torque)."""
    a, b = MasterSim(friction="none"), MasterSim(friction="none")
    a.set_operator_wrench(np.array([1.0, 0, 0, 0, 0, 0]))
    b.set_motor_force(np.array([1.0, 0, 0, 0, 0, 0]))
    a.set_motor_force(np.zeros(6))  # both have F_off
    for _ in range(250):
        a.step()
        b.step()
    assert a.vel[X] == pytest.approx(b.vel[X], rel=1e-9)  # the grip is part of X's moving mass
    assert np.abs(a.pos[3:]).max() < 1e-12


def test_contract_attributes():
    """The attributes docs/architecture.md promises."""
    for law, h in (("stiction", 1e-4), ("none", 1e-4), ("smooth", 4e-5)):
        sim = MasterSim(friction=law)
        assert sim.physics_timestep_s == pytest.approx(h) and sim.model.opt.timestep == pytest.approx(h)
        assert sim.n_axes == 6 and sim.axes == MASTER_AXES
        assert sim.pos.shape == sim.vel.shape == sim.motor_limit.shape == (6,)
        sim.step()
        sim.step()
        assert sim.time_s == pytest.approx(2 * 4e-4)
        sim.reset()
        assert sim.time_s == 0.0
    # Ts = 0.1 ms (the faster-sampling rerun of the pulses): h still divides it.
    sim = MasterSim(friction="smooth", control_period_s=1e-4)
    assert sim.n_substeps == 3 and sim.physics_timestep_s <= 4e-5
    # The stiction law's constraint is as stiff as refsafe allows at this timestep.
    sim = MasterSim(friction="stiction", physics_timestep_s=2e-4)
    np.testing.assert_allclose(sim.model.dof_solref[:, 0], 4e-4)
    np.testing.assert_allclose(sim.model.dof_solimp[:, :2], 0.9999)


# ---------------------------------------------------------------------------- bad input


def test_nan_force_rejected():
    sim = MasterSim()
    with pytest.raises(ValueError, match="nan"):
        sim.set_motor_force(np.array([0, math.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="inf"):
        sim.set_operator_wrench(np.array([0, 0, math.inf, 0, 0, 0]))
    with pytest.raises(ValueError, match="nan"):
        sim.step_axis(0, math.nan)
    with pytest.raises(ValueError, match="shape"):
        sim.set_motor_force(np.zeros(3))


def test_missing_file_named():
    with pytest.raises(FileNotFoundError, match="no_such_master.xml"):
        MasterSim(scene="no_such_master.xml")


def test_malformed_xml_named(tmp_path):
    bad = tmp_path / "broken_master.xml"
    bad.write_text("<mujoco><worldbody><body name='a'></worldbody>")
    with pytest.raises(ValueError, match="broken_master.xml"):
        MasterSim(scene=bad)


def test_model_without_master_named(tmp_path):
    other = tmp_path / "not_a_master.xml"
    other.write_text("<mujoco><worldbody><body><joint type='slide'/><geom size='0.1'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="not_a_master.xml"):
        MasterSim(scene=other)


def test_unknown_law_rejected():
    with pytest.raises(ValueError, match="coulomb"):
        MasterSim(friction="coulomb")


@pytest.mark.parametrize("h", [0.0, -1e-4, 3e-4, math.nan])
def test_bad_timestep_rejected(h):
    with pytest.raises(ValueError, match="physics_timestep_s"):
        MasterSim(physics_timestep_s=h)


def test_attached_scene_with_prefix(tmp_path):
    """A scene that attaches the master with a prefix (as a bilateral scene would) works too."""
    scene = tmp_path / "scene_attached.xml"
    scene.write_text(
        f"""<mujoco><option timestep="1e-4" integrator="implicitfast"/>
        <asset><model name="master" file="{mjcf_path('master.xml').resolve()}"/></asset>
        <worldbody><frame pos="0 0 1"><attach model="master" body="base" prefix="master/"/></frame></worldbody>
        </mujoco>"""
    )
    sim = MasterSim(scene=scene)
    assert sim.model.joint(0).name.startswith("master/")
    sim.set_motor_force(np.array([1.2, 0, 0, 0, 0, 0]))
    sim.step()
    assert abs(sim.pos[X]) < 1e-6
