"""``haptic serve --device URL``: the compensated loop on a device, its status, a dead link, the page.

Unit tests run the device loop in process (sim://, a NaN-sensor device, a lockstep UDP emulator in a
thread) and step it by hand; the end-to-end tests start ``haptic device-emulator`` (free-running)
as a process and the server as ``haptic serve`` does (``viewer.cli.make_server``: the loop in its
worker process), then kill the emulator. The browser test drives the page's pulse button.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from haptic.drivers import DeviceEmulator, SafeDevice, SafetyLimits, SimBackend
from viewer.device_server import DeviceViewerServer
from viewer.device_session import DeviceConfig, DeviceSession, dcol

ROOT = Path(__file__).resolve().parent.parent
DT = 4e-4
#: 20/(s+8): 0.1 N -> 0.25 m/s.
V_STEADY = 0.25


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _steps(s: DeviceSession, n: int) -> np.ndarray:
    for _ in range(n):
        s.step()
    return s.ring.latest(n)[1]


def _pulse_velocity(rows: np.ndarray, axis: int = 0) -> tuple[float, float]:
    """Mean v and v_ref over 0.6-1.0 s of the first (positive) half-pulse in ``rows``."""
    fb = rows[:, dcol("f_ext")][:, axis]
    assert (fb != 0).any(), "no pulse in the window"
    i0 = int(np.argmax(fb != 0))
    seg = rows[i0 + int(0.6 / DT): i0 + int(1.0 / DT)]
    assert seg.shape[0] > 500, "window too short"
    return float(seg[:, dcol("v")][:, axis].mean()), float(seg[:, dcol("v_hat")][:, axis].mean())


# ----------------------------------------------------------------------------------- unit (no network)
def test_sim_device_compensated_pulse_follows_reference_and_none_sticks():
    s = DeviceSession("sim://", DeviceConfig(), display=False)  # the default: pd_sm, the default design
    try:
        _steps(s, int(0.6 / DT))  # the safety layer's 0.5 s ramp-in, at rest
        s.update_config(pulse_amplitude_n=0.1, pulse_axis=0)
        s.run_script("pulses")
        rows = _steps(s, int(1.0 / DT))
        v, vr = _pulse_velocity(rows)
        assert vr == pytest.approx(V_STEADY, rel=0.01)
        assert v == pytest.approx(V_STEADY, rel=0.03)
        # what was commanded is what the safety layer wrote (no clamp, no ramp any more)
        np.testing.assert_allclose(rows[-100:, dcol("f_act")], rows[-100:, dcol("f_mot")], atol=1e-9)
        assert np.isfinite(rows[:, dcol("f_o")]).all(), "the simulated grip has an F/T sensor"
        assert s.publish_status()["sensor_seen"]
        # no compensation (the pulse design, PD with zero gain): F_sys = F_in = 0.1 N is below the
        # stiction breakaway
        s.update_config(mode="pd", design="pulses", use_sensor=False)
        s.run_script("pulses")
        rows = _steps(s, int(1.0 / DT))
        v_none, _ = _pulse_velocity(rows)
        assert abs(v_none) < 0.05 * V_STEADY
        np.testing.assert_allclose(rows[:, dcol("f_sys")], rows[:, dcol("f_in")])
        np.testing.assert_array_equal(rows[:, dcol("f_in")], rows[:, dcol("f_ext")])
    finally:
        s.stop()
    assert s.status()["state"] == "disconnected"


def test_hand_on_the_grip_feels_less_with_the_default_design():
    """sim:// with the rig's hand drawing the Table 1 spiral (F_o = the F/T sensor's force): the
    page's default (PD + SM, the default design) cuts the force felt by > 10x against no control;
    the pulse design (no PD gain, the paper's 0.5 N relay) does not (docs/viewer.md)."""
    from haptic.operator import rig_operator

    peak = {}
    for mode, design in (("none", "default"), ("pd_sm", "default"), ("pd_sm", "pulses")):
        dev = SafeDevice(SimBackend(operator=rig_operator("spiral", start_delay_s=1.0))).open()
        s = DeviceSession("sim://", DeviceConfig(mode=mode, design=design), device=dev, display=False)
        try:
            rows = _steps(s, int(4.0 / DT))
        finally:
            s.stop()
        peak[(mode, design)] = np.abs(rows[int(1.0 / DT):, dcol("f_o")]).max(axis=0)
    print({k: np.round(v, 3).tolist() for k, v in peak.items()})
    assert np.all(peak[("none", "default")] > 5.0)
    assert np.all(peak[("pd_sm", "default")] < 0.1 * peak[("none", "default")])
    assert np.all(peak[("pd_sm", "default")] < 1.0)
    assert DeviceConfig() == DeviceConfig(mode="pd_sm", design="default"), "the page's default is the design"


class _NoSensorBackend(SimBackend):
    """The simulated master without an F/T sensor: ``wrench_measured`` is NaN, as the contract says."""

    def open(self) -> None:
        super().open()
        import dataclasses

        self.spec = dataclasses.replace(self.spec, has_force_sensor=False)

    def read(self):
        import dataclasses

        return dataclasses.replace(super().read(), wrench_measured=np.full(6, np.nan))


def test_device_without_sensor_is_nan_safe_and_says_so():
    dev = SafeDevice(_NoSensorBackend()).open()
    s = DeviceSession("sim://no-sensor", device=dev, display=False)
    try:
        _steps(s, int(0.6 / DT))
        s.run_script("pulses")
        rows = _steps(s, int(1.0 / DT))
        assert np.isnan(rows[:, dcol("f_o")]).all()
        assert np.isfinite(rows[:, dcol("f_in")]).all(), "F_in falls back to the buttons alone"
        np.testing.assert_array_equal(rows[:, dcol("f_in")], rows[:, dcol("f_ext")])
        v, _ = _pulse_velocity(rows)
        assert v == pytest.approx(V_STEADY, rel=0.03)
        info = s.publish_status()
        assert info["has_sensor"] is False and info["sensor_seen"] is False
        assert "no F/T sensor" in DeviceViewerServer.status_text(info)
    finally:
        s.stop()


def test_fault_latches_zero_force_and_stops_commanding_until_reenabled():
    s = DeviceSession("sim://", display=False)
    try:
        _steps(s, int(0.6 / DT))
        s.run_script("pulses")
        _steps(s, 500)
        sent = s.commands_sent
        s.device.estop()
        rows = _steps(s, 200)
        assert s.device.state.value == "fault"
        assert s.commands_sent == sent + 1, "the tick that saw the e-stop was the last command"
        assert not rows[1:, dcol("f_act")].any(), "exactly zero force from the e-stop tick on"
        assert np.isnan(rows[1:, dcol("f_mot")]).all(), "nothing commanded while faulted"
        info = s.publish_status()
        assert info["cause"] == "ESTOP"
        assert "FAULT" in DeviceViewerServer.status_text(info) and "ESTOP" in DeviceViewerServer.status_text(info)
        s.reenable()
        _steps(s, 10)
        assert s.device.state.value == "enabled" and s.commands_sent > sent + 1
    finally:
        s.stop()


def test_lockstep_udp_device_same_velocity_as_sim():
    """Over a lockstep UDP emulator (in a thread), stepped by hand: the 0.1 N pulse gives 0.25 m/s."""
    em = DeviceEmulator(port=0, lockstep=True).start()
    try:
        s = DeviceSession(f"udp://127.0.0.1:{em.port}", display=False)
        try:
            assert not s.device_paced  # lockstep: paced by the host's wall-clock loop
            _steps(s, int(0.6 / DT))
            s.run_script("pulses")
            rows = _steps(s, int(1.0 / DT))
            info = s.publish_status()
            # a host stall longer than the command TTL faults the device (zero force, as it must):
            # say so instead of a bare velocity mismatch
            assert s.device.state.value == "enabled", f"device faulted during the run: {info}"
            v, _ = _pulse_velocity(rows)
            assert v == pytest.approx(V_STEADY, rel=0.03)
            assert info["link"] == "up" and info["counters"]["rx_states"] > 3000
        finally:
            s.stop()
    finally:
        em.stop()


def test_replay_device_shows_the_recording_then_disconnect_fault(tmp_path):
    from haptic.drivers import SessionRecorder

    rec_dev = SafeDevice(SimBackend(), SafetyLimits(ramp_in_s=0.0)).open()
    rec = SessionRecorder(rec_dev.spec)
    rec_dev.enable()
    e = np.zeros(6)
    e[0] = 2.0
    for _ in range(600):
        rec_dev.command(e)
        rec.append(rec_dev.tick(), rec_dev.last_written)
    rec_dev.close()
    path = rec.save(tmp_path / "s.npz")
    recorded = np.load(path)["joint_pos"]
    s = DeviceSession(f"replay://{path}", display=False)
    try:
        rows = _steps(s, 650)
        # row k shows the sample the loop used on tick k: recorded sample k (the loop's start, as every
        # run of the spine, ticked once at zero force to get a fresh sample: recorded sample 0)
        np.testing.assert_array_equal(rows[1:599, dcol("joint_pos")], recorded[1:599])
        assert recorded[599, 0] > 0.01, "the recording moved along x"
        info = s.publish_status()
        assert info["state"] == "fault" and info["cause"] == "DISCONNECT", info
        assert not rows[-40:, dcol("f_act")].any()
    finally:
        s.stop()


# ----------------------------------------------------------------------------------- end to end
def _start_emulator(*extra: str) -> tuple[subprocess.Popen, str]:
    # SCHED_FIFO where granted, sleeping rather than spinning (--spin-ms 0): on a small shared machine
    # a normal-priority emulator can stall for > 100 ms while chromium starts, which is a real
    # LINK_DOWN. Refused priority only prints a warning.
    emu = subprocess.Popen(
        [sys.executable, "-m", "haptic", "device-emulator", "--port", "0", "--duration-s", "60",
         "--rt-priority", "5", "--spin-ms", "0", *extra],
        cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    line = emu.stdout.readline()
    m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
    if not m:
        emu.kill()
        raise AssertionError(f"emulator did not start: {line!r}")
    return emu, f"udp://127.0.0.1:{m.group(1)}"


def _wait(predicate, timeout_s: float = 10.0, what: str = "condition"):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


#: The host's link timeout in the tests that pulse and then kill the emulator [s]: 10x the 100 ms
#: default, because a loaded machine (CI: 2 cores, the suite beside other work) starves the emulator
#: process for more than 100 ms now and then (CI saw "no valid STATE for 102 ms" before the pulse),
#: which is a real LINK_DOWN of the default link but says nothing about the page under test. The
#: kill is still a LINK_DOWN, 1 s after it.
LINK_TIMEOUT_S = 1.0


def _tolerant(url: str) -> str:
    return f"{url}?link_timeout_ms={LINK_TIMEOUT_S * 1e3:g}"


def _enabled(session, timeout_s: float = 120.0) -> None:
    """Wait until the device is enabled with its ramp-in done; a latched fault (a stall longer than
    the link timeout) is re-enabled, again every second while its cause lasts (``reenable`` is
    refused while the link is still down). The bound is for a stalled machine only."""
    t_end = time.monotonic() + timeout_s
    asked = -math.inf
    while time.monotonic() < t_end:
        info = session.status()
        if info.get("state") == "enabled" and info.get("ramp") == 1.0:
            return
        if info.get("state") == "fault" and time.monotonic() - asked > 1.0:
            print(f"device faulted before the pulse ({info.get('cause')}: {info.get('message')}), re-enabling")
            session.reenable()
            asked = time.monotonic()
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for the device enabled with its ramp-in done: {session.status()}")


def _pulse_run(srv, session, amplitude_n: float = 0.1, start=None, tries: int = 5) -> float:
    """Start 0.1 N pulses (``start()``, default the button's server action) once the device is enabled
    with its ramp-in done; measure the first half-pulse's steady velocity. On a loaded machine a
    stalled emulator can drop the link (a real LINK_DOWN fault, latched): then re-enable and retry."""
    for attempt in range(tries):
        _enabled(session)
        (start or (lambda: srv.start_pulses(amplitude_n, 0)))()
        _wait(lambda: session.script == "pulses", 30.0, "the pulses to start")
        _wait(lambda: session.ring.latest(1)[1][-1, dcol("f_ext")][0] != 0, 30.0, "pulses running")
        # 1.0 s of the half-pulse is needed (_pulse_velocity's window); wait for the ticks, not the clock
        _wait(lambda: _pulse_ticks(session) >= int(1.05 / DT), 120.0, "1.05 s of pulse ticks")
        rows = session.ring.latest(5000)[1]
        i0 = int(np.argmax(rows[:, dcol("f_ext")][:, 0] != 0))
        if (rows[i0:, dcol("device_state")] == 2.0).all():
            return _pulse_velocity(rows)[0]
        session.run_script(None)
        print(f"attempt {attempt}: fault during the pulse: {session.status()}")
    raise AssertionError(f"no clean pulse in {tries} attempts: {session.status()}")


def _pulse_ticks(session) -> int:
    """Ticks since the first pulse tick among the ring's latest 5000 (0 if none)."""
    fb = session.ring.latest(5000)[1][:, dcol("f_ext")][:, 0]
    nz = np.flatnonzero(fb != 0)
    return 0 if nz.size == 0 else fb.shape[0] - int(nz[0])


def _assert_dead_link_zero_force(session) -> None:
    info = _wait(lambda: (i := session.status()).get("state") == "fault" and i, LINK_TIMEOUT_S + 30.0,
                 "a latched fault")
    assert info["cause"] == "LINK_DOWN", info

    def faulted_rows():
        rows = session.ring.latest(20_000)[1]
        faulted = rows[:, dcol("device_state")] == 3.0
        ok = np.flatnonzero(~faulted)
        # the fault the kill caused (an earlier one may have been re-enabled)
        after = rows[(ok[-1] + 1 if ok.size else 0):]
        # a dead free-running link gives one tick per link timeout
        return [after] if after.shape[0] >= 3 else None

    after = _wait(faulted_rows, 3 * LINK_TIMEOUT_S + 30.0, "ticks after the fault")[0]
    assert not after[:, dcol("f_act")].any(), "zero force from the fault on"
    assert np.isnan(after[:, dcol("f_mot")]).all(), "never commanding after the fault"


def test_serve_device_udp_page_pulse_and_killed_emulator():
    from viewer.cli import make_server

    emu, url = _start_emulator()
    session = srv = None
    try:
        session, srv = make_server(port=0, device=_tolerant(url))
        srv.start()
        html = urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/", timeout=20).read(2000)
        assert b"<html" in html.lower()
        v = _pulse_run(srv, session)  # srv.start_pulses: what the page's "Pulses 0.1 N" button does
        print(f"free-running UDP device: v {v:.5f} m/s")
        assert v == pytest.approx(V_STEADY, rel=0.05)
        srv.render_once()
        assert "link up" in srv.status_md.content and "ENABLED" in srv.status_md.content
        emu.kill()
        emu.wait(timeout=10)
        _assert_dead_link_zero_force(session)
        time.sleep(0.2)
        srv.render_once()
        # LINK_DOWN latches when the samples stop (the command TTL) or at the link timeout, whichever
        # comes first; the link itself reads down only after its (here 1 s) timeout
        _wait(lambda: "link DOWN" in srv.status_md.content, 30.0, "the link shown down")
        assert "LINK_DOWN" in srv.status_md.content
    finally:
        if srv is not None:
            srv.close()
        elif session is not None:
            session.stop()
        if emu.poll() is None:
            emu.kill()
            emu.wait()


def test_serve_sim_device_in_process_thread_renders_and_pulses():
    """``--device sim:// --in-process``: the loop as a thread of the server process, no network."""
    from viewer.cli import make_server

    session, srv = make_server(port=0, device="sim://", in_process=True, mode="pd_sm")
    try:
        srv.start()
        assert session.config.mode == "pd_sm" and session.config.design == "default"
        v = _pulse_run(srv, session)
        assert v == pytest.approx(V_STEADY, rel=0.05)
        srv.render_once()
        assert "ENABLED" in srv.status_md.content and "sim://" in srv.status_md.content
        assert "pulses 0.1 N on x" in srv.readout.content
    finally:
        srv.close()
    assert session.status()["state"] == "disconnected"


def test_serve_device_lossy_link_is_reported_degraded_with_loss_counts():
    """10 % of the emulator's STATEs dropped: the page says link DEGRADED and counts the losses; the
    loop keeps running (no fault) and the force stays within the device's limits."""
    from viewer.cli import make_server

    emu, url = _start_emulator("--inject-loss", "10", "--seed", "3")
    session = srv = None
    try:
        session, srv = make_server(port=0, device=url)
        srv.start()
        _wait(lambda: (i := session.status()).get("link") == "degraded" and i.get("counters", {}).get("lost", 0) > 50,
              10.0, "a degraded link with losses counted")
        srv.render_once()
        text = srv.status_md.content
        assert "link DEGRADED" in text, text
        assert int(re.search(r"lost (\d+)", text).group(1)) > 50, text
        assert session.status()["state"] == "enabled", session.status()
        assert session.status()["max_force_applied_n"] <= 60.0
    finally:
        if srv is not None:
            srv.close()
        elif session is not None:
            session.stop()
        if emu.poll() is None:
            emu.kill()
            emu.wait()


def test_cli_serve_device_unreachable_is_one_line_error():
    r = subprocess.run([sys.executable, "-m", "haptic", "serve", "--device", "udp://127.0.0.1:9", "--port", "0"],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "haptic serve: error:" in r.stderr and "Traceback" not in r.stderr


def test_cli_serve_device_sim_save_records_every_tick(tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "device.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "haptic", "serve", "--device", "sim://", "--port", "0", "--save", str(rrd)],
        cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        url = None
        t_end = time.monotonic() + 60
        while url is None and time.monotonic() < t_end:
            m = re.search(r"haptic serve: (http://127\.0\.0\.1:\d+/)", proc.stdout.readline())
            url = m.group(1) if m else None
        assert url, "server did not print its URL"
        assert b"<html" in urllib.request.urlopen(url, timeout=30).read(2000).lower()
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
    reader = RrdReader(rrd)
    assert reader.blueprints()
    t = np.sort(np.concatenate([
        c.to_record_batch().column("sim_time").cast("int64").to_numpy()
        for c in reader.stream() if c.entity_path == "/plots/velocity/v" and not c.is_static
    ])) * 1e-9
    assert t.shape[0] > 250, t.shape
    np.testing.assert_allclose(np.diff(t), DT, atol=1e-9)  # every device tick, none dropped


# ----------------------------------------------------------------------------------- browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium not installed (apt-get install chromium)")
def test_browser_device_page_pulse_button_and_link_down():
    sync_api = pytest.importorskip("playwright.sync_api")
    from viewer.cli import BROWSER_ARGS, make_server

    emu, url = _start_emulator()
    session = srv = None
    try:
        session, srv = make_server(port=0, device=_tolerant(url))
        srv.start()
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=BROWSER_ARGS)
            page = browser.new_context(viewport={"width": 960, "height": 600}).new_page()
            page.goto(f"http://127.0.0.1:{srv.port}/")
            page.wait_for_function(
                "() => window.__viserMutable && window.__viserMutable.nodeRefFromName['/master']", timeout=30_000)
            page.get_by_text("You hold control").first.wait_for(timeout=20_000)
            page.get_by_text("no gizmo").first.wait_for(timeout=5_000)
            page.get_by_text("link up").first.wait_for(timeout=20_000)
            assert page.evaluate("() => !window.__viserMutable.nodeRefFromName['/operator/hand_gizmo']")
            v = _pulse_run(srv, session,
                           start=lambda: page.get_by_role("button", name="Pulses 0.1 N").click(timeout=30_000, no_wait_after=True))
            print(f"browser button, free-running UDP device: v {v:.5f} m/s")
            assert v == pytest.approx(V_STEADY, rel=0.05)
            if os.environ.get("HAPTIC_SCREENSHOT_DEVICE"):  # docs/screenshot-serve-device.png
                time.sleep(1.0)
                page.screenshot(path=os.environ["HAPTIC_SCREENSHOT_DEVICE"])
            emu.kill()
            emu.wait(timeout=10)
            # the host sees the silence first (LINK_TIMEOUT_S), then the page shows it. Both bounds
            # are for a stalled machine only: beside a CPU-bound process on 2 cores (with the server,
            # chromium and this test on the other one) the page's text took more than the 20 s this
            # wait had (issue 18)
            _wait(lambda: session.status().get("link") == "down", 60.0, "the host to see the link down")
            page.get_by_text("link DOWN").first.wait_for(timeout=60_000)
            page.get_by_text("LINK_DOWN").first.wait_for(timeout=30_000)
            _assert_dead_link_zero_force(session)
            browser.close()
    finally:
        if srv is not None:
            srv.close()
        elif session is not None:
            session.stop()
        if emu.poll() is None:
            emu.kill()
            emu.wait()


# ------------------------------------------------------------------- the design a device runs (issue 17)
def test_device_session_runs_bilateral_devices_master_and_the_named_rigs_design():
    """The page's device loop is ``haptic bilateral --device``'s: ``SampleTimedMaster``, the safety net
    against the device's limits, and the design for ``design_rig`` (a lockstep device without one: the
    default design; a free-running one: the lab rig's, ``device_design_rig``)."""
    from types import SimpleNamespace

    from haptic.experiments.bilateral_device import (
        FREE_RUNNING_DESIGN_RIG,
        SampleTimedMaster,
        device_design_rig,
        device_params,
    )

    lab = device_params("pd_sm", "lab-ethercat")
    assert lab.compensator != device_params("pd_sm").compensator
    for cfg, want in ((DeviceConfig(design_rig="lab-ethercat"), lab), (DeviceConfig(), device_params("pd_sm"))):
        s = DeviceSession("sim://", cfg, display=False)
        try:
            assert isinstance(s.master, SampleTimedMaster) and s.master.law is s.loop.law
            assert s.loop.law.compensator == want.compensator and s.loop.law.pd == want.pd
            info = s.publish_status()
            assert info["design_rig"] == cfg.design_rig.replace("auto", "ideal")
            assert info["net"]["trips"] == [0] * 6, "the net watches the law"
            _steps(s, 50)
            s.update_config(mode="pd")  # a new law: the master differentiates for it
            _steps(s, 2)
            assert s.master.law is s.loop.law and s.config.design_rig == info["design_rig"]
        finally:
            s.stop()
    free = SimpleNamespace(wait_for_new=False, lockstep=False)
    assert device_design_rig(free, None)[0] == FREE_RUNNING_DESIGN_RIG
    assert device_design_rig(SimpleNamespace(wait_for_new=False, lockstep=True), None)[0] == "ideal"
    assert device_design_rig(free, "ideal")[0] == "ideal"
    with pytest.raises(ValueError, match="design rig"):
        DeviceConfig(design_rig="nope")


def test_cli_serve_device_design_rig_runs_that_design_and_rig_is_refused():
    """``serve --device URL --design-rig NAME`` runs the rig's design on the device (the bench JSON and
    the start line say so, with the net's trips); ``--rig`` with a device is refused in one line."""
    import json

    r = subprocess.run([sys.executable, "-m", "haptic", "serve", "--device", "sim://", "--rig", "lab-ethercat",
                        "--port", "0"], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "--rig" in err[0] and "is its own rig" in err[0], r.stderr
    emu, url = _start_emulator("--lockstep", "--operator", "spiral")
    try:
        r = subprocess.run([sys.executable, "-m", "haptic", "serve", "--device", url, "--design-rig", "lab-ethercat",
                            "--port", "0", "--bench-s", "2", "--bench-script", "none"],
                           cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=90)
    finally:
        emu.kill()
        emu.wait()
    assert r.returncode == 0, r.stderr[-2000:]
    assert "design: the design for rig lab-ethercat (--design-rig)" in r.stdout
    rep, _ = json.JSONDecoder().raw_decode(r.stdout[r.stdout.index("\n{") + 1:])
    assert rep["design_rig"] == "lab-ethercat" and rep["device"]["state"] == "enabled", rep
    assert len(rep["net"]["trips"]) == 6 and "sample_gaps" in rep
    assert rep["steps"] > 0 and max(rep["felt_max_n"]) < 5.0, rep["felt_max_n"]
