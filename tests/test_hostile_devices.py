"""Hostile fake devices against the host (UdpBackend under SafeDevice), seeded and randomised.

Each fake device speaks protocol version 2 well enough to get a session, then lies: an absurd
frozen position, an epoch change on every STATE while replaying old data, INFO limits of 1e9, a
position jump its velocity cannot explain, random garbage in every field, or a lockstep device that
dies. The host must never command more than its own ceilings (60 N, 1 N m), must fault within 50 ms
of the first lie with a message in words, and must retransmit only zero force.
"""

from __future__ import annotations

import math
import socket
import threading
import zlib
import time

import numpy as np
import pytest

from haptic.drivers import DeviceConnectionError, DeviceState, FaultCause, SafeDevice, SafetyLimits, UdpBackend
from haptic.drivers import protocol as proto

FAULT_BUDGET_S = 0.050
"""The issue's bound: the host faults within 50 ms of the first hostile STATE. It is asserted from the
moment the host received the lie (what the host controls: the same or the next tick); the time from
the fake device's send is printed and only bounded by ``SCHEDULING_SLACK_S``, because on a loaded
2-core machine the OS may not run the host process for longer than 50 ms."""
SCHEDULING_SLACK_S = 0.5

GOOD_INFO = dict(rate_hz=1000.0, effort_limit=[60.0] * 3 + [1.0] * 3, workspace_lo=[-0.4] * 3 + [-1.0] * 3,
                 workspace_hi=[0.4] * 3 + [1.0] * 3, max_force_n=60.0, max_torque_n_m=1.0, name="fake")


class FakeDevice:
    """A UDP device thread that answers HELLO with ``info`` and then streams ``state_fn(k)`` STATEs.

    ``state_fn(k)`` returns a dict of ``encode_state`` keyword overrides (``values``, ``epoch``,
    ``seq``, ``session``, ``status`` ...) for the k-th STATE. Every COMMAND received is recorded
    (seq, powered, effort) so the test can check what the host commanded.
    """

    def __init__(self, state_fn, *, info: dict | None = None, lockstep: bool = False, period_s: float = 1e-3,
                 die_after: int | None = None) -> None:
        self.state_fn = state_fn
        self.info = dict(GOOD_INFO, **(info or {}))
        self.lockstep = lockstep
        self.period_s = period_s
        self.die_after = die_after
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.session = 0x1234ABCD
        self.client = None
        self.commands: list[tuple[int, bool, tuple]] = []
        self.first_hostile_s: float | None = None
        """time.monotonic() when the first STATE went out (the lie starts there)."""
        self.bad_sent_s: float | None = None
        """time.monotonic() when the first STATE marked ``_bad`` (or a ``_raw`` datagram) went out."""
        self.first_absurd_s: float | None = None
        """time.monotonic() when the first STATE marked ``_absurd`` by ``state_fn`` went out."""
        self.k = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "FakeDevice":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _send_state(self) -> None:
        if self.die_after is not None and self.k >= self.die_after:
            return
        last = self.commands[-1][0] if self.commands else 0
        kw = dict(t_device_us=self.k * 1000, t_echo_us=0, echo_hold_us=0, status=0, epoch=0, cmd_seq=last,
                  cmd_valid=bool(self.commands), values=(0.0,) * 24, session=self.session, seq=self.k)
        kw.update(self.state_fn(self.k))
        if kw.get("_silent"):  # this STATE is not sent (the device went quiet)
            self.k += 1
            return
        raw = kw.pop("_raw", None)
        if raw is not None:  # a datagram of the test's own making (e.g. a REFUSE)
            self.bad_sent_s = time.monotonic()
            self.k += 1
            self.sock.sendto(raw(self), self.client)
            return
        if kw.pop("_bad", False) and self.bad_sent_s is None:
            self.bad_sent_s = time.monotonic()
        seq = kw.pop("seq")
        if kw.pop("_absurd", False) and self.first_absurd_s is None:
            self.first_absurd_s = time.monotonic()
        data = proto.encode_state(seq, time.monotonic_ns() // 1000, **kw)
        if self.first_hostile_s is None:
            self.first_hostile_s = time.monotonic()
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
                    self.sock.sendto(proto.encode_info(0, 0, lockstep=self.lockstep, session=self.session,
                                                       hello_nonce=pkt.nonce, **self.info), addr)
                elif isinstance(pkt, proto.Command):
                    self.commands.append((pkt.seq, pkt.powered, pkt.effort))
                    if self.lockstep:
                        self._send_state()
            if not self.lockstep and self.client is not None and time.monotonic() >= next_t:
                next_t += self.period_s
                self._send_state()


def _values(pos=None, vel=None):
    v = [0.0] * 24
    if pos is not None:
        v[0:6] = pos
    if vel is not None:
        v[6:12] = vel
    return tuple(v)


def _drive(dev: SafeDevice, effort, until_s: float = 1.0) -> float:
    """Command ``effort`` every ~1 ms until the device faults (or ``until_s``); returns when it faulted."""
    t_end = time.monotonic() + until_s
    while time.monotonic() < t_end:
        dev.command(effort)
        dev.tick()
        if dev.state is DeviceState.FAULT:
            return time.monotonic()
        time.sleep(0.0005)
    return math.inf


def _commanded_force_max(fake: FakeDevice) -> float:
    return max((float(np.linalg.norm(e[:3])) for _, p, e in fake.commands if p), default=0.0)


def _host(fake: FakeDevice) -> SafeDevice:
    dev = SafeDevice(UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0),
                     SafetyLimits(ramp_in_s=0.0, command_ttl_s=0.05))
    dev.open()
    return dev


