"""A free-running device whose STATEs come in bursts, and a host that stalls: every STATE still goes
through the force law, in order, once (the law's state advances once per device sample), and only
the newest command of a burst is sent.

The free-running emulator steps in batches (``haptic device-emulator --batch-ticks``, 4 by default)
and sends its STATEs back to back; a loaded host stalls for milliseconds. The host used to skip to
the newest STATE once more than 8 were queued, and the law then differentiated positions over many
device periods as if they were one (the velocity estimate jumped; over the emulator the safety net
fell back, X felt up to 9.9 N). The fake device here is deterministic in content (sample ``k`` is
a function of ``k`` only), so the law's outputs must be those of the same samples fed one at a time,
bit for bit, whatever the timing.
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
from haptic.loop import ControlLoop, DeviceMaster

RATE_HZ = 1000.0
BURST = 3
"""STATEs per burst (sent back to back every ``BURST`` periods)."""
STALL_S = 0.030
"""One host stall mid-run: 30 STATEs queue up (the old skip bound was 8; the bound now is 64)."""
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


def test_bursts_and_a_host_stall_reach_the_law_one_sample_at_a_time():
    params = default_params("pd_sm")
    with BurstyDevice() as fake:
        dev = SafeDevice(UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0),
                         SafetyLimits(ramp_in_s=0.0, command_ttl_s=0.05))
        dev.open()
        try:
            dev.backend.wait_for_new = True  # as haptic bilateral on a free-running device
            master = DeviceMaster(dev)
            law = force_law(params, master.dt_s)
            loop = ControlLoop(master, law)
            n, stall_at = 400, 150

            def on_progress(k):
                if k == stall_at:
                    time.sleep(STALL_S)  # the host is not scheduled for 30 ms

            rec = loop.run(n, on_progress=on_progress, progress_every=stall_at)
            stats = dev.stats()
        finally:
            dev.close()
    assert rec.n_ticks == n and not rec.fault, rec.fault
    assert stats.get("backlog_max", 0) > 8, "the stall queued more STATEs than the old skip bound"
    # every STATE, in order: the positions the law saw are consecutive samples of the fake
    x = rec.x_m[:, 0]
    table = [_sample(k)[0] for k in range(fake.k)]
    start = next(i for i in range(len(table) - n) if table[i] == x[0] and table[i + 1] == x[1])
    np.testing.assert_array_equal(x, table[start:start + n])
    # ... so the law's outputs are those of the same samples fed one at a time, bit for bit
    ref = force_law(params, 1.0 / RATE_HZ)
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
    assert stats.get("backlog_dropped", 0) == 0
    # only the newest command of a burst (or after the stall) went out
    assert stats.get("superseded", 0) > 0
    assert stats["tx_commands"] < rec.n_ticks
