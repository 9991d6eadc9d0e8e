"""The network device: a ``udp://host:port`` driver speaking ``haptic.drivers.protocol``.

The host sends COMMAND datagrams (one per servo tick, each with its time-to-live) and receives
STATE datagrams. The device applies its own watchdog (no fresh command within the TTL -> zero
effort), so a dead link ends in zero force at both ends: here the link monitor reports LINK_DOWN and
the safety layer latches FAULT(LINK_DOWN) with zero output.

Receive rules (every datagram goes through ``protocol.decode``, which never raises):

* malformed, bad CRC, wrong version or any non-finite value -> dropped, counted as ``corrupt``;
* from another address than the device -> dropped, counted as ``foreign``;
* STATE with ``seq`` equal to the newest -> ``duplicated``; older -> ``out_of_order`` (dropped, and
  no longer counted as ``lost``); a gap in ``seq`` -> ``lost += gap``;
* a STATE whose estimated one-way delay (RTT / 2) exceeds ``late_after_s`` is ``late`` (used but
  counted, and it makes the link DEGRADED).

Fault-worthy datagrams (from the device's address, during the session): a STATE with a valid CRC /
MAC but a non-finite position or velocity (or an infinite wrench; NaN there means "not measured"),
reserved flags or status bits; a STATE of another session token; an epoch change the host did not
ask for; a sequence jump no loss can explain (more than ``2 * rate * elapsed + 64`` STATEs); a replay
(a seq more than ``REPLAY_WINDOW`` behind the newest); a REFUSE NO_SESSION / AUTH / BAD_FIELD. Each
latches a fault and, on the free-running path, sends an unpowered zero COMMAND at once (in lockstep
the next servo tick's COMMAND carries powered=False: a COMMAND there also steps the device).

Late data never drives force: a COMMAND is powered only while the newest STATE is younger than
``max_state_age_s`` (host time, judged right after a poll) and no fault is latched; before the first
valid STATE every COMMAND is unpowered. A device whose STATEs lag -- the round trip of a COMMAND to the
STATE echoing it above ``max_lag_s`` (free-running) or ``lockstep_max_lag_s`` (lockstep) on
``late_fault_after`` answers in a row -- latches FAULT(LATE_STATE). Round trips measured on a poll
that came late because the host itself stalled are not counted.

Link state: DOWN when no valid STATE arrived for ``link_timeout_s``; DEGRADED when, over the last
window of ``window_s``, the loss exceeded ``degraded_loss`` or more than ``degraded_late`` of the
STATEs were late (a single scheduling hiccup does not degrade the link); else UP.

The host trusts nothing the device says (protocol version 2, docs/protocol.md):

* INFO outside ``protocol.INFO_BOUNDS`` (limits of 1e9 N, a rate of 1e9 Hz, ...) is rejected at
  connect with a ``DeviceConnectionError`` naming the value; a REFUSE (busy, wrong version, key
  required) is reported in words;
* a STATE of another session token is ``foreign``; an epoch change the host did not ask for with
  RESET, or a REFUSE during the session, latches FAULT(PROTOCOL) / FAULT(DISCONNECT) in ``fault()``
  and that STATE is not used;
* a lockstep retransmission after a missed reply carries zero force (unpowered);
* CLEAR / RESET carry a fresh random nonce and wait for the device's acknowledgement in STATE.
"""

from __future__ import annotations

import collections
import math
import secrets
import socket
import time

import numpy as np

from haptic.drivers import protocol as proto
from haptic.drivers.faults import FaultyLink, LinkFaults
from haptic.drivers.types import (
    DeviceBackend,
    DeviceConnectionError,
    DeviceError,
    DeviceSpec,
    FaultCause,
    LinkState,
    Pacing,
    Sample,
    invalid_sample,
)

from haptic.drivers.udp_receive import REPLAY_WINDOW, UdpReceiver, _now_us  # noqa: F401 (REPLAY_WINDOW: as before)