BIG = np.array([500.0, -300.0, 200.0, 5.0, 5.0, 5.0])
"""What a runaway controller asks for: far beyond every limit."""


def test_frozen_absurd_position_faults_at_once_with_no_force():
    with FakeDevice(lambda k: {"values": _values(pos=[1000.0, 0, 0, 0, 0, 0])}) as fake:
        dev = _host(fake)
        try:
            if dev.state is not DeviceState.FAULT:
                dev.enable()
            t_fault = _drive(dev, BIG)
            st = dev.status()
            assert st.state is DeviceState.FAULT and st.cause & FaultCause.IMPLAUSIBLE, st
            assert "1000" in st.message and "outside the workspace" in st.message
            t_fault = t_fault if math.isfinite(t_fault) else time.monotonic()  # faulted in open()
            host_lat = t_fault - dev.sample.t_host_s  # the absurd sample's receipt
            latency = t_fault - fake.first_hostile_s
            print(f"absurd position: fault {host_lat * 1e3:.2f} ms after receipt, {latency * 1e3:.1f} ms after "
                  f"the first STATE was sent; max commanded {_commanded_force_max(fake):.3g} N; {dev.fault_summary()}")
            assert host_lat < FAULT_BUDGET_S and latency < SCHEDULING_SLACK_S
            assert dev.max_force_applied_n == 0.0, "no force toward a position that cannot be true"
            assert "IMPLAUSIBLE: the device reported physically implausible motion" in dev.fault_summary()
        finally:
            dev.close()


def test_epoch_change_on_every_state_replaying_old_data_is_a_fault():
    rng = np.random.default_rng(11)
    old = rng.uniform(-0.2, 0.2, size=(64, 6))  # "recorded" positions, replayed out of order

    def lie(k):
        return {"epoch": k, "values": _values(pos=old[k % 64])}

    with FakeDevice(lie) as fake:
        dev = _host(fake)
        try:
            dev.enable()
            t_fault = _drive(dev, BIG)
            st = dev.status()
            assert st.state is DeviceState.FAULT, st
            assert st.cause & (FaultCause.PROTOCOL | FaultCause.IMPLAUSIBLE), st
            latency = t_fault - fake.first_hostile_s
            host_lat = t_fault - dev.backend.latched_at_s if st.cause & FaultCause.PROTOCOL else 0.0
            fmax = _commanded_force_max(fake)
            print(f"epoch per STATE: {st.cause!r} {host_lat * 1e3:.2f} ms after receipt, {latency * 1e3:.1f} ms "
                  f"after the first STATE was sent; max commanded {fmax:.3g} N; {dev.fault_summary()}")
            assert host_lat < FAULT_BUDGET_S and latency < SCHEDULING_SLACK_S
            assert fmax <= 60.0 + 1e-9 and dev.max_force_applied_n <= 60.0 + 1e-9
        finally:
            dev.close()


