"""The bilateral loop with the master behind a driver: UDP (lockstep emulator) vs sim://, the
ordering of the controllers, a dead link, bad input."""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from haptic.bilateral import BilateralLoop
from haptic.loop import ControlLoop, DeviceMaster, ForceLaw
from haptic.drivers import DeviceEmulator, SimBackend
from haptic.experiments import bilateral_device as bd
from haptic.operator import rig_operator

ROOT = Path(__file__).resolve().parent.parent
#: Short runs: 0.6 s at rest (the 0.5 s force ramp-in), then the first 0.8 s of the Table 1 spiral.
START_DELAY_S = 0.6
DURATION_S = 1.4


def _python_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.fixture(scope="module")
def runs():
    """pd and pd_sm, each over UDP (in-process lockstep emulator with the hand) and over sim://."""
    out = {}
    for mode in ("pd", "pd_sm"):
        em = DeviceEmulator(port=0, lockstep=True,
                            backend=SimBackend(operator=rig_operator("spiral", start_delay_s=START_DELAY_S))).start()
        try:
            out[mode, "udp"] = bd.run_bilateral_device(em.url, mode, DURATION_S)
        finally:
            em.stop()
        out[mode, "sim"] = bd.run_bilateral_device("sim://", mode, DURATION_S, start_delay_s=START_DELAY_S)
    return out