__all__ = ["UdpBackend", "parse_udp_url"]


def parse_udp_url(url: str) -> tuple[str, int]:
    """``"udp://127.0.0.1:7700"`` -> ``("127.0.0.1", 7700)``.

    Raises:
        ValueError: not a ``udp://host:port`` URL.
    """
    if not url.startswith("udp://"):
        raise ValueError(f"not a udp:// URL: {url!r}")
    rest = url[len("udp://"):].split("?", 1)[0].rstrip("/")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"expected udp://host:port with a port in 1..65535, got {url!r}")
    if not 0 < int(port) < 65536:
        raise ValueError(f"udp:// port {port} is outside 1..65535 in {url!r}")
    return host.strip("[]"), int(port)


def _is_loopback(address: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(address.split("%", 1)[0]).is_loopback
    except ValueError:
        return False


class UdpBackend(UdpReceiver, DeviceBackend):
    """Host side of the UDP device.

    Args:
        host: device address (e.g. ``"127.0.0.1"``).
        port: device UDP port.
        connect_timeout_s: how long ``open()`` waits for the INFO answer [s].
        ttl_s: time-to-live sent with every command [s]; must cover RTT + jitter.
        link_timeout_s: no valid STATE for this long -> link DOWN [s].
        late_after_s: one-way delay (RTT / 2) above which a STATE counts as late [s].
        degraded_loss: loss fraction over a window that makes the link DEGRADED.
        degraded_late: fraction of late STATEs over a window that makes the link DEGRADED.
        window_s: length of the loss / RTT window [s].
        read_timeout_s: how long a device-paced (lockstep) read waits before retransmitting [s].
        faults: fault injection on outgoing datagrams (None: none).
        key: shared key (>= 16 bytes) when the device requires authentication (HMAC on every datagram).
        lockstep_ttl_s: time-to-live sent to a lockstep device [s]: there the time between commands is
            the host's own pacing, not the link's latency, so it gets the longest TTL a device accepts.
        ack_timeout_s: how long CLEAR / RESET wait for the device's acknowledgement [s].
        info_bounds: what INFO may declare (``protocol.INFO_BOUNDS``).
        max_state_age_s: a COMMAND is powered only while the newest STATE arrived at most this long
            ago [s] (never less than 3 device periods); on the device-paced free-running path
            ``read()`` waits at most this long for the next STATE (then returns an invalid sample)
            instead of the link timeout.
        max_lag_s: round trip COMMAND -> echoing STATE above which a free-running device lags [s].
        lockstep_max_lag_s: the same bound for a lockstep device (the answer to each COMMAND) [s].
        late_fault_after: lagging answers in a row that latch FAULT(LATE_STATE).

    Raises:
        ValueError: a TTL outside (0, ``protocol.MAX_TTL_US``], a key shorter than 16 bytes, or a
            non-positive bound.
    """

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 2.0, ttl_s: float = 0.05,
                 link_timeout_s: float = 0.1, late_after_s: float = 0.005, degraded_loss: float = 0.02,
                 degraded_late: float = 0.05, window_s: float = 0.5, read_timeout_s: float = 0.02,
                 faults: LinkFaults | None = None, key: bytes | None = None,
                 lockstep_ttl_s: float = proto.MAX_TTL_US * 1e-6, ack_timeout_s: float = 0.5,
                 info_bounds: proto.InfoBounds = proto.INFO_BOUNDS, max_state_age_s: float = 0.010,
                 max_lag_s: float = 0.010, lockstep_max_lag_s: float = 0.025, late_fault_after: int = 10) -> None:
        self.host, self.port = host, int(port)
        for name, v in (("max_state_age_s", max_state_age_s), ("max_lag_s", max_lag_s),
                        ("lockstep_max_lag_s", lockstep_max_lag_s), ("link_timeout_s", link_timeout_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (isinstance(late_fault_after, int) and late_fault_after >= 1):
            raise ValueError(f"late_fault_after must be an int >= 1, got {late_fault_after!r}")
        self.max_state_age_s = max_state_age_s
        self._age_bound_s = max_state_age_s
        self.max_lag_s = max_lag_s
        self.lockstep_max_lag_s = lockstep_max_lag_s
        self.late_fault_after = late_fault_after
        self._late_run = 0
        self._lag_max_s = 0.0
        self._last_poll_s = -math.inf
        self._poll_fresh = True
        self._cmd_sent_s = -math.inf
        self.url = f"udp://{host}:{port}"
        self.connect_timeout_s = connect_timeout_s
        for name, v in (("ttl_s", ttl_s), ("lockstep_ttl_s", lockstep_ttl_s)):
            if not (math.isfinite(v) and 0 < v * 1e6 <= proto.MAX_TTL_US + 1e-6):
                raise ValueError(f"{name} must be in (0, {proto.MAX_TTL_US * 1e-6:g}] s, got {v!r}")
        if key is not None and len(key) < 16:
            raise ValueError(f"key must be at least 16 bytes, got {len(key)}")
        self.key = key or None
        self.lockstep_ttl_s = lockstep_ttl_s
        self.ack_timeout_s = ack_timeout_s
        self.info_bounds = info_bounds
        self.ttl_s = ttl_s
        self.link_timeout_s = link_timeout_s
        self.late_after_s = late_after_s
        self.degraded_loss = degraded_loss
        self.degraded_late = degraded_late
        self.window_s = window_s
        self.read_timeout_s = read_timeout_s
        self.faults = faults or LinkFaults()
        self.spec = DeviceSpec(name="udp-device", driver="udp", pacing=Pacing.HOST_PACED)
        self.lockstep = False
        self.wait_for_new = False
        """Device-paced use of a free-running device (e.g. the pulse experiment): ``read()`` returns
        every STATE in order, one per call, waiting when none is queued, so one call is one device
        period; commands still reach the device with the real link latency. Lockstep devices always
        wait for the answer to the last command."""
        self._queue: collections.deque = collections.deque(maxlen=4096)
        self.max_backlog = 32
        """With ``wait_for_new``: more queued STATEs than this -> skip to the newest (12.8 ms at 2.5 kHz).
        Up to it every STATE is returned in order (the free-running emulator sends its STATEs in
        bursts of 4), and the host catches up at its own tick cost (32 bilateral ticks of ~40 us:
        ~1.3 ms, with the commands of the backlog superseded); beyond it, after a long stall, a
        fresh command matters more than the samples in between. A skip shows in
        ``Sample.t_device_s``: a law must differentiate over the time that passed
        (``haptic.experiments.bilateral_device`` tells its force law, ``ForceLaw.elapsed``; its
        reference model moves on over the gap). The bound was 8 (3.2 ms): on this
        2-core machine a quiet host stalls 2-5 ms about twice a second (the OS, the collector), and
        against a free-running ``haptic device-emulator --operator spiral`` each such stall in the
        spiral's fast parts became a 9-19-period skip and a felt jolt of 0.08-0.28 N (against 0.055 N
        in process); at 32 the same runs skipped nothing and felt 0.052-0.071 N (docs/realism.md)."""
        self.supersede_s = 0.5 * max_state_age_s
        """With ``wait_for_new``: a COMMAND computed while a newer STATE is already queued is superseded
        (not sent: the next tick's command, from the newer sample, replaces it before the device can
        use it) as long as the last COMMAND sent is younger than this [s]; older, it is sent anyway,
        so the device's command never ages past this plus the host's own lateness."""
        self._unanswered = False
        # device time of the sample each COMMAND was computed from (by seq, a ring), and how old that
        # sample was when the device applied the command (STATE.cmd_seq): the loop's true latency
        self._cmd_src_us = np.full(4096, -1, dtype=np.int64)
        self._returned_t_us = -1
        self._cmd_ages: list[int] = []
        self._sock: socket.socket | None = None
        self._link: FaultyLink | None = None
        self._addr: tuple[str, int] | None = None
        self._powered = False
        self._tx_seq = 0
        self._ctl_seq = 0
        self._hello_seq = 0
        self._hello_nonce = 0
        self._session = 0
        self._refusal: proto.Refuse | None = None
        self._other_version: int | None = None
        self._latched: tuple[FaultCause, str] | None = None
        self._reset_pending = False
        self._last_cmd: bytes | None = None
        self._state: proto.State | None = None
        self._state_rx_s = -math.inf
        self._returned_seq = -1
        self._info: proto.Info | None = None
        self._rtt_s = math.nan
        self._rtts: list[float] = []
        self._win_t0 = 0.0
        self._win_recv = 0
        self._win_lost = 0
        self._win_late = 0
        self._degraded = False
        self._nan6 = np.full(6, np.nan)
        self.counters = {
            "tx_commands": 0, "rx_states": 0, "lost": 0, "late": 0, "duplicated": 0, "out_of_order": 0,
            "corrupt": 0, "foreign": 0, "retransmits": 0, "read_timeouts": 0, "link_down_events": 0,
            "degraded_windows": 0, "windows": 0, "refusals": 0, "epoch_faults": 0, "acks": 0,
            "unpowered_stale": 0, "fault_commands": 0,
        }

    # ----------------------------------------------------------------------------- lifecycle
    def open(self) -> None:
        """Say HELLO, wait for INFO and a first STATE.

        Raises:
            DeviceConnectionError: no answer, a refusal, INFO out of bounds, or a device beyond
                loopback without a shared key (refused before any datagram is sent: a device that
                pushes on a hand must not take unauthenticated commands over a network, the same rule
                as ``haptic device-emulator``).
        """
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise DeviceConnectionError(f"{self.url}: cannot resolve host ({exc})") from exc
        family, _, _, _, addr = infos[0]
        if self.key is None and not _is_loopback(addr[0]):
            raise DeviceConnectionError(
                f"{self.url}: refusing an unauthenticated session with a device beyond loopback ({addr[0]}); "
                "give the device's shared key with ?key_file=PATH (every datagram then carries an HMAC)")
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(("127.0.0.1", 0) if family == socket.AF_INET and self.host in ("127.0.0.1", "localhost")
                  else ("", 0))
        self._sock = sock
        self._addr = (addr[0], addr[1])
        try:
            # only the device's datagrams reach this socket: a flood from anywhere else is dropped by
            # the kernel, not read and counted here
            sock.connect(addr)
        except OSError:
            pass  # unconnected: the address check in _handle still drops them (as ``foreign``)
        self._link = FaultyLink(sock, self.faults)
        # a reopened backend starts a new session: nothing of the previous one carries over
        self._info = self._state = self._refusal = self._other_version = self._latched = None
        self._bad_info = None
        self._session = self._tx_seq = self._ctl_seq = 0
        self._returned_seq = -1
        self._unanswered = False
        self._late_run = 0
        self._state_rx_s = -math.inf
        self._queue.clear()
        self._hello_nonce = secrets.randbits(32) or 1
        deadline = time.monotonic() + self.connect_timeout_s
        next_hello = 0.0
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now >= next_hello:
                # HELLO is not fault-injected: opening is a handshake, loss is tested on the stream.
                # Every repeat carries the same nonce: the device re-sends the same session's INFO.
                try:
                    sock.sendto(proto.encode_hello(self._hello_seq, _now_us(), self._hello_nonce, key=self.key),
                                self._addr)
                except OSError:
                    pass
                self._hello_seq += 1
                next_hello = now + 0.1
            self._poll(0.02)
            if self._info is not None:
                break
            why = self._refusal_reason(final=False)
            if why:
                self._abort_open(why)
        if self._info is None:
            why = self._refusal_reason(final=True) or (
                f"no INFO answer within {self.connect_timeout_s:g} s "
                f"(is `haptic device-emulator --port {self.port}` running, speaking protocol version "
                f"{proto.PROTOCOL_VERSION}?)")
            self._abort_open(why)
        info = self._info
        bad = proto.check_info(info, self.info_bounds)
        if bad:
            self._session = info.session
            self._bye()
            self._abort_open(f"rejected at connect: {bad}")
        self._session = info.session
        self.lockstep = info.lockstep
        self.spec = DeviceSpec(
            name=info.name or "udp-device", driver="udp", workspace_lo=info.workspace_lo,
            workspace_hi=info.workspace_hi, effort_limit=info.effort_limit, max_force_n=info.max_force_n,
            max_torque_n_m=info.max_torque_n_m, nominal_rate_hz=info.rate_hz, max_rate_hz=info.rate_hz,
            pacing=Pacing.DEVICE_PACED if info.lockstep else Pacing.HOST_PACED,
            velocity_latency_s=0.0,
        )
        self._max_ttl_s = info.max_ttl_us * 1e-6
        # a slow device's newest STATE is up to one period old by design: never less than 3 periods
        self._age_bound_s = max(self.max_state_age_s, 3.0 / info.rate_hz)
        self._win_t0 = time.monotonic()
        # wait for a first STATE so the first read is valid
        end = time.monotonic() + self.connect_timeout_s
        if info.lockstep:
            self._send_command(np.zeros(6))
        while self._state is None and self._latched is None and time.monotonic() < end:
            self._poll(0.02)
        if self._state is not None:
            self._returned_seq = self._state.seq  # the next read waits for the answer to the next write

    def _refusal_reason(self, final: bool) -> str:
        """Why the device will not give us a session ("" if no reason yet). A BUSY refusal is
        retried until the connect timeout (the other session may end or expire); version and key
        mismatches, and an INFO that does not decode, are final at once."""
        bad = getattr(self, "_bad_info", None)
        if bad:
            return f"the device's INFO is invalid ({bad}); it was dropped as corrupt"
        if self._other_version is not None:
            return (f"the device speaks protocol version {self._other_version}; this host speaks "
                    f"{proto.PROTOCOL_VERSION}")
        r = self._refusal
        if r is None:
            return ""
        if r.code is proto.RefuseCode.BUSY and not final:
            return ""
        return f"device refused the session: {r.code.name}: {r.text}"

    def _abort_open(self, why: str):
        self._sock.close()
        self._sock = None
        raise DeviceConnectionError(f"{self.url}: {why}")

    def _bye(self) -> None:
        data = proto.encode_control(self._ctl_seq, _now_us(), proto.ControlOp.BYE, secrets.randbits(32) or 1,
                                    session=self._session, key=self.key)
        self._ctl_seq += 1
        for _ in range(3):  # the same datagram: the device drops the copies as duplicates
            try:
                self._sock.sendto(data, self._addr)
            except OSError:
                pass

    def close(self) -> None:
        if self._sock is None:
            return
        try:
            self._powered = False
            if self._session:
                self._send_command(np.zeros(6))
                self._bye()
        except OSError:
            pass
        finally:
            self._sock.close()
            self._sock = None

    def enable(self) -> None:
        self._powered = True
        self._poll(0.0)
        if len(self._queue) > self.max_backlog:  # start in step with the device, not far behind it
            # (a short backlog is read in order: the sample the host holds is the one before it)
            last = self._queue[-1]
            self._queue.clear()
            self._queue.append(last)

    def disable(self) -> None:
        self._powered = False
        if self._sock is not None and not self.lockstep:
            # real time: tell the device now; in lockstep the next write carries powered=False
            # (a COMMAND there also steps the device, which only the servo tick may do).
            self._send_command(np.zeros(6))

    def reset(self) -> None:
        """Ask a simulated device to go home (CONTROL RESET) and wait for its acknowledgement and the
        next epoch (an epoch change is accepted only here)."""
        if self._sock is None:
            raise DeviceError(f"{self.url}: not open")
        epoch = self._state.epoch if self._state is not None else 0
        self._powered = False
        self._reset_pending = True
        try:
            result = self._control(proto.ControlOp.RESET, wait_s=self.connect_timeout_s)
        finally:
            self._reset_pending = False
        if result is None or self._state is None or self._state.epoch == epoch:
            raise DeviceError(f"{self.url}: device did not confirm RESET within {self.connect_timeout_s:g} s")
        if result == int(proto.AckResult.UNSUPPORTED):
            raise DeviceError(f"{self.url}: device does not support RESET")
        new = self._state.epoch
        self._queue = collections.deque((q for q in self._queue if q[0].epoch == new), maxlen=4096)

    def _control(self, op: proto.ControlOp, *, wait_s: float = 0.0, copies: int = 3) -> int | None:
        """Send one CONTROL with a fresh nonce. With ``wait_s`` > 0 retransmit the same datagram every
        ``read_timeout_s`` until STATE acknowledges that nonce; returns the ``AckResult`` value, or
        None (not acknowledged in time, or not waited for)."""
        if self._sock is None or not self._session:
            return None
        nonce = secrets.randbits(32) or 1
        data = proto.encode_control(self._ctl_seq, _now_us(), op, nonce, session=self._session, key=self.key)
        self._ctl_seq += 1
        if wait_s <= 0.0:
            for _ in range(copies):  # the same datagram: a lossy link drops some, the device drops the rest
                try:
                    self._sock.sendto(data, self._addr)
                except OSError:
                    pass
            return None
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            try:
                self._sock.sendto(data, self._addr)
            except OSError:
                pass
            t_try = min(time.monotonic() + self.read_timeout_s, end)
            while time.monotonic() < t_try:
                self._poll(min(0.005, max(t_try - time.monotonic(), 0.0)))
                st = self._state
                if st is not None and st.ack_nonce == nonce:
                    self.counters["acks"] += 1
                    self._returned_seq = st.seq  # the acknowledgement is not the answer to a COMMAND
                    return st.ack_result
        return None

    def estop(self) -> None:
        """Latch the device-side e-stop (CONTROL ESTOP): the device outputs zero until an
        acknowledged CLEAR. Does not wait (it is called from the servo tick)."""
        self._powered = False
        self._control(proto.ControlOp.ESTOP)

    def clear(self) -> None:
        """Clear device-side latches (CONTROL CLEAR with a fresh nonce), waiting for the acknowledgement;
        ``fault()`` then shows whether the device's status is clear."""
        self._control(proto.ControlOp.CLEAR, wait_s=self.ack_timeout_s)

    # ----------------------------------------------------------------------------- I/O
    def _send_command(self, effort, *, powered: bool | None = None, seq: int | None = None) -> None:
        if seq is None:
            if self._tx_seq > proto.SEQ_MAX:
                self._latch(FaultCause.PROTOCOL, f"{self.url}: COMMAND sequence space exhausted; reopen the device")
                return
            seq = self._tx_seq
            self._tx_seq += 1
            self._cmd_sent_s = time.monotonic()  # a retransmission keeps the first send's time
            self._cmd_src_us[seq & 4095] = self._returned_t_us
        ttl = self.lockstep_ttl_s if self.lockstep else self.ttl_s
        ttl = min(ttl, getattr(self, "_max_ttl_s", ttl))
        data = proto.encode_command(seq, _now_us(), effort, ttl_us=max(1, int(ttl * 1e6)),
                                    powered=self._powered if powered is None else powered, session=self._session,
                                    key=self.key)
        self._last_cmd = data
        self.counters["tx_commands"] += 1
        self._link.sendto(data, self._addr)

    def _latch(self, cause: FaultCause, message: str) -> None:
        """Latch a protocol / session / lag fault: power off, and on the free-running path tell the
        device at once with an unpowered zero COMMAND (not one servo tick, or a blocked read, later)."""
        if self._latched is not None:
            return
        self._latched = (cause, message)
        self.latched_at_s = time.monotonic()
        """When the protocol / session fault was detected (``time.monotonic``)."""
        self._powered = False
        if not self.lockstep and self._link is not None and self._session and self._tx_seq <= proto.SEQ_MAX:
            self.counters["fault_commands"] += 1
            try:
                self._send_command(np.zeros(6), powered=False)
            except OSError:
                pass

    def _fresh(self) -> bool:
        """Whether the newest STATE may drive force: one has arrived, no fault is latched, and
        (free-running) it arrived at most ``max_state_age_s`` ago."""
        if self._state is None or self._latched is not None:
            return False
        if self.lockstep:
            return not self._unanswered
        return time.monotonic() - self._state_rx_s <= self._age_bound_s

    def write(self, effort: np.ndarray) -> None:
        if self._powered and not self._fresh():
            self.counters["unpowered_stale"] += 1
            self._send_command(np.zeros(6), powered=False)  # late data never drives force
            return
        if (self._powered and self._queue and self.wait_for_new and not self.lockstep
                and time.monotonic() - self._cmd_sent_s < self.supersede_s):
            # catching up (a burst, or after a host stall): a newer sample is already here and the
            # next tick's command, computed from it, is the one the device should get
            self.counters["superseded"] = self.counters.get("superseded", 0) + 1
            return
        self._send_command(effort if self._powered else np.zeros(6))

    def _wait_state(self, after_seq: int) -> bool:
        """Lockstep: wait for the STATE answering the newest COMMAND (newer than ``after_seq`` and
        naming that COMMAND's seq: a STATE acknowledging an ESTOP sent meanwhile is not the answer),
        retransmitting the command every ``read_timeout_s``; give up (link dead) after
        ``link_timeout_s`` without an answer."""
        give_up = time.monotonic() + self.link_timeout_s
        want = self._tx_seq - 1
        while True:
            end = min(time.monotonic() + self.read_timeout_s, give_up)
            while True:
                st = self._state
                if st is not None and st.seq > after_seq and (want < 0 or st.cmd_valid and st.cmd_seq == want):
                    if want >= 0 and self._poll_fresh:
                        self._judge_lag(self._state_rx_s - self._cmd_sent_s, self.lockstep_max_lag_s)
                        if self._latched is not None:
                            return False
                    return True
                if self._latched is not None:
                    return False  # refused / protocol fault: no answer is coming, fault() says why
                left = end - time.monotonic()
                if left <= 0.0:
                    break
                self._poll(left)
            self.counters["read_timeouts"] += 1
            if time.monotonic() >= give_up:
                return False
            if self._tx_seq > 0:
                self.counters["retransmits"] += 1
                # same seq: the device answers again without re-stepping if the original arrived; if it
                # did not, it steps with this one -- which carries zero force, never the powered original
                self._send_command(np.zeros(6), powered=False, seq=self._tx_seq - 1)

    def read(self) -> Sample:
        if self._sock is None:
            return invalid_sample(time.monotonic())
        rx_s = None
        if self._latched is not None:
            return invalid_sample(time.monotonic())  # fault() says why; nothing of this device is used
        if self.wait_for_new and not self.lockstep:
            self._poll(0.0)
            # wait for the next STATE at most max_state_age_s (a few device periods), never the link
            # timeout: the servo tick after a fault-worthy datagram or a silence must run at once
            end = time.monotonic() + min(self._age_bound_s, self.link_timeout_s)
            while not self._queue and self._latched is None and time.monotonic() < end:
                self._poll(min(0.005, max(end - time.monotonic(), 0.0)))
            q = self._queue
            if len(q) > self.max_backlog:
                # fallen behind the device (a host stall, or STATEs queued before the loop started):
                # skip to the newest instead of running late for ever
                self.counters["backlog_dropped"] = self.counters.get("backlog_dropped", 0) + len(q) - 1
                while len(q) > 1:
                    q.popleft()
            if q:
                st, rx_s = q.popleft()
            else:
                st = None
        else:
            if self.lockstep:
                # a lockstep device only speaks when spoken to: it is dead when it stops answering,
                # not when the host pauses between ticks
                self._unanswered = not self._wait_state(self._returned_seq)
                if self._unanswered:
                    return invalid_sample(time.monotonic())
            else:
                self._poll(0.0)
            st = self._state
            rx_s = self._state_rx_s
        now = time.monotonic()
        if st is None or (not self.lockstep and now - self._state_rx_s > self.link_timeout_s):
            return invalid_sample(now)
        self._returned_seq = st.seq
        self._returned_t_us = st.t_device_us
        v = np.asarray(st.values, dtype=np.float64)
        return Sample(st.seq, st.t_device_us * 1e-6, rx_s, True, v[0:6], v[6:12], v[12:18], v[18:24])

    # ----------------------------------------------------------------------------- health
    def _silent_s(self) -> float:
        """How long the device has been silent when it should have spoken [s]."""
        if self.lockstep:
            return math.inf if (self._unanswered or self._state is None) else 0.0
        self._poll(0.0)  # judge on what arrived, not on how long the host itself paused
        return time.monotonic() - self._state_rx_s

    def link_state(self) -> LinkState:
        if self._sock is None or self._state is None or self._silent_s() > self.link_timeout_s:
            return LinkState.DOWN
        return LinkState.DEGRADED if self._degraded else LinkState.UP

    def fault(self) -> tuple[FaultCause, str]:
        if self._sock is None:
            return FaultCause.DISCONNECT, f"{self.url}: closed"
        if self._latched is not None:
            return self._latched
        age = self._silent_s()
        if self._latched is not None:  # latched by what the poll just received
            return self._latched
        if age > self.link_timeout_s:
            if not getattr(self, "_down_latched", False):
                self.counters["link_down_events"] += 1
                self._down_latched = True
            what = (f"COMMAND unanswered for {self.link_timeout_s * 1e3:.0f} ms" if self.lockstep
                    else f"no valid STATE for {age * 1e3:.0f} ms" if self._state is not None
                    else "no STATE since the session began")
            return FaultCause.LINK_DOWN, f"{self.url}: {what}"
        self._down_latched = False
        st = self._state
        if st is not None and st.status:
            # the device's latches count whether or not we are powered: an e-stop latched in an
            # earlier session is still latched, and only an acknowledged CLEAR releases it
            cause = FaultCause(st.status)
            return cause, f"{self.url}: device reports {cause.name or cause!r} latched"
        return FaultCause.NONE, ""

    @property
    def rtt_s(self) -> float:
        """Newest round-trip time estimate [s] (NaN before the first echo)."""
        return self._rtt_s

    def stats(self) -> dict:
        c = dict(self.counters)
        rx = c["rx_states"]
        c["loss_fraction"] = c["lost"] / (rx + c["lost"]) if rx + c["lost"] else 0.0
        if self._rtts:
            r = np.asarray(self._rtts)
            c["rtt_p50_ms"] = float(np.percentile(r, 50) * 1e3)
            c["rtt_p99_ms"] = float(np.percentile(r, 99) * 1e3)
            c["rtt_max_ms"] = float(r.max() * 1e3)
        if self._cmd_ages:
            # how many device periods old the sample was that the command in force came from (1: the
            # ideal loop, the command of sample k acts over period k; a rig's latency adds to it)
            a = np.asarray(self._cmd_ages) * 1e-6 * self.spec.nominal_rate_hz
            c["cmd_age_p50_periods"] = float(np.percentile(a, 50))
            c["cmd_age_p99_periods"] = float(np.percentile(a, 99))
            c["cmd_age_max_periods"] = float(a.max())
        c["link"] = self.link_state().value
        if self._link is not None and self.faults.active:
            c["injected_dropped"] = self._link.dropped
            c["injected_delay_ms"] = self.faults.delay_s * 1e3
        c["url"] = self.url
        return c