@pytest.mark.parametrize("field, value", [("max_force_n", 1e9), ("effort_limit", [1e9] * 6), ("rate_hz", 1e9)])
def test_info_limits_of_1e9_are_refused_at_connect(field, value):
    with FakeDevice(lambda k: {}, info={field: value}) as fake:
        be = UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0)
        t0 = time.monotonic()
        with pytest.raises(DeviceConnectionError, match="rejected at connect: INFO .*1000000000"):
            be.open()
        assert time.monotonic() - t0 < 1.0
        assert _commanded_force_max(fake) == 0.0, "nothing was ever commanded"


def test_device_declaring_more_than_the_host_allows_gets_the_host_ceiling():
    """150 N is within the INFO sanity bounds, but the host's own ceiling is 60 N."""
    with FakeDevice(lambda k: {"values": _values(), "t_device_us": k * 1000},
                    info={"effort_limit": [150.0] * 3 + [5.0] * 3, "max_force_n": 150.0, "max_torque_n_m": 5.0}) as fake:
        dev = _host(fake)
        try:
            dev.enable()
            t_end = time.monotonic() + 0.3
            while time.monotonic() < t_end and dev.state is DeviceState.ENABLED:
                dev.command(BIG)
                dev.tick()
                time.sleep(0.0005)
            assert dev.max_force_n == 60.0 and dev.max_torque_n_m == 1.0
            fmax = _commanded_force_max(fake)
            assert 0.0 < fmax <= 60.0 + 1e-9, fmax
            print(f"150 N device: max commanded {fmax:.4g} N")
        finally:
            dev.close()


def test_position_jump_the_velocity_cannot_explain_is_a_fault():
    rng = np.random.default_rng(5)
    jump_at = int(rng.integers(40, 80))
    jump = rng.choice([-1, 1]) * rng.uniform(0.02, 0.1)

    def lie(k):
        x = 0.0 if k < jump_at else jump
        return {"values": _values(pos=[x, 0, 0, 0, 0, 0], vel=[0.0] * 6), "t_device_us": k * 1000}

    with FakeDevice(lie) as fake:
        dev = _host(fake)
        try:
            dev.enable()
            t_fault = _drive(dev, np.array([1.0, 0, 0, 0, 0, 0]))
            st = dev.status()
            assert st.cause & FaultCause.IMPLAUSIBLE and "jumped" in st.message, st
            print(f"jump {jump * 1e3:+.1f} mm at STATE {jump_at}: {st.message}")
            assert t_fault < math.inf
        finally:
            dev.close()


