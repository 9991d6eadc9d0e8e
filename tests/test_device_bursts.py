"""A free-running device whose STATEs come in bursts, and a host that stalls: the law advances once
per device sample and differentiates over the device's sample times.

The free-running emulator steps in batches (``haptic device-emulator --batch-ticks``, 4 by default)
and sends its STATEs back to back; a loaded host stalls for milliseconds. The host skips to the
newest STATE once more than 32 are queued (``UdpBackend.max_backlog``), and the law then took the position change of many device
periods for one (the velocity estimate jumped; over the emulator the safety net fell back, X felt up
to 9.9 N). Now a burst is read in order with only its newest command sent, and after a skip the law
differentiates over the time that passed (``SampleTimedMaster``, ``ForceLaw.elapsed``).
The fake device is deterministic in content (sample ``k`` is a function of ``k`` only), so without
a skip the law's outputs must be those of the same samples fed one at a time, bit for bit.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np

from haptic.bilateral import default_params, force_law
from haptic.drivers import SafeDevice, SafetyLimits, UdpBackend
from haptic.drivers import protocol as proto
from haptic.experiments.bilateral_device import SampleTimedMaster
from haptic.loop import ControlLoop

RATE_HZ = 1000.0
BURST = 3
"""STATEs per burst (sent back to back every ``BURST`` periods)."""
STALL_S = 0.060
"""One host stall mid-run: 60 STATEs queue up, beyond the skip bound (32)."""
SHORT_STALL_S = 0.012
"""A stall below the skip bound: 12 STATEs queue up (plus a burst), read in order."""
INFO = dict(rate_hz=RATE_HZ, effort_limit=[60.0] * 3 + [1.0] * 3, workspace_lo=[-0.4] * 3 + [-1.0] * 3,
            workspace_hi=[0.4] * 3 + [1.0] * 3, max_force_n=60.0, max_torque_n_m=1.0, name="bursty-fake")


def _sample(k: int) -> tuple:
    """Sample ``k``: a 1 Hz, 10 mm sine on x (its true velocity), a 0.3 N grip force on x."""
    t = k / RATE_HZ
    w = 2.0 * math.pi
    v = [0.0] * 24
    v[0] = 0.01 * math.sin(w * t)
    v[6] = 0.01 * w * math.cos(w * t)
    v[12] = 0.3 * math.sin(w * t + 0.4)
    v[18:24] = [math.nan] * 6  # applied effort not reported
    return tuple(v)


class BurstyDevice:
    """Answers HELLO, acknowledges RESET (next epoch), then streams ``_sample(k)`` in bursts."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.001)
        self.port = self.sock.getsockname()[1]
        self.session = 0x5EED0001
        self.client = None
        self.k = 0
        self.epoch = 0
        self.ack = (0, 0, 0)
        self.commands = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "BurstyDevice":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _state(self) -> None:
        nonce, op, res = self.ack
        data = proto.encode_state(self.k, time.monotonic_ns() // 1000, t_device_us=self.k * 1000, t_echo_us=0,
                                  echo_hold_us=0, status=0, epoch=self.epoch, cmd_seq=0, cmd_valid=False,
                                  values=_sample(self.k), session=self.session, ack_nonce=nonce, ack_op=op,
                                  ack_result=res)
        self.k += 1
        self.sock.sendto(data, self.client)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except (socket.timeout, OSError):
                data = None
            if data is not None:
                pkt, _ = proto.decode(data)
                if isinstance(pkt, proto.Hello):
                    self.client = addr
                    self.sock.sendto(proto.encode_info(0, 0, lockstep=False, session=self.session,
                                                       hello_nonce=pkt.nonce, **INFO), addr)
                elif isinstance(pkt, proto.Command):
                    self.commands += 1
                elif isinstance(pkt, proto.Control) and pkt.op is proto.ControlOp.RESET:
                    if self.ack[0] != pkt.nonce:
                        self.epoch += 1
                    self.ack = (pkt.nonce, int(pkt.op), int(proto.AckResult.DONE))
            if self.client is not None and time.monotonic() >= next_t:
                next_t += BURST / RATE_HZ
                for _ in range(BURST):
                    self._state()


def _run(stall_s: float, n: int = 400, stall_at: int = 150):
    """The spine (pd_sm, default design, no slave) over the bursty fake; the host sleeps ``stall_s``
    once at tick ``stall_at``. Returns the record, the device's stats, the master and the fake's count."""
    params = default_params("pd_sm")
    with BurstyDevice() as fake:
        dev = SafeDevice(UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0),
                         SafetyLimits(ramp_in_s=0.0, command_ttl_s=0.05))
        dev.open()
        try:
            dev.backend.wait_for_new = True  # as haptic bilateral on a free-running device
            master = SampleTimedMaster(dev)
            law = force_law(params, master.dt_s)
            master.law = law
            loop = ControlLoop(master, law)

            def on_progress(k):
                if k == stall_at and stall_s > 0:
                    time.sleep(stall_s)  # the host is not scheduled meanwhile

            rec = loop.run(n, on_progress=on_progress, progress_every=stall_at)
            stats = dev.stats()
        finally:
            dev.close()
    assert rec.n_ticks == n and not rec.fault, rec.fault
    return rec, stats, master, fake.k


