"""``haptic serve --slave udp://HOST:PORT``: the page's bilateral session with ``haptic slave`` in
another process (``viewer.remote_slave``, ``viewer.remote_server``).

Every slave binds 127.0.0.1 port 0 (read from its first line of output); everything is sent to
127.0.0.0/8 only. Lockstep slaves make the in-process runs deterministic; nothing asserts on
wall-clock speed beyond generous bounds (the machine is shared).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from haptic.cli import main
from tests.test_tele_udp import ROOT, _slave_proc, _stop
from viewer.remote_slave import RemoteSlaveSession, check_slave_url, slave_environment
from viewer.session import SessionConfig


def _push_into_wall(s: RemoteSlaveSession, n: int = 2500) -> None:
    """The hand 1 cm past the wall (master units: +x, 0.3 m from home) for ``n`` ticks."""
    contact_m = s.loop.environment.wall_pos_x_m / s.config.position_scale
    s.hand_target_m = np.r_[s.grip_home_m + [contact_m + 0.01, 0.0, 0.0], 0.0, 0.0, 0.0]
    for _ in range(n):
        s.step()


def _wait(pred, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_session_feels_the_remote_wall_then_a_killed_slave_leaves_zero_force_and_reconnects():
    p, port = _slave_proc("--lockstep")
    s = None
    try:
        url = f"udp://127.0.0.1:{port}"
        s = RemoteSlaveSession(url, SessionConfig(mode="pd_sm", wall_enabled=True), architecture="position-force")
        st = s.link_status()
        assert st["url"] == url and st["lockstep"] and st["environment"] == "scene" and not st["down"]
        assert st["round_trip_ms"] == 0.0 and st["connections"] == 1
        _push_into_wall(s)
        st = s.link_status()
        f_r = s.loop.slave.f_r_l[0]
        applied = s.sim.applied()[0]
        print(f"remote wall: x_s {s.loop.slave.pos_l[0] * 1e6:.2f} um, F_r {f_r * 1e3:.3f} mN, "
              f"F_rm {s.loop.signals.array[2, 0]:.3f} N, motor {applied:.3f} N, rx {st['rx_ups']}")
        assert s.loop.slave.pos_l[0] > s.loop.environment.wall_pos_x_m  # the slave is in the wall ...
        assert f_r > 1e-3  # ... pushes back with over 1 mN (alpha_f: 1 N on the master) ...
        assert applied < -0.5  # ... and the master's motors push the hand back
        assert st["rx_ups"] >= 2500 and st["tx_downs"] >= 2500 and st["lost"] == 0
        # the page's slave is posed from what the slave reports
        assert s.sim.data.qpos[s._slave_qadr[0]] == s.loop.slave.pos_l[0]

        p.kill()
        p.wait(timeout=10)
        for _ in range(200):
            s.step()
        st = s.link_status()
        print("after the kill:", st["fault"])
        assert st["down"] and st["motors_off"] and "slave link" in st["fault"] and st["link_downs"] == 1
        assert st["motor_applied_max_n"] == 0.0
        assert s.sim.applied() == [0.0] * 6 or max(abs(v) for v in s.sim.applied()) == 0.0
        for _ in range(50):  # the session keeps ticking: always exactly zero
            s.step()
            assert max(abs(v) for v in s.sim.applied()[:3]) == 0.0

        # a reconnect with nobody there: said on the page, still zero force, no exception
        s.reconnect()
        assert s.wait_reconnect(30.0)
        st = s.link_status()
        assert "reconnect failed" in st["note"] and st["down"] and st["motor_applied_max_n"] == 0.0

        # a new slave on the same port: Reconnect opens a new session, the master from home
        try:
            p = subprocess.Popen([sys.executable, "-m", "haptic", "slave", "--port", str(port), "--lockstep"],
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            first = p.stdout.readline()
        except OSError:
            first = ""
        if f":{port}" not in first:
            pytest.skip(f"port {port} could not be bound again: {first!r}")
        s.reconnect()
        assert s.wait_reconnect(30.0)
        for _ in range(100):
            s.step()
        st = s.link_status()
        assert not st["down"] and st["connections"] == 2 and st["note"] == "", st
        # the environment travels in the handshake: switching it off reconnects to free space
        s.set_config(SessionConfig(mode="pd_sm", wall_enabled=False))
        s.step()
        assert s.wait_reconnect(30.0)
        s.step()
        st = s.link_status()
        assert st["environment"] == "free" and st["connections"] == 3 and not st["down"]
    finally:
        if s is not None:
            s.stop()
        _stop(p)


def test_serve_worker_process_reports_the_link_and_a_dead_slave_at_zero_force():
    """The server as ``haptic serve --slave`` builds it (physics in its worker process)."""
    from viewer.cli import make_server

    p, port = _slave_proc("--lockstep")
    session = srv = None
    try:
        session, srv = make_server(port=0, slave=f"udp://127.0.0.1:{port}")
        srv.start()
        session.run_script("spiral")
        _wait(lambda: session.link_status().get("rx_ups", 0) > 500, 60.0, "the link's counters to move")
        srv.render_once()
        md = srv.readout.content
        assert "slave **remote**" in md and f"udp://127.0.0.1:{port}" in md and "link **up**" in md
        assert "round trip 0 ms" in md
        p.kill()
        p.wait(timeout=10)
        st = _wait(lambda: (i := session.link_status()).get("down") and i.get("motors_off") and i, 30.0,
                   "the link down")
        # the worker's next exports: motors exactly off, and still ticking
        time.sleep(0.5)
        st = session.link_status()
        assert st["motor_applied_max_n"] == 0.0 and session.worker_alive, st
        t0 = st["time_s"]
        _wait(lambda: session.link_status()["time_s"] > t0, 30.0, "ticks after the link went down")
        srv.render_once()
        assert "slave link down" in srv.readout.content and "Reconnect slave" in srv.readout.content
    finally:
        if srv is not None:
            srv.close()
        elif session is not None:
            session.stop()
        _stop(p)


def test_resume_after_a_pause_longer_than_the_link_allows_opens_a_new_session():
    p, port = _slave_proc()  # real time: silence beyond its TTL ends the link
    s = None
    try:
        s = RemoteSlaveSession(f"udp://127.0.0.1:{port}", SessionConfig(mode="pd_sm"))
        for _ in range(50):
            s.step()
        s.paused = True
        time.sleep(0.4)  # > half the 250 ms TTL
        s.paused = False
        s.step()
        assert s.wait_reconnect(30.0)
        s.step()
        st = s.link_status()
        assert st["connections"] == 2 and not st["down"] and st["link_downs"] == 0, st
    finally:
        if s is not None:
            s.stop()
        _stop(p)


# ----------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("url, words", [
    ("http://127.0.0.1:7710", "not a udp://HOST:PORT URL"),
    ("udp://127.0.0.1:0", "port in 1..65535"),
    ("udp://127.0.0.1:7710?bogus=1", "unknown option 'bogus'"),
    ("udp://127.0.0.1:7710?ttl_ms=0", "ttl_ms"),
    ("udp://10.1.2.3:7710", "beyond loopback"),
])
def test_cli_bad_or_unkeyed_urls_exit_2_in_one_line_before_any_datagram(url, words, capsys, monkeypatch):
    sent = []
    for name in ("send", "sendto", "connect"):
        orig = getattr(socket.socket, name)
        monkeypatch.setattr(socket.socket, name,
                            lambda self, *a, _o=orig, _n=name: (sent.append((_n, self.type)), _o(self, *a))[1])
    assert main(["serve", "--port", "0", "--slave", url, "--bench-s", "1"]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1, err
    assert not [x for x in sent if x[1] == socket.SOCK_DGRAM], sent


def test_cli_refuses_the_combinations_in_one_line(capsys):
    for argv, words in ((["--slave", "udp://127.0.0.1:7710", "--device", "sim://"], "--slave with --device"),
                        (["--slave", "udp://127.0.0.1:7710", "--backend", "master"], "--backend master"),
                        (["--architecture", "wave"], "--architecture applies")):
        assert main(["serve", "--port", "0", *argv]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err


def test_cli_no_slave_answering_exits_2_in_one_line():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
        sk.bind(("127.0.0.1", 0))  # a port nobody answers on
        port = sk.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "haptic", "serve", "--port", "0", "--slave",
                            f"udp://127.0.0.1:{port}?connect_timeout_ms=300", "--bench-s", "1"],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r
    assert "no INFO answer" in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_environment_codes_and_url_check():
    assert slave_environment(SessionConfig(wall_enabled=False)) == "free"
    assert slave_environment(SessionConfig(wall_enabled=True)) == "scene"
    assert check_slave_url("udp://localhost:7710?ttl_ms=100") == "udp://localhost:7710"


# ----------------------------------------------------------------------------------- browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium not installed (apt-get install chromium)")
def test_browser_page_says_remote_then_slave_link_down():
    sync_api = pytest.importorskip("playwright.sync_api")
    from viewer.cli import BROWSER_ARGS, make_server

    p, port = _slave_proc()  # real time: the page's own pace
    session = srv = None
    try:
        session, srv = make_server(port=0, slave=f"udp://127.0.0.1:{port}")
        srv.start()
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=BROWSER_ARGS)
            page = browser.new_context(viewport={"width": 960, "height": 600}).new_page()
            page.goto(f"http://127.0.0.1:{srv.port}/")
            page.get_by_text("You hold control").first.wait_for(timeout=30_000)
            page.get_by_text(f"udp://127.0.0.1:{port}").first.wait_for(timeout=20_000)
            page.get_by_text("link up").first.wait_for(timeout=20_000)
            if os.environ.get("HAPTIC_SCREENSHOT_REMOTE"):
                page.screenshot(path=os.environ["HAPTIC_SCREENSHOT_REMOTE"])
            p.kill()
            p.wait(timeout=10)
            page.get_by_text("slave link down").first.wait_for(timeout=30_000)
            assert session.link_status()["motor_applied_max_n"] == 0.0
            page.get_by_role("button", name="Reconnect slave").first.wait_for(timeout=30_000)  # the page under load: as the waits above
            browser.close()
    finally:
        if srv is not None:
            srv.close()
        elif session is not None:
            session.stop()
        _stop(p)