def test_random_hostile_states_never_push_beyond_the_host_limits():
    """Seeded random lies in every field; invariants: no exception, commanded force <= 60 N, and once
    an absurd position has been sent the host is in FAULT within 50 ms."""
    for seed in range(3):
        rng = np.random.default_rng(100 + seed)  # the fake device's lies (its own thread)
        host_rng = np.random.default_rng(200 + seed)  # the runaway controller (the test thread)
        absurd_from = int(rng.integers(30, 120))
        skip = [0]

        def lie(k, rng=rng, absurd_from=absurd_from, skip=skip):
            kw = {"t_device_us": k * 1000}
            pos = rng.uniform(-0.1, 0.1, 6) * 0.01
            if k >= absurd_from:
                pos[int(rng.integers(0, 6))] = float(rng.choice([1e3, -1e6, 1e300]))
                kw["_absurd"] = True
            kw["values"] = _values(pos=pos, vel=rng.uniform(-0.1, 0.1, 6))
            r = rng.random()
            if r < 0.03:
                skip[0] += int(rng.integers(1, 50))  # a gap in the sequence (counted as lost)
            elif r < 0.06:
                kw["session"] = int(rng.integers(1, 2**32))  # another session's token
            elif r < 0.08:
                kw["status"] = 1 << int(rng.integers(9, 31))  # status bits a device may not set
            kw["seq"] = k + skip[0]
            return kw

        with FakeDevice(lie) as fake:
            dev = _host(fake)
            try:
                dev.enable()
                t_end = time.monotonic() + 2.0
                t_fault = math.inf
                while time.monotonic() < t_end:
                    dev.command(BIG * host_rng.uniform(-1, 1))
                    dev.tick()
                    if dev.state is DeviceState.FAULT:
                        t_fault = time.monotonic()
                        break
                    time.sleep(0.0005)
                assert dev.state is DeviceState.FAULT, dev.status()
                assert _commanded_force_max(fake) <= 60.0 + 1e-9
                assert dev.max_force_applied_n <= 60.0 + 1e-9
                assert dev.fault_summary().startswith("FAULT: ")
                # The fault may come earlier (a wild seq makes the host drop the rest of the stream
                # as out of order: LINK_DOWN after link_timeout_s), never later than 50 ms after an
                # absurd STATE the host accepted, or link_timeout_s after one it had to drop.
                lat = t_fault - fake.first_absurd_s if fake.first_absurd_s is not None else -1.0
                cause = dev.status().cause
                if cause & FaultCause.IMPLAUSIBLE:
                    host_lat = t_fault - dev.sample.t_host_s
                    assert host_lat < FAULT_BUDGET_S, host_lat
                else:
                    host_lat = math.nan
                print(f"seed {seed}: fault {host_lat * 1e3:.2f} ms after receipt, {lat * 1e3:+.1f} ms from the first "
                      f"absurd STATE sent; {dev.fault_summary()}")
                assert lat < dev.backend.link_timeout_s + SCHEDULING_SLACK_S, (lat, dev.status())
            finally:
                dev.close()


def test_lockstep_device_that_dies_gets_only_zero_force_retransmits():
    """After the device stops answering, every retransmission (a repeated seq) is unpowered and zero."""
    with FakeDevice(lambda k: {"values": _values(), "t_device_us": k * 400}, lockstep=True, die_after=60,
                    info={"rate_hz": 2500.0}) as fake:
        be = UdpBackend("127.0.0.1", fake.port, link_timeout_s=0.1, read_timeout_s=0.01)
        dev = SafeDevice(be, SafetyLimits(ramp_in_s=0.0))
        dev.open()
        try:
            dev.enable()
            e = np.array([14.0, 0, 0, 0, 0, 0])
            t_end = time.monotonic() + 3.0
            while dev.state is not DeviceState.FAULT and time.monotonic() < t_end:
                dev.command(e)
                dev.tick()
            assert dev.status().cause & FaultCause.LINK_DOWN, dev.status()
            seen: dict[int, int] = {}
            retransmits = []
            for seq, powered, effort in fake.commands:
                if seq in seen:
                    retransmits.append((powered, effort))
                seen[seq] = seen.get(seq, 0) + 1
            assert retransmits, "the host retransmitted after the missed reply"
            assert all(not p and not any(effort) for p, effort in retransmits), retransmits
            assert any(p and effort[0] > 0 for _, p, effort in fake.commands), "force was on before"
            print(f"dead lockstep device: {len(retransmits)} retransmits, all zero force; {dev.fault_summary()}")
        finally:
            dev.close()


