"""viewer without a browser: loopback rule, MJCF -> meshes, session physics and roles, CLI Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from viewer.scene import add_model, geom_mesh
from viewer.server import ViewerServer, arrow_length_m, is_loopback
from viewer.session import Session, SessionConfig, col

ROOT = Path(__file__).resolve().parent.parent

TINY_MJCF = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="a" pos="0 0 0.1">
      <joint name="j" type="slide" axis="1 0 0"/>
      <geom type="box" size="0.1 0.2 0.3" rgba="1 0 0 1"/>
      <geom type="capsule" size="0.02 0.1" pos="0 0 0.2" rgba="1 0 0 1"/>
      <geom type="sphere" size="0.05" rgba="0 1 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""


class _FakeScene:
    def __init__(self):
        self.meshes = {}

    def add_frame(self, name, **kw):
        return None

    def add_mesh_simple(self, name, vertices, faces, **kw):
        self.meshes[name] = (vertices, faces, kw)
        return type("H", (), {"position": None, "wxyz": None})()


def test_loopback_rule():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.0.0.5")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.10") and not is_loopback("example.org")


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::"])
def test_server_refuses_non_loopback(host):
    with pytest.raises(ValueError, match="loopback"):
        ViewerServer(object(), host=host, port=0)  # refused before anything is built


def test_geoms_to_meshes_merged_per_body_and_colour():
    import mujoco

    model = mujoco.MjModel.from_xml_string(TINY_MJCF)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert geom_mesh(model, 0) is None  # the plane is skipped (the page has a grid)
    v, f = geom_mesh(model, 1)
    np.testing.assert_allclose(v.max(axis=0), [0.1, 0.2, 0.3])
    scene = _FakeScene()
    vis = add_model(scene, model, data, "/m", scale=10.0)
    assert len(scene.meshes) == 2  # red box + capsule merged, green sphere apart
    red = next(m for n, m in scene.meshes.items() if n.endswith("ff0000"))
    assert red[0][:, 1].max() == pytest.approx(10 * 0.2, rel=1e-6)  # magnified box half-width (y)
    assert list(vis.body_ids) == [1, 1]
    data.qpos[0] = 0.05
    mujoco.mj_kinematics(model, data)
    vis.update(data)
    assert vis.handles[0].position[0] == pytest.approx(10 * 0.05)


def test_arrow_length_is_logarithmic():
    assert np.linalg.norm(arrow_length_m(np.array([0.01, 0, 0]))) == pytest.approx(0.1 * np.log10(2))
    assert np.linalg.norm(arrow_length_m(np.array([0, 0, 10.0]))) == pytest.approx(0.3, abs=1e-3)
    assert not arrow_length_m(np.zeros(3)).any()


def _run(session: Session, n: int) -> np.ndarray:
    for _ in range(n):
        session.step()
    return session.ring.latest(n)[1]


@pytest.mark.parametrize("backend", ["bilateral", "master"])
def test_released_hand_applies_exactly_zero_force(backend):
    s = Session(SessionConfig(mode="pd"), backend=backend)
    rows = _run(s, 200)
    assert not rows[:, col("f_hand")].any()
    assert np.abs(rows[:, col("f_o")]).max() < 1e-6  # the sensor reads only the 1 g grip's inertia
    s.hand_target_m = s.grip_home_m + np.array([0.02, 0.0, 0.0])
    rows = _run(s, 250)
    assert rows[:, col("f_o")][:, 0].max() > 0.5  # the spring pulls +x
    s.hand_target_m = None  # what a disconnect does
    rows = _run(s, 3)
    assert not rows[:, col("f_hand")].any()


def test_spiral_force_felt_orders_of_magnitude():
    """Table 1's ordering on the first second of the spiral (bilateral loop, documented settings)."""
    peak = {}
    for mode in ("none", "pd", "pd_sm"):
        s = Session(SessionConfig.table1(mode, wall_enabled=False))
        s.run_script("spiral")
        rows = _run(s, 2500)
        peak[mode] = np.abs(rows[:, col("f_o")][:, 0]).max()
    assert peak["none"] > 3 * peak["pd"] > 3 * peak["pd_sm"]
    assert peak["pd_sm"] < 0.2