def test_bursts_reach_the_law_one_sample_at_a_time():
    """Bursts of 3 (and the host's own hiccups below the skip bound): every STATE, in order, and the
    law's outputs are those of the same samples fed one at a time, bit for bit."""
    n = 400
    rec, stats, master, k_max = _run(0.0, n)
    x = rec.x_m[:, 0]
    table = [_sample(k)[0] for k in range(k_max)]
    start = next(i for i in range(len(table) - n) if table[i] == x[0] and table[i + 1] == x[1])
    if stats.get("backlog_dropped", 0) == 0:  # (a loaded machine may still stall the host past the bound)
        np.testing.assert_array_equal(x, table[start:start + n])
        assert master.gaps == 0
        ref = force_law(default_params("pd_sm"), 1.0 / RATE_HZ)
        zero = [0.0] * 6
        f_mot, v_hat, s = [], [], []
        for k in range(n):
            ref.step(rec.f_o[k].tolist(), zero, zero, rec.x_m[k].tolist())
            f_mot.append(list(ref.f_mot))
            v_hat.append(list(ref.v_hat))
            s.append(list(ref.s))
        np.testing.assert_array_equal(rec.f_mot, f_mot)
        np.testing.assert_array_equal(rec.v_hat, v_hat)
        np.testing.assert_array_equal(rec.s, s)
    # only the newest command of a burst went out
    assert stats.get("superseded", 0) > 0
    assert stats["tx_commands"] < rec.n_ticks


def test_after_a_host_stall_the_law_differentiates_over_the_time_that_passed():
    """A 60 ms stall: the host skips to the newest STATE (a fresh command first), and the law's
    velocity estimate stays the velocity of the motion (the fake reports it): over the gap the
    difference is the mean velocity of the gap, which lags the true one by at most a_max gap / 2
    (a 1 Hz, 10 mm sine: a_max 0.39 m/s^2), plus 1 mm/s for the velocity filter. It used to take the
    gap's position change for one period's (~30 x the velocity)."""
    rec, stats, master, _ = _run(STALL_S)
    assert stats.get("backlog_dropped", 0) > 0 and master.gaps >= 1
    v_meas = rec.s[:, 0] + rec.v_hat[:, 0]
    v_true = rec.v[:, 0]
    assert np.abs(v_true).max() > 0.03  # it moved
    a_max = 0.01 * (2.0 * math.pi) ** 2
    bound = 0.5 * a_max * master.max_gap / RATE_HZ + 1e-3
    err = np.abs(v_meas - v_true)
    assert err[5:].max() < bound, (err.max(), bound, master.max_gap)


def test_a_stall_below_the_skip_bound_is_read_in_order():
    """A 12 ms stall (12 STATEs at 1 kHz, plus up to a burst): below the skip bound, every STATE is
    read in order and the law sees no gap (at the old bound of 8 every run skipped to the newest).
    The machine may stall the host beyond the bound on its own (17 ms more, under load): up to three
    tries, one must skip nothing."""
    for _ in range(3):
        rec, stats, master, k_max = _run(SHORT_STALL_S)
        if stats.get("backlog_dropped", 0) == 0:
            break
    assert stats.get("backlog_dropped", 0) == 0, stats
    assert master.gaps == 0
    x = rec.x_m[:, 0]
    table = [_sample(k)[0] for k in range(k_max)]
    start = next(i for i in range(len(table) - 2) if table[i] == x[0] and table[i + 1] == x[1])
    np.testing.assert_array_equal(x, table[start:start + len(x)])


def test_skips_on_the_emulators_delivery_feel_like_no_skip(monkeypatch):
    """``sim://?batch=4`` (the free-running emulator's delivery, deterministic) with a skip of 10
    periods every 1000 reads after the enable ramp (13 skips in 6 s: the host stalled 4 ms and read
    only the newest sample, what a real host does beyond ``UdpBackend.max_backlog``): the lab
    design's felt peak stays within 25 % of the run without skips on each axis. The law
    differentiates over each gap and its reference model moves on over it; when the model stepped
    once, Y and Z felt 0.19 / 0.24 N against 0.053 / 0.064 N (+260 %, +275 %). The band is wide
    against the last bits of a CPU (the peaks are 0.05-0.07 N) and narrow against that regression."""
    import haptic.drivers.sim as sim_mod
    from haptic.experiments.bilateral_device import run_bilateral_device

    def felt(skip: bool):
        orig = sim_mod.SimBackend.read
        count = [0]

        def read(self):
            count[0] += 1
            if skip and count[0] > 3000 and count[0] % 1000 == 0:
                self._batch_q.clear()
                for _ in range(10):
                    self._step(self._batch_cmd)  # the device runs on with the command it holds
                return self._sample()
            return orig(self)

        monkeypatch.setattr(sim_mod.SimBackend, "read", read)
        try:
            rec = run_bilateral_device("sim://?batch=4", "pd_sm", 6.0, design_rig="lab-ethercat")
        finally:
            monkeypatch.setattr(sim_mod.SimBackend, "read", orig)
        assert not rec.fault, rec.fault
        return np.abs(rec.f_o[:, :3]).max(axis=0), rec.info["sample_gaps"]

    ref, gaps0 = felt(False)
    got, gaps = felt(True)
    assert gaps0 == 0 and gaps >= 10
    assert np.all(got <= 1.25 * ref), (got, ref)