# ------------------------------------------------------------------------------ no blind tick (issue 19)
class _SendLog:
    """Wraps the backend's outgoing link: every COMMAND the host sends, with the servo tick it left in."""

    def __init__(self, dev: SafeDevice) -> None:
        self.dev = dev
        self.sent: list[tuple[float, int, bool, tuple]] = []  # (time, tick, powered, effort)
        link = dev.backend._link
        inner = link.sendto

        def sendto(data, addr):
            pkt, _ = proto.decode(data, dev.backend.key)
            if isinstance(pkt, proto.Command):
                self.sent.append((time.monotonic(), dev.counters["ticks"], pkt.powered, pkt.effort))
            return inner(data, addr)

        link.sendto = sendto


GOOD_K = 150
"""Good STATEs before the lie (the host is enabled and pushing by then)."""


def _good(k):
    return {"values": _values(), "t_device_us": k * 1000}


def _after_good(bad):
    """A device that is good for GOOD_K STATEs, then sends ``bad(k)`` once and falls silent."""
    def fn(k):
        if k < GOOD_K:
            return _good(k)
        if k == GOOD_K:
            return dict(_good(k), _bad=True, **bad(k))
        return {"_silent": True}
    return fn


def _refuse_no_session(fake):
    return proto.encode_refuse(0, time.monotonic_ns() // 1000, proto.RefuseCode.NO_SESSION, "no session", 0)


FAULT_WORTHY = {
    "epoch change": lambda k: {"epoch": 7},
    "NaN position": lambda k: {"values": _values(pos=[math.nan, 0, 0, 0, 0, 0])},
    "replay": lambda k: {"seq": 3},
    "foreign token": lambda k: {"session": 0x0BADF00D},
    "sequence jump": lambda k: {"seq": proto.SEQ_MAX},
    "REFUSE NO_SESSION": lambda k: {"_raw": _refuse_no_session},
}


@pytest.mark.parametrize("paced", [True, False], ids=["device-paced", "host-paced"])
@pytest.mark.parametrize("kind", list(FAULT_WORTHY))
def test_fault_worthy_datagram_ends_in_an_unpowered_command_at_once(kind, paced):
    """Free-running. Device-paced (``wait_for_new``, as ``haptic run --realtime`` and ``pulses``): the
    host used to block in read() for the 100 ms link timeout after such a datagram, the device keeping
    the last powered COMMAND. Host-paced (a tick every ~0.5 ms, as ``bilateral``): NaN, replay and seq
    jumps were dropped and the host kept sending powered COMMANDs on the last good STATE until the link
    timeout. Now the COMMAND after it is unpowered, sent in the same servo tick in which the datagram
    was received, and no powered COMMAND follows."""
    with FakeDevice(_after_good(FAULT_WORTHY[kind])) as fake:
        dev = SafeDevice(UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0),
                         SafetyLimits(ramp_in_s=0.0, command_ttl_s=0.05))
        dev.open()
        try:
            dev.backend.wait_for_new = paced
            log = _SendLog(dev)
            dev.enable()
            t_end = time.monotonic() + 5.0
            while dev.state is not DeviceState.FAULT and time.monotonic() < t_end:
                dev.command(np.array([2.0, 0, 0, 0, 0, 0]))
                dev.tick()
                if not paced:
                    time.sleep(0.0005)
            st = dev.status()
            assert st.state is DeviceState.FAULT, st
            assert fake.bad_sent_s is not None
            be = dev.backend
            first_off = next((t for t, _, p, _ in log.sent if t >= fake.bad_sent_s and not p), math.nan)
            n_powered = sum(1 for t, _, p, _ in log.sent if t >= fake.bad_sent_s and p)
            print(f"{kind}: first unpowered COMMAND {(first_off - fake.bad_sent_s) * 1e3:.2f} ms after the bad "
                  f"datagram was sent, {n_powered} powered COMMANDs after it")
            assert be._latched is not None, f"the {kind} was not fault-worthy: {dev.fault_summary()}"
            t_latch = be.latched_at_s
            tick_latch = next(tk for t, tk, _, _ in log.sent if t >= t_latch) if any(
                t >= t_latch for t, *_ in log.sent) else None
            after = [(t, tk, p, e) for t, tk, p, e in log.sent if t >= t_latch]
            assert after, "an unpowered COMMAND followed the fault-worthy datagram"
            t0, tk0, p0, e0 = after[0]
            assert not p0 and not any(e0), after[0]
            assert all(not p for _, _, p, _ in after), "no powered COMMAND after the fault-worthy datagram"
            # the unpowered COMMAND left in the servo tick that received the datagram (no blind wait)
            assert tk0 == tick_latch and be.counters.get("fault_commands", 0) >= 1
            assert any(p and e[0] > 0 for _, _, p, e in log.sent), "force was on before the lie"
            print(f"{kind}: first unpowered COMMAND {(t0 - fake.bad_sent_s) * 1e3:.2f} ms after the bad datagram "
                  f"was sent ({(t0 - t_latch) * 1e3:.3f} ms after its receipt); {dev.fault_summary()}")
        finally:
            dev.close()


