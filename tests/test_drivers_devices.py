"""Simulated, UDP and replay devices through the public entry points: URLs, the pulse plant, the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from haptic.cli import main
from haptic.drivers import (
    DeviceEmulator,
    DeviceState,
    FaultCause,
    Pacing,
    RealtimeLoop,
    ReplayBackend,
    SafeDevice,
    SafetyLimits,
    SimBackend,
    backend_from_url,
    open_device,
    pulse_plant_from_url,
    run_lockstep,
)
from haptic.pacing import RT_NAP_S
from haptic.params import ROBUST_COMPENSATOR


@pytest.fixture(scope="module")
def emulator():
    em = DeviceEmulator(port=0, lockstep=True).start()
    yield em
    em.stop()


def test_emulator_binds_loopback_by_default(emulator):
    assert emulator.host == "127.0.0.1"
    assert emulator._sock.getsockname()[0] == "127.0.0.1"


def test_urls():
    assert isinstance(backend_from_url("sim://"), SimBackend)
    assert backend_from_url("sim://?realtime=1").spec.pacing is Pacing.HOST_PACED
    be = backend_from_url("udp://127.0.0.1:7700?ttl_ms=30&loss=0.1&delay_ms=20")
    assert be.ttl_s == pytest.approx(0.03) and be.faults.loss == 0.1 and be.faults.delay_s == pytest.approx(0.02)
    with pytest.raises(ValueError, match="unknown device URL"):
        backend_from_url("usb://0")
    with pytest.raises(ValueError, match="ttl_ms"):
        backend_from_url("udp://127.0.0.1:1?ttl_ms=abc")
    with pytest.raises(FileNotFoundError):
        backend_from_url("replay:///nonexistent.npz")


def test_sim_spec_comes_from_the_model():
    dev = open_device("sim://")
    spec = dev.spec
    assert spec.effort_limit.tolist() == [60.0] * 3 + [1.0] * 3
    assert spec.workspace_hi[0] == pytest.approx(0.4) and spec.workspace_hi[3] == pytest.approx(math.pi / 3)
    assert spec.nominal_rate_hz == pytest.approx(2500.0)
    dev.close()


def test_pulses_over_udp_reproduce_the_simulated_device(emulator):
    """Same steady velocity within 5 % (it is bit-identical in lockstep), and link statistics."""
    from haptic.experiments.pulses import run_pulse

    runs = {}
    # A generous link timeout: this test is about equality, and CI machines stall for 100+ ms.
    udp_url = emulator.url + "?link_timeout_ms=3000"
    for url in ("sim://", udp_url):
        plant = pulse_plant_from_url(url, axis=0)
        try:
            runs[url] = run_pulse(plant, 0.1, compensator=ROBUST_COMPENSATOR, period_s=2.0, n_periods=2,
                                  keep_signals=False)
            stats = plant.stats()
        finally:
            plant.close()
    v_sim = runs["sim://"].steady_velocity_m_per_s
    v_udp = runs[udp_url].steady_velocity_m_per_s
    assert v_sim == pytest.approx(runs["sim://"].reference_velocity_m_per_s, rel=0.05)
    assert v_udp == pytest.approx(v_sim, rel=0.05)
    assert stats["rx_states"] > 10000 and stats["lost"] == 0 and stats["corrupt"] == 0
    assert stats["faults"] == 0


def test_record_then_replay(tmp_path):
    path = tmp_path / "session.npz"
    assert main(["run", "--duration-s", "0.4", "--record", str(path)]) == 0
    rec = np.load(path)
    assert str(rec["format"]) == "haptic-session-v1" and rec["joint_pos"].shape == (1000, 6)
    be = ReplayBackend(path)
    dev = SafeDevice(be, SafetyLimits(ramp_in_s=0.0))
    dev.open()
    assert dev.spec.driver == "replay" and dev.spec.effort_limit[0] == 60.0
    dev.enable()
    for i in range(1000):
        dev.command(rec["wrench_command"][i])
        s = dev.tick()
        assert s.seq == rec["seq"][i]
        np.testing.assert_array_equal(s.joint_pos, rec["joint_pos"][i])
    assert be.remaining == 0
    s = dev.tick()
    assert not s.valid and np.isnan(s.joint_pos).all()
    dev.tick()
    assert dev.status().cause & FaultCause.DISCONNECT and "end of" in dev.status().message
    dev.close()
    # the replay URL works through the same CLI
    assert main(["run", "--device", f"replay://{path}", "--duration-s", "0.2"]) == 0


def test_run_cli_realtime_and_lockstep_print_stats(capsys):
    assert main(["run", "--realtime", "--duration-s", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "realtime loop: 500 ticks" in out and "deadline misses" in out and "jitter p50/p99/max" in out
    assert main(["run", "--lockstep", "--duration-s", "0.2", "--compensator", "none"]) == 0
    assert "lockstep loop: 500 ticks" in capsys.readouterr().out


def test_run_cli_over_udp(emulator, capsys):
    assert main(["run", "--device", emulator.url, "--duration-s", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "\"rx_states\"" in out and "link " in out


def test_bad_cli_values_are_errors(capsys):
    assert main(["run", "--duration-s", "-1"]) == 2
    assert main(["run", "--axis", "w"]) == 2
    assert main(["run", "--inject-loss", "120", "--duration-s", "0.1"]) == 2


def test_realtime_loop_counts_ticks_and_reports():
    n = [0]

    def tick():
        n[0] += 1

    stats = RealtimeLoop(tick, 2500.0, batch_ticks=5).run(n_ticks=250)
    assert n[0] == 250 and stats.ticks == 250 and stats.mode == "realtime"
    assert stats.achieved_rate_hz > 0 and math.isfinite(stats.jitter_p99_s)
    assert "deadline misses" in stats.format()
    lock = run_lockstep(tick, 100)
    assert lock.ticks == 100 and lock.deadline_misses == 0
    with pytest.raises(ValueError):
        RealtimeLoop(tick, 0.0)
    with pytest.raises(ValueError):
        RealtimeLoop(tick, 100.0, batch_ticks=0)
    for bad in (math.nan, -1e-3):
        with pytest.raises(ValueError, match="spin_s"):
            RealtimeLoop(tick, 100.0, spin_s=bad)


def test_realtime_loop_spins_the_whole_wait_by_default_or_sleeps_when_told():
    n = [0]

    def tick():
        n[0] += 1

    spun = RealtimeLoop(tick, 2500.0).run(n_ticks=100)
    assert spun.spin_s == math.inf and spun.as_dict()["spin_whole_wait"] is True
    assert "spinning the whole wait" in spun.format()
    # the first tick of each batch is timed on its own (the one with the least slack)
    assert 0.0 <= spun.first_tick_p50_s <= spun.first_tick_p99_s and "first of each batch" in spun.format()
    # under a granted SCHED_FIFO the loop must sleep each batch: the kernel throttles an RT task
    # that never does (where FIFO is refused, the whole-wait spin stays)
    rt = RealtimeLoop(tick, 2500.0, rt_priority=1)
    fifo = rt.run(n_ticks=100)
    assert fifo.spin_s == math.inf and fifo.nap_s == (RT_NAP_S if rt.rt_applied else 0.0)
    n[0] -= 100
    slept = RealtimeLoop(tick, 2500.0, spin_s=1e-3).run(n_ticks=100)
    assert slept.as_dict()["spin_whole_wait"] is False and "sleeping until 1 ms" in slept.format()
    assert n[0] == 200


def test_realtime_sim_device_in_a_background_thread():
    dev = SafeDevice(SimBackend(realtime=True), SafetyLimits(ramp_in_s=0.0))
    dev.open()
    dev.enable()
    loop = RealtimeLoop(dev.tick, dev.spec.nominal_rate_hz, batch_ticks=8)
    loop.start()
    e = np.zeros(6)
    e[0] = 2.0  # above the 1.68 N breakaway: the handle moves
    import time

    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.2:
        dev.command(e, ttl_s=1.0)  # from another thread, latest wins; a long TTL: CI may starve this thread
        time.sleep(0.002)
    loop.stop()
    stats = loop.join(2.0)
    assert stats is not None and stats.ticks > 0
    assert dev.state is DeviceState.ENABLED and dev.sample.joint_vel[0] > 0
    dev.close()


def test_run_without_device_is_a_clean_error(capsys):
    assert main(["run", "--device", "udp://127.0.0.1:9?link_timeout_ms=100", "--duration-s", "0.1"]) == 2
    assert "no INFO answer" in capsys.readouterr().err


# ------------------------------------------------------------------------------ first-day inputs (issue 19)
def _ns_available() -> bool:
    import shutil
    import subprocess

    if shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-n", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _ns_available(), reason="unshare -n (a network namespace of its own) is not permitted here")
def test_an_unkeyed_device_beyond_loopback_is_refused_before_any_datagram():
    """Run inside a network namespace of its own (``unshare -n``: only a loopback interface, nothing
    leaves the machine), as the emulator refuses to serve beyond loopback without a key. The host
    used to say HELLO (and wait for INFO) instead."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    code = ("import socket, sys\n"
            "sent = []\n"
            "orig = socket.socket.sendto\n"
            "def sendto(self, *a):\n"
            "    sent.append(a[-1])\n"
            "    return orig(self, *a)\n"
            "socket.socket.sendto = sendto\n"
            "from haptic.cli import main\n"
            "rc = main(['run', '--device', 'udp://10.255.255.1:7700', '--duration-s', '1'])\n"
            "print('RC', rc, 'SENT', len(sent))\n")
    r = subprocess.run(["unshare", "-n", sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                       timeout=120, env=dict(__import__("os").environ, PYTHONPATH=str(root)))
    print(r.stdout, r.stderr)
    assert "RC 2 SENT 0" in r.stdout, r.stdout + r.stderr
    assert "beyond loopback" in r.stderr and "key_file" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("argv, words", [
    (["--device", "udp://127.0.0.1:70000"], "port 70000 is outside 1..65535"),
    (["--rate-hz", "1e9"], "--rate-hz must be in 100..20000 Hz"),
    (["--record", "/proc/no-such-dir/x.npz"], "--record"),
    (["--json", "/proc/x.json"], "--json '/proc/x.json': cannot"),
])
def test_bad_run_inputs_exit_2_in_one_line_before_any_work(argv, words, capsys):
    assert main(["run", *argv, "--duration-s", "0.1"]) == 2
    err = capsys.readouterr()
    lines = [x for x in err.err.splitlines() if x.strip()]
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in err.err, err.err
    assert "haptic run: sim://" not in err.out, "nothing ran"


@pytest.mark.parametrize("content", [b"garbage\n", b"PK\x03\x04garbage", None])
def test_replay_of_something_that_is_not_a_recording_says_so(content, tmp_path, capsys):
    p = tmp_path / "garbage.json"
    if content is None:
        np.savez(p.with_suffix(".npz"), a=1)
        p = p.with_suffix(".npz")
    else:
        p.write_bytes(content)
    assert main(["run", "--device", f"replay://{p}", "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"{p} is not a haptic-session-v1 recording" in err and "pickle" not in err and "Traceback" not in err, err


def test_the_rate_range_is_what_info_may_declare():
    from haptic.drivers.cli import RATE_HZ_RANGE
    from haptic.drivers.protocol import INFO_BOUNDS

    assert RATE_HZ_RANGE == INFO_BOUNDS.rate_hz


def test_realtime_section_restores_the_scheduler_and_the_collector():
    """``haptic.pacing.realtime_section`` (``bilateral --rt-priority``): inside, SCHED_FIFO where
    granted and the collector off; after, both as they were, also when the block raises. A
    priority outside 1..99 is refused by name before anything changes."""
    import gc
    import os

    from haptic.pacing import realtime_section

    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    assert gc.isenabled()
    with pytest.raises(RuntimeError, match="inside"):
        with realtime_section(1) as granted:
            assert not gc.isenabled()
            if granted:
                assert os.sched_getscheduler(0) == os.SCHED_FIFO
            raise RuntimeError("inside")
    assert gc.isenabled()
    if policy is not None:
        assert os.sched_getscheduler(0) == policy
    with pytest.raises(ValueError, match="1..99"):
        with realtime_section(100):
            pass
    with pytest.raises(ValueError, match="rt_priority"):
        RealtimeLoop(lambda: None, 2500.0, rt_priority=0)


def test_bilateral_rt_priority_changes_timing_not_the_maths():
    """The lockstep sim:// run under ``rt_priority`` (granted or refused) is the run without it,
    bit for bit: the section only changes who gets the CPU."""
    from haptic.experiments.bilateral_device import run_bilateral_device

    plain = run_bilateral_device("sim://", "pd_sm", 0.4)
    rt = run_bilateral_device("sim://", "pd_sm", 0.4, rt_priority=1)
    assert isinstance(rt.info["rt_granted"], bool) and plain.info["rt_granted"] is False
    np.testing.assert_array_equal(plain.f_o, rt.f_o)
    np.testing.assert_array_equal(plain.f_mot, rt.f_mot)