@pytest.mark.parametrize("mode", ["pd", "pd_sm"])
def test_udp_felt_force_agrees_with_sim(runs, mode):
    """The lockstep emulator over UDP and the in-process device give the same run, sample for sample."""
    u, s = runs[mode, "udp"], runs[mode, "sim"]
    mu, ms = bd.device_metrics(u), bd.device_metrics(s)
    assert u.n_ticks == s.n_ticks
    assert mu["felt_max"][:3] == pytest.approx(ms["felt_max"][:3], rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(u.f_o, s.f_o, rtol=1e-9, atol=1e-12)
    assert min(ms["felt_max"][:3]) > 0.01, "the hand really moved the handle"
    st = u.info["device_stats"]
    assert st["rx_states"] >= u.n_ticks and st["lost"] == 0 and st["link"] == "up"


def test_pd_sm_below_pd_on_every_translational_axis(runs):
    for link in ("udp", "sim"):
        pd = bd.device_metrics(runs["pd", link])
        sm = bd.device_metrics(runs["pd_sm", link])
        for i, ax in enumerate("xyz"):
            assert sm["felt_max"][i] < pd["felt_max"][i], (link, ax, sm["felt_max"], pd["felt_max"])
        assert max(sm["slave_tracking_error_max_m"]) < 1e-6
        assert max(sm["motor_peak"][:3]) <= 60.0 + 1e-9


def test_device_loop_is_the_spine_with_the_default_design():
    """No copy of the tick: the device loop is a ControlLoop whose law is the in-process loop's."""
    from haptic.bilateral import default_params

    loop = BilateralLoop(default_params("pd_sm"))
    dev_loop = bd.device_loop(_sim_device(), bd.device_params("pd_sm"))
    assert type(dev_loop) is ControlLoop and isinstance(loop, ControlLoop)
    assert isinstance(dev_loop.master, DeviceMaster) and type(dev_loop.law) is ForceLaw
    assert dev_loop.law.pd == loop.law.pd and dev_loop.law.compensator == loop.law.compensator
    dev_loop.master.device.close()


def _sim_device():
    from haptic.drivers import SafeDevice

    return SafeDevice(SimBackend(operator=rig_operator("spiral"))).open()


def test_dead_link_ends_in_zero_force_and_a_reported_fault():
    emu = subprocess.Popen(
        [sys.executable, "-m", "haptic", "device-emulator", "--port", "0", "--lockstep", "--operator", "spiral",
         "--start-delay-s", "0.2", "--duration-s", "60"],
        cwd=ROOT, env=_python_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    box: dict = {}
    # The kill waits for ticks, not for wall-clock time: a loaded machine may run the first ticks
    # seconds late (CI once got 2 ticks in 3 s). 2500 ticks = 1 s of loop time, past the 0.2 s at
    # rest and the 0.5 s force ramp-in, so the force is on when the link dies.
    ran = threading.Event()
    try:
        line = emu.stdout.readline()
        m = re.search(r"udp://127\.0\.0\.1:(\d+)", line)
        assert m, line
        # 2 s, not the default 100 ms: a loaded machine can starve the emulator process for more
        # than 100 ms (CI saw 102 ms), which would end the run on LINK_DOWN before the kill. The
        # kill itself is then detected 2 s later, well inside the join bound below.
        url = f"udp://127.0.0.1:{m.group(1)}?link_timeout_ms=2000"

        def progress(k, n):
            if k >= 2500:
                ran.set()

        def run():
            try:
                box["result"] = bd.run_bilateral_device(url, "pd", 60.0, on_progress=progress)
            except BaseException as exc:  # noqa: BLE001 -- the test asserts that nothing escapes
                box["error"] = exc
            finally:
                ran.set()  # ended early (a fault or an error): the asserts below say which

        t = threading.Thread(target=run, daemon=True)
        t.start()
        # Generous bound for a stalled machine only; a healthy one gets there in about 1 s.
        assert ran.wait(300.0), "the loop made no progress in 300 s"
        assert t.is_alive(), f"the loop ended before the kill: {box}"
        emu.kill()
        t.join(120.0)
        assert not t.is_alive(), "the loop must end by itself once the link is dead"
    finally:
        if emu.poll() is None:
            emu.kill()
        emu.communicate(timeout=10)
    assert "error" not in box, f"an exception escaped: {box.get('error')!r}"
    r = box["result"]
    assert r.n_ticks >= 2500, "the loop ran with the device alive first"
    assert np.abs(np.nan_to_num(r.f_act)).max() > 0.0, "force was on before the kill"
    assert "LINK_DOWN" in r.fault and r.info["device_state"] == "fault", r.fault
    assert np.all(r.f_act[r.n_ticks - 1] == 0.0), "zero force once the fault latched"
    assert bd.device_metrics(r)["final_written"] == [0.0] * 6
    assert r.info["device_stats"]["link_down_events"] >= 1


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown bilateral mode 'pid'"):
        bd.run_bilateral_device("sim://", "pid", 1.0)
    for bad in (math.nan, math.inf, 0.0, -1.0):
        with pytest.raises(ValueError, match="duration_s must be finite and > 0"):
            bd.run_bilateral_device("sim://", "pd", bad)
    with pytest.raises(ValueError, match="unknown device URL"):
        bd.run_bilateral_device("tcp://x:1", "pd", 1.0)
    with pytest.raises(ValueError, match="unknown operator"):
        rig_operator("robot")
    parser = argparse.ArgumentParser()
    bd.register(parser.add_subparsers())
    with pytest.raises(SystemExit):
        parser.parse_args(["bilateral", "--mode", "pid"])
    with pytest.raises(SystemExit):  # argparse names the option and exits 2 before any work
        parser.parse_args(["bilateral", "--duration-s", "nan"])


def test_command_prints_forces_and_link_stats(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    bd.register(parser.add_subparsers())
    out = tmp_path / "r.json"
    args = parser.parse_args(["bilateral", "--device", "sim://", "--mode", "pd", "--duration-s", "0.2",
                              "--json", str(out)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "max |F_o|" in text and "slave tracking error" in text and "link/device stats()" in text
    import json

    rep = json.loads(out.read_text())
    assert rep["metrics"]["n_ticks"] == 500 and len(rep["metrics"]["felt_max"]) == 6


def test_a_batching_device_in_lockstep():
    """``sim://?batch=4``: the device steps 4 periods with the newest command and answers them in a
    row (the free-running emulator's delivery, with a host that is never late). batch=1 is the plain
    device bit for bit; with the lab design the compensator holds there (net not tripped, felt
    <= 0.10 N on the spiral's start) although a command acts 1-4 periods after its sample."""
    from haptic.rig import RIG_PRESETS

    lab = RIG_PRESETS["lab-ethercat"]
    one = bd.run_bilateral_device("sim://?batch=1", "pd_sm", DURATION_S, start_delay_s=START_DELAY_S, design_rig=lab)
    plain = bd.run_bilateral_device("sim://", "pd_sm", DURATION_S, start_delay_s=START_DELAY_S, design_rig=lab)
    np.testing.assert_array_equal(one.f_o, plain.f_o)
    four = bd.run_bilateral_device("sim://?batch=4", "pd_sm", DURATION_S, start_delay_s=START_DELAY_S, design_rig=lab)
    assert not four.fault and not four.info["net"]["fell_back"]
    felt = np.abs(four.f_o[:, :3]).max(axis=0)
    assert (felt <= 0.10).all() and felt.min() > 0.01, felt
    assert not np.array_equal(four.f_o, plain.f_o)
    with pytest.raises(ValueError, match="batch"):
        bd.run_bilateral_device("sim://?batch=2.5", "pd_sm", 0.01)