def test_info_then_silence_gets_no_powered_command():
    """A device that grants a session (INFO) and never sends a STATE: even an enabled backend asked for
    force sends only unpowered COMMANDs (no powered COMMAND before the first valid STATE), and under
    the safety layer the run faults naming the silence."""
    with FakeDevice(lambda k: {}, die_after=0) as fake:
        be = UdpBackend("127.0.0.1", fake.port, connect_timeout_s=0.3)
        be.open()
        try:
            be.enable()
            for _ in range(5):
                be.write(np.array([2.0, 0, 0, 0, 0, 0]))
                time.sleep(0.002)
            time.sleep(0.05)
            assert len(fake.commands) >= 5
            assert not any(p for _, p, _ in fake.commands), [c for c in fake.commands if c[1]][:3]
        finally:
            be.close()
        dev = SafeDevice(UdpBackend("127.0.0.1", fake.port, connect_timeout_s=0.3), SafetyLimits(ramp_in_s=0.0))
        dev.open()
        try:
            dev.backend.wait_for_new = True
            dev.enable()
            t_end = time.monotonic() + 0.5
            while dev.state is not DeviceState.FAULT and time.monotonic() < t_end:
                dev.command(np.array([2.0, 0, 0, 0, 0, 0]))
                dev.tick()
            assert dev.status().cause & FaultCause.LINK_DOWN and "no STATE" in dev.fault_summary()
            print(f"INFO then silence: {len(fake.commands)} COMMANDs, none powered; {dev.fault_summary()}")
        finally:
            dev.close()


def test_datagrams_from_anyone_but_the_device_never_reach_the_host():
    """The host's socket is connected to the device: a flood from another socket is dropped by the
    kernel (it used to be read, decoded up to the address check and counted as ``foreign``)."""
    with FakeDevice(_good) as fake:
        be = UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0)
        be.open()
        try:
            port = be._sock.getsockname()[1]
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            fake_state = proto.encode_state(10**6, 0, t_device_us=0, t_echo_us=0, echo_hold_us=0, status=0,
                                            epoch=0, cmd_seq=0, values=(0.0,) * 24, session=be._session)
            for _ in range(2000):
                s.sendto(fake_state, ("127.0.0.1", port))
            s.close()
            time.sleep(0.05)
            be.read()
            assert be.counters["foreign"] == 0 and be._latched is None and be.counters["rx_states"] > 0
        finally:
            be.close()


def test_an_info_that_does_not_decode_is_named_not_no_answer():
    """INFO with lockstep = 2 used to be dropped as corrupt and reported as "no INFO answer"."""
    class BadInfo(FakeDevice):
        def _run(self):
            while not self._stop.is_set():
                try:
                    data, addr = self.sock.recvfrom(2048)
                except (socket.timeout, OSError):
                    continue
                pkt, _ = proto.decode(data)
                if isinstance(pkt, proto.Hello):
                    raw = bytearray(proto.encode_info(0, 0, lockstep=False, session=self.session,
                                                      hello_nonce=pkt.nonce, **self.info)[:-4])
                    raw[32] = 2  # lockstep = 2
                    self.sock.sendto(bytes(raw) + zlib.crc32(raw).to_bytes(4, "little"), addr)

    with BadInfo(lambda k: {}) as fake:
        be = UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0)
        t0 = time.monotonic()
        with pytest.raises(DeviceConnectionError, match="INFO is invalid .*lockstep value other than 0 / 1"):
            be.open()
        print(f"INFO lockstep=2: refused in {(time.monotonic() - t0) * 1e3:.0f} ms")