@pytest.mark.parametrize("backend", ["bilateral", "master"])
def test_pulses_apply_square_operator_force(backend):
    s = Session(SessionConfig(mode="pd_sm", pulse_amplitude_n=0.01, pulse_period_s=0.2), backend=backend)
    s.run_script("pulses")
    rows = _run(s, 500)
    fx = rows[:, col("f_ext")][:, 0]
    assert set(np.round(fx, 6)) == {0.01, -0.01}  # F_ext: the motors apply the pulses, as in haptic pulses
    assert not rows[:, col("f_hand")].any()  # the hand let go
    assert np.abs(rows[:, col("v")][:, 0]).max() > 1e-3  # and the handle moves


def test_session_process_shares_ring_and_takes_commands():
    from viewer.process import SessionProcess

    s = SessionProcess(SessionConfig(mode="pd"))
    try:
        s.start()
        time.sleep(0.3)
        assert s.stats.steps > 250 and s.ring.count > 250
        s.hand_target_m = s.grip_home_m + np.array([0.0, 0.0, 0.03])
        time.sleep(0.3)
        assert s.ring.latest(1)[1][-1, col("f_o")][2] != 0.0
        s.hand_target_m = None
        time.sleep(0.1)
        assert not s.ring.latest(50)[1][:, col("f_hand")].any()
    finally:
        s.stop()


def test_cli_serve_ctrl_c_closes_recording(tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "serve.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "haptic", "serve", "--port", "0", "--save", str(rrd)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        url = None
        t_end = time.monotonic() + 60
        while url is None and time.monotonic() < t_end:
            line = proc.stdout.readline()
            m = re.search(r"haptic serve: (http://127\.0\.0\.1:\d+/)", line)
            url = m.group(1) if m else None
        assert url, "server did not print its URL"
        assert b"<html" in urllib.request.urlopen(url, timeout=30).read(2000).lower()
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)
        tail = proc.stdout.read()
        assert rc == 130, f"exit status {rc}: {tail[-2000:]}"
    finally:
        if proc.poll() is None:
            proc.kill()
    m = re.search(r"recording closed: .* \((\d+) steps, (\d+) lost\)", tail)
    assert m, tail[-2000:]
    said, lost = int(m.group(1)), int(m.group(2))
    reader = RrdReader(rrd)
    assert reader.blueprints(), "blueprint missing"
    t = np.sort(np.concatenate([
        c.to_record_batch().column("sim_time").cast("int64").to_numpy()
        for c in reader.stream() if c.entity_path == "/plots/felt/f_o" and not c.is_static
    ])) * 1e-9
    # what this test is about: the file is closed with every control step the server ran in it, none
    # dropped. How many steps 2 s of wall time holds depends on the machine (5000 at real time; 74 in 1.5 s
    # were seen in CI beside other work), so the count is checked against what the server says it wrote
    assert lost == 0 and said == t.shape[0] and t.shape[0] >= 20, (said, lost, t.shape)
    np.testing.assert_allclose(np.diff(t), 4e-4, atol=1e-9)  # every control step, none dropped


def test_the_page_turns_the_wrist_and_pd_sm_feels_least():
    """The page's wrist target (the rotation gizmo's roll/pitch/yaw) turns the gimbal; the torque felt
    orders none > PD > PD + SM, and PD + SM settles without a limit cycle."""
    from haptic.inputs import wxyz_to_rpy

    q = np.array([np.cos(0.15), np.sin(0.15), 0.0, 0.0])  # 0.3 rad about x
    assert wxyz_to_rpy(q) == pytest.approx((0.3, 0.0, 0.0))
    peak = {}
    for mode in ("none", "pd", "pd_sm"):
        s = Session(SessionConfig(mode=mode))
        s.hand_target_m = np.array(list(s.grip_home_m) + [0.3, -0.2, 0.1])
        tau = np.zeros((5000, 3))
        for k in range(5000):
            s.step()
            tau[k] = s.loop.signals.f_o[3:]
        peak[mode] = np.abs(tau).max(axis=0)
        assert s.sim.pos[3] == pytest.approx(0.3, abs=0.03), mode
        if mode == "pd_sm":
            assert np.ptp(tau[-1000:], axis=0).max() < 1e-3, "settles: no limit cycle"
    assert np.all(peak["none"] > peak["pd"]) and np.all(peak["pd"] > peak["pd_sm"]), peak
