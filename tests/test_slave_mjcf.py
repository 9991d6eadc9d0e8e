"""Slave MJCF (menagerie-style checks) and the combined scene."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from haptic.assets import load_model
from haptic.params import AXIS_NAMES

SCENES = ["scene_slave.xml", "scene.xml"]


@pytest.mark.parametrize("scene", SCENES)
def test_compiles_and_steps_with_random_controls_without_warnings(scene):
    m = load_model(scene)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    for _ in range(200):
        d.ctrl[:] = rng.uniform(lo, hi)
        for _ in range(4):
            mujoco.mj_step(m, d)
    assert np.isfinite(d.qpos).all()
    assert all(w.number == 0 for w in d.warning), [(i, w.number) for i, w in enumerate(d.warning) if w.number]
    # Stays inside its mechanical stops.
    for name in AXIS_NAMES:
        j = m.joint(f"slave/{name}_flexure")
        assert j.range[0] - 1e-9 <= d.qpos[j.qposadr[0]] <= j.range[1] + 1e-9


@pytest.mark.parametrize("scene", SCENES)
def test_names_and_order(scene):
    m = load_model(scene)
    for i, name in enumerate(AXIS_NAMES):
        j = m.joint(f"slave/{name}_flexure")
        a = m.actuator(f"slave/servo_{name}")
        assert m.actuator_trnid[a.id, 0] == j.id
    m.site("slave/tip")
    assert m.opt.timestep == pytest.approx(1e-4)


def test_combined_scene_has_both_devices_with_prefixes():
    m = load_model("scene.xml")
    for name in AXIS_NAMES:
        m.joint(f"master/{name}")
        m.actuator(f"master/motor_{name}")
    assert m.nv == 12 and m.nu == 12
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_environment_parameters_agree_between_scenes():
    a, b = load_model("scene_slave.xml"), load_model("scene.xml")
    assert a.nnumeric == b.nnumeric == 6
    for i in range(a.nnumeric):
        name = a.numeric(i).name
        assert b.numeric(name).data[0] == a.numeric(i).data[0]


def test_servo_tracks_a_step_inside_the_stroke():
    m = load_model("scene_slave.xml")
    d = mujoco.MjData(m)
    ax = m.actuator("slave/servo_x").id
    q = m.joint("slave/x_flexure").qposadr[0]
    d.ctrl[ax] = 2e-5
    xs = []
    for _ in range(100):  # 10 ms
        mujoco.mj_step(m, d)
        xs.append(d.qpos[q])
    xs = np.array(xs)
    assert xs[-1] == pytest.approx(2e-5, rel=1e-3)  # stiffness feed-forward: no steady error
    assert xs.max() < 2e-5 * 1.10  # well damped
    assert xs[9] > 0.8 * 2e-5  # ~ 1 ms rise: bandwidth well above the 2.5 kHz loop's needs
    # Beyond the stroke the ctrlrange clamps the reference.
    d.ctrl[ax] = 1.0
    for _ in range(100):
        mujoco.mj_step(m, d)
    assert d.qpos[q] == pytest.approx(5e-5, rel=1e-3)