def test_a_forged_unauthenticated_refuse_is_not_believed_by_a_keyed_host():
    """Keyed host: only REFUSE AUTH / VERSION are read unauthenticated (during connect, to say why);
    a forged NO_SESSION must not end a session nor abort a connect."""
    from haptic.drivers import DeviceEmulator

    key = bytes(range(32))
    em = DeviceEmulator(port=0, lockstep=True, key=key).start()
    try:
        be = UdpBackend("127.0.0.1", em.port, key=key)
        be._handle(proto.encode_refuse(0, 0, proto.RefuseCode.NO_SESSION, "forged"), ("127.0.0.1", em.port))
        assert be._refusal is None
        be.open()
        be._handle(proto.encode_refuse(0, 0, proto.RefuseCode.NO_SESSION, "forged"), be._addr)
        assert be._latched is None and be.fault()[0] == FaultCause.NONE
        be.close()
    finally:
        em.stop()


@pytest.mark.parametrize("rate_hz, age_s, fresh", [(1000.0, 0.002, True), (1000.0, 0.015, False),
                                                    (100.0, 0.015, True), (100.0, 0.035, False)])
def test_the_state_age_bound_is_never_below_three_device_periods(rate_hz, age_s, fresh):
    """A 100 Hz device's newest STATE is up to 10 ms old by design: the 10 ms bound becomes 30 ms there
    (it would otherwise flap between powered and unpowered)."""
    with FakeDevice(_good, info={"rate_hz": rate_hz}, period_s=1.0 / rate_hz) as fake:
        be = UdpBackend("127.0.0.1", fake.port, connect_timeout_s=2.0)
        be.open()
        try:
            assert be._state is not None
            be._state_rx_s = time.monotonic() - age_s
            assert be._fresh() is fresh
        finally:
            be.close()


@pytest.mark.parametrize("kind", ["epoch change", "NaN position", "sequence jump"])
def test_haptic_run_realtime_against_a_lying_device_exits_1_naming_the_cause(kind, capsys):
    """The CLI end of the rule: `haptic run --realtime` (paced by the device's STATEs) against a fake
    device that turns fault-worthy after 3 s: exit 1 naming PROTOCOL (the NaN and the seq jump used to
    end, 100 ms later, in LINK_DOWN). No powered COMMAND after it: the tests above."""
    from haptic.cli import main

    n_good = 3000  # 3 s at 1 kHz: past the host's RESET wait (the fake never acknowledges it)

    def fn(k):
        if k < n_good:
            return _good(k)
        if k == n_good:
            return dict(_good(k), _bad=True, **FAULT_WORTHY[kind](k))
        return {"_silent": True}

    for _ in range(3):
        with FakeDevice(fn) as fake:
            rc = main(["run", "--realtime", "--device", f"udp://127.0.0.1:{fake.port}", "--duration-s", "20",
                       "--compensator", "none", "--quiet"])
        out = capsys.readouterr()
        text = out.out + out.err
        if fake.bad_sent_s is not None:
            break
        # The fake is a thread of this process: beside a CPU-bound neighbour it can be starved for
        # longer than the host's link timeout before it ever lies, and the host then rightly ends
        # on LINK_DOWN (a silent device). That run says nothing about lies: try again.
        assert rc == 1 and "LINK_DOWN" in text, text[-800:]
    assert fake.bad_sent_s is not None, "the fake device was starved before its lie in three tries"
    assert rc == 1 and ("PROTOCOL" in text), text[-800:]
    print(f"{kind}: exit {rc}; {[ln for ln in out.err.splitlines() if 'fault' in ln][-1:]}")
