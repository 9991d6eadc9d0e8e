"""``haptic slave``: the slave micromanipulator served over UDP (``docs/slave-protocol.md``).

The server is the slave side of a real link: a ``haptic.tele.link.SlaveStation`` (the slave on
its own MuJoCo scene ``scene_slave.xml``, its servo, force sensor and contact environment) behind
the tele protocol (``haptic.tele.protocol``). The master chooses the architecture, its parameters,
the scalings and the environment in its HELLO; the server checks them (bounded, strictly) and
grants a session (INFO, a random token) or refuses in words (REFUSE BAD_CONFIG naming the value).

Two modes:

* **lockstep** (``--lockstep``): one slave period per DOWN, answered at once with the up messages
  due (UP, ack = the DOWN's seq); a retransmitted DOWN is answered again without stepping. The
  slave's time stands still while the master is silent, so a run across UDP is the in-process
  ``InProcessLink`` bit for bit.
* **real time** (default): the station runs on its own clock at 2.5 kHz; each tick takes the DOWNs
  that arrived, steps, and sends an UP (a heartbeat when nothing is due).

Fault injection (``--delay-ms`` round trip split evenly, ``--loss``, ``--jitter-ms``,
``--duplicate``, ``--seed``) is ``haptic.tele.channel.Channel``, one per direction, at the slave, in
ticks of the slave's period: with the same parameters a lockstep run sees exactly the in-process
channel (``round_trip``).

TTL (the master's, from HELLO): a master silent beyond it makes the servo hold its last reference
(UP status HOLD); beyond twice the TTL the servo goes back to rest (its reference to home, through
its rate limiter; status REST) and the epoch is over (its DOWNs are dropped until a RESET); beyond
the session timeout (4 TTL, at least 1 s) the session ends and any master may say HELLO. In
lockstep nothing moves while the master is silent (its session timeout is 4 TTL, at least 5 s); an
expired session leaves the station at rest.

It binds 127.0.0.1 unless ``--host`` says otherwise; beyond loopback it needs ``--key-file`` (every
datagram then carries an HMAC-SHA256) and refuses to start without one.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import secrets
import select
import socket
import threading
import time

import numpy as np

from haptic.tele import protocol as tp

__all__ = ["SlaveServer", "DEFAULT_PORT", "check_hello"]

#: Default UDP port of ``haptic slave``.
DEFAULT_PORT: int = 7710
#: A real-time master may send this many DOWNs per second at most (ten per 2.5 kHz tick): a larger
#: seq jump is forged or broken, dropped (``seq_jumps``), never taken as the newest.
MAX_DOWN_RATE_HZ: float = 25_000.0
#: DOWN seqs remembered in real time (duplicates and replays within it are dropped).
WINDOW: int = 64
#: Alpha bounds a HELLO may ask for.
ALPHA_P_RANGE = (0.0, 1.0)
ALPHA_F_RANGE = (0.0, 1.0e7)


def _now_us() -> int:
    return time.monotonic_ns() // 1000


def check_hello(h: tp.Hello, dt_s: float) -> str:
    """"" when the HELLO's configuration is acceptable, else the reason naming the bad value."""
    from controllers.teleop import ARCHITECTURES, DOWN_LEN, UP_LEN

    if (h.down_len, h.up_len) != (DOWN_LEN, UP_LEN):
        return (f"message layout down_len {h.down_len} / up_len {h.up_len} is not this slave's "
                f"{DOWN_LEN} / {UP_LEN} (controllers.teleop of another version)")
    if not 0 <= h.environment < len(tp.ENVIRONMENTS):
        return f"environment code {h.environment} unknown; 0..{len(tp.ENVIRONMENTS) - 1} ({', '.join(tp.ENVIRONMENTS)})"
    if not tp.MIN_TTL_US <= h.ttl_us <= tp.MAX_TTL_US:
        return f"ttl_us {h.ttl_us} outside {tp.MIN_TTL_US}..{tp.MAX_TTL_US}"
    if abs(h.dt_s - dt_s) > 1e-12:
        return f"dt_s {h.dt_s!r} is not this slave's control period {dt_s!r} s"
    lo, hi = ALPHA_P_RANGE
    for name in ("alpha_p", "alpha_p_rot"):
        v = getattr(h, name)
        if not lo < v <= hi:
            return f"{name} {v!r} outside ({lo:g}, {hi:g}]"
    lo, hi = ALPHA_F_RANGE
    for name in ("alpha_f", "alpha_f_rot"):
        v = getattr(h, name)
        if not lo < v <= hi:
            return f"{name} {v!r} outside ({lo:g}, {hi:g}]"
    if h.architecture not in ARCHITECTURES:
        return f"architecture {h.architecture[:32]!r} unknown; this slave has {', '.join(ARCHITECTURES)}"
    try:
        params = tp.parse_arch_params(h.arch_params)
    except ValueError as exc:
        return str(exc)
    try:
        ARCHITECTURES[h.architecture].SlavePort(dt_s, **params)
    except Exception as exc:  # noqa: BLE001 -- any refusal of the port is the master's bad value
        return f"arch_params {h.arch_params[:60]} refused by {h.architecture}: {exc}"
    return ""


def environment_for(code: int):
    """The slave's contact environment for HELLO's environment code (scene_slave.xml's values)."""
    from haptic.assets import load_model
    from haptic.bilateral import SlaveEnvironment

    e = SlaveEnvironment.from_model(load_model("scene_slave.xml"))
    name = tp.ENVIRONMENTS[code]
    if name == "free":
        return dataclasses.replace(e, enabled=False)
    if name == "wall":
        return dataclasses.replace(e, sample_surface_z_m=-math.inf)  # the sample out of reach
    if name == "sample":
        return dataclasses.replace(e, wall_pos_x_m=math.inf)  # the wall out of reach
    return e


class _Session:
    """One master's session (docs/slave-protocol.md, the state diagram)."""

    def __init__(self, token: int, addr, hello: tp.Hello, station, channels) -> None:
        self.token = token
        self.addr = addr
        self.nonce = hello.nonce
        self.hello = hello
        self.ttl_s = hello.ttl_us * 1e-6
        self.station = station
        self.down_ch, self.up_ch = channels
        self.epoch = 0
        self.dead = True  # no epoch until the first RESET
        self.rx_s = time.monotonic()
        self.epoch_s = self.rx_s
        self.reset_nonce = 0
        self.nonces: set[int] = set()
        self.last_down = -1
        self.newest_down = -1
        self.seen: collections.deque = collections.deque(maxlen=WINDOW)
        self.last_down_s = self.rx_s
        self.cache: list[bytes] = []
        self.reset_cache: list[bytes] = []
        self.tick = 0
        self.hold = False
        self.rest = False


class SlaveServer:
    """Serve a slave station over UDP (module docstring).

    Args:
        host: address to bind (default loopback only).
        port: UDP port (0: a free one; ``bind()`` returns it).
        lockstep: one period per DOWN instead of the station's own 2.5 kHz clock.
        key: shared key (>= 16 bytes): HMAC on every datagram; required beyond loopback.
        delay_ms, loss, jitter_ms, duplicate, seed: fault injection, ``haptic.tele.channel.round_trip``.
        dt_s: control period [s].
        session_timeout_s: silence after which the session ends (default: 4 TTL, at least 1 s; lockstep 5 s).
        refusals_per_s: most REFUSEs per second in all (one address: 2 per second).
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, lockstep: bool = False,
                 key: bytes | None = None, delay_ms: float = 0.0, loss: float = 0.0, jitter_ms: float = 0.0,
                 duplicate: float = 0.0, seed: int = 0, dt_s: float | None = None,
                 session_timeout_s: float | None = None, refusals_per_s: float = 20.0,
                 spin_s: float = 2.0e-4) -> None:
        from haptic.params import CONTROL_PERIOD_S
        from haptic.tele.channel import round_trip

        self.host = host
        self.port = int(port)
        self.lockstep = bool(lockstep)
        if key is not None and len(key) < 16:
            raise ValueError(f"key must be at least 16 bytes, got {len(key)}")
        self.key = key or None
        self.dt_s = CONTROL_PERIOD_S if dt_s is None else float(dt_s)
        self.rate_hz = 1.0 / self.dt_s
        if not (isinstance(seed, int) and 0 <= seed <= 0x7FFFFFFF):
            raise ValueError(f"seed must be an integer in 0..2147483647, got {seed!r}")
        for name, v, hi in (("delay_ms", delay_ms, 10_000.0), ("jitter_ms", jitter_ms, 1_000.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= hi):
                raise ValueError(f"{name} must be a finite number of ms in 0..{hi:g}, got {v!r}")
        self.channel_params = round_trip(delay_ms, loss, jitter_ms=jitter_ms, duplicate=duplicate, seed=seed)
        self.faults = {"delay_ms": float(delay_ms), "loss": float(loss), "jitter_ms": float(jitter_ms),
                       "duplicate": float(duplicate), "seed": int(seed)}
        if session_timeout_s is not None and not (math.isfinite(session_timeout_s) and session_timeout_s > 0):
            raise ValueError(f"session_timeout_s must be finite and > 0, got {session_timeout_s!r}")
        self.session_timeout_s = session_timeout_s
        self.refusals_per_s = refusals_per_s
        self.spin_s = spin_s
        self._sock: socket.socket | None = None
        self._s: _Session | None = None
        self._ended: collections.deque = collections.deque(maxlen=16)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop = None
        self._lock = threading.Lock()
        self._tx_seq = 0
        self._info_seq = 0
        self._refuse_seq = 0
        self._refuse_tokens = refusals_per_s
        self._refuse_t = time.monotonic()
        self._peer_refused: collections.OrderedDict = collections.OrderedDict()
        self._base_params = None
        self.on_event = None
        """Optional ``callable(str)``: a session granted, ended, expired; a master silent beyond its TTL."""
        self.counters = {
            "sessions": 0, "sessions_expired": 0, "refused_hellos": 0, "bad_configs": 0, "resets": 0,
            "steps": 0, "rx_downs": 0, "tx_ups": 0, "duplicated": 0, "out_of_order": 0, "seq_jumps": 0,
            "stale_epoch": 0, "corrupt": 0, "foreign": 0, "auth_failed": 0, "version_refused": 0,
            "replayed_controls": 0, "holds": 0, "rests": 0, "refusals_sent": 0, "refusals_suppressed": 0,
            "retransmits_answered": 0, "probes": 0,
        }

    # ----------------------------------------------------------------------------- setup
    def bind(self) -> int:
        """Bind the socket; returns the UDP port.

        Raises:
            ValueError: ``host`` is beyond loopback and no ``key`` was given.
        """
        from haptic.drivers.emulator import is_loopback

        if not is_loopback(self.host) and self.key is None:
            raise ValueError(f"refusing to serve the slave on {self.host!r} (beyond loopback) without a shared key: "
                             "pass --key-file so every datagram is authenticated")
        from haptic.bilateral import BilateralParams

        self._base_params = BilateralParams()  # the slave's own stroke, sensor and force limiter
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((self.host, self.port))
        sock.setblocking(False)
        self.port = sock.getsockname()[1]
        self._sock = sock
        return self.port

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def session(self) -> _Session | None:
        return self._s

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)

    # ----------------------------------------------------------------------------- sending
    def _send(self, data: bytes, addr) -> None:
        try:
            self._sock.sendto(data, addr)
        except OSError:
            pass

    def _refuse(self, addr, code: tp.RefuseCode, text: str, detail: int = 0, *, auth: bool = True) -> None:
        now = time.monotonic()
        self._refuse_tokens = min(self.refusals_per_s,
                                  self._refuse_tokens + (now - self._refuse_t) * self.refusals_per_s)
        self._refuse_t = now
        peers = self._peer_refused
        times = [t for t in peers.pop(addr, []) if now - t < 1.0]
        if self._refuse_tokens < 1.0 or len(times) >= 2:
            peers[addr] = times
            self.counters["refusals_suppressed"] += 1
            return
        times.append(now)
        peers[addr] = times
        while len(peers) > 1024:
            peers.popitem(last=False)
        self._refuse_tokens -= 1.0
        data = tp.encode_refuse(self._refuse_seq, _now_us(), code, text, detail, key=self.key if auth else None)
        self._refuse_seq += 1
        self.counters["refusals_sent"] += 1
        self._send(data, addr)

    def _status(self, s: _Session) -> int:
        return (tp.STATUS_HOLD if s.hold else 0) | (tp.STATUS_REST if s.rest else 0)

    def _send_ups(self, s: _Session, ack: int, ups: list) -> list[bytes]:
        """Send the up messages ``ups`` in parts of at most three; returns the datagrams (lockstep cache)."""
        per = tp.UP_PER_DATAGRAM
        if len(ups) > per * tp.MAX_PARTS:
            ups = ups[-per * tp.MAX_PARTS:]  # more due at once than one answer carries: the newest
        parts = max(1, -(-len(ups) // per))
        out = []
        for i in range(parts):
            data = tp.encode_up(self._tx_seq, _now_us(), epoch=s.epoch, ack=ack, slave_tick=s.tick & 0xFFFFFFFF,
                                part=i, parts=parts, status=self._status(s), ups=ups[i * per:(i + 1) * per],
                                session=s.token, key=self.key)
            self._tx_seq += 1
            out.append(data)
            self._send(data, s.addr)
        self.counters["tx_ups"] += len(out)
        return out

    # ----------------------------------------------------------------------------- receiving
    def _drain(self, timeout_s: float = 0.0, budget: int = 64) -> None:
        if timeout_s > 0.0:
            r, _, _ = select.select([self._sock], [], [], timeout_s)
            if not r:
                return
        for _ in range(budget):
            try:
                data, addr = self._sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionError:
                continue  # ICMP for an earlier UP (the master's port closed): read on
            except OSError:
                return
            self.handle(data, addr)

    def handle(self, data: bytes, addr) -> None:
        """One datagram from ``addr`` (the receive rules of docs/slave-protocol.md)."""
        c = self.counters
        pkt, why = tp.decode(data, self.key)
        if pkt is None:
            c["corrupt"] += 1
            if (len(data) >= tp.HEADER.size and data[0] == (tp.MAGIC & 0xFF) and data[1] == (tp.MAGIC >> 8)
                    and data[2] != tp.PROTOCOL_VERSION):
                c["version_refused"] += 1
                self._refuse(addr, tp.RefuseCode.VERSION, f"version {data[2]} unsupported; slave speaks "
                             f"{tp.PROTOCOL_VERSION}", tp.PROTOCOL_VERSION, auth=False)
            elif why in ("auth", "mac") and self.key is not None:
                c["auth_failed"] += 1
                self._refuse(addr, tp.RefuseCode.AUTH, "this slave requires an HMAC (shared key)", auth=False)
            return
        if isinstance(pkt, tp.Hello):
            self._on_hello(pkt, addr)
            return
        if not isinstance(pkt, (tp.Down, tp.Control)):
            c["corrupt"] += 1  # INFO / UP / REFUSE are never sent to a slave
            return
        s = self._s
        if s is None or pkt.session != s.token or addr != s.addr:
            c["foreign"] += 1
            # the live session's own address with a wrong token is a forgery (the master knows its token):
            # dropped silently, or a spoofed datagram would have the slave end its master's session
            if pkt.session not in self._ended and (s is None or addr != s.addr):
                self._refuse(addr, tp.RefuseCode.NO_SESSION, "no session with this token: send HELLO", pkt.seq)
            return
        if isinstance(pkt, tp.Control):
            self._on_control(s, pkt)
        else:
            self._on_down(s, pkt)

    def _session_timeout(self, s: _Session) -> float:
        if self.session_timeout_s is not None:
            return self.session_timeout_s
        # lockstep: nothing moves while the master is silent, so its session is kept longer (a master
        # that builds its scene between two RESETs on a loaded machine must not lose it)
        return max(5.0 if self.lockstep else 1.0, 4.0 * s.ttl_s)

    def _expired(self, s: _Session, now: float) -> bool:
        return now - s.rx_s > self._session_timeout(s)

    def _on_hello(self, h: tp.Hello, addr) -> None:
        c = self.counters
        s = self._s
        now = time.monotonic()
        if h.architecture == "":
            # a probe: what this slave is and injects (so the master can design its architecture for the
            # channel it will see); it opens no session and touches none
            c["probes"] += 1
            f = self.faults
            self._send(tp.encode_info(0, _now_us(), hello_nonce=h.nonce, lockstep=self.lockstep, rate_hz=self.rate_hz,
                                      ttl_us=0, session_timeout_us=0, delay_ms=f["delay_ms"], loss=f["loss"],
                                      jitter_ms=f["jitter_ms"], seed=f["seed"], name="haptic-slave", session=0,
                                      key=self.key), addr)
            return
        if s is not None and addr == s.addr and h.nonce == s.nonce:
            s.rx_s = now
            self._send_info(s)  # a repeated HELLO: the same session
            return
        if s is not None and not self._expired(s, now):
            c["refused_hellos"] += 1
            self._refuse(addr, tp.RefuseCode.BUSY, "busy: a live session holds the slave")
            return
        why = check_hello(h, self.dt_s)
        if why:
            c["bad_configs"] += 1
            # a bad configuration is always answered (rate-limited): the master must be told why
            self._refuse(addr, tp.RefuseCode.BAD_CONFIG, why)
            return
        if s is not None:
            c["sessions_expired"] += 1
            self._end_session("expired (taken over by a new HELLO)")
        from controllers.teleop import ARCHITECTURES  # noqa: F401 -- checked in check_hello
        from haptic.scaling import AxisScaling, BilateralScaling, LinearScale
        from haptic.tele.channel import Channel
        from haptic.tele.link import SlaveStation

        scaling = BilateralScaling(
            position=AxisScaling(translation=LinearScale(gain=h.alpha_p), rotation=LinearScale(gain=h.alpha_p_rot)),
            force=AxisScaling(translation=LinearScale(gain=h.alpha_f), rotation=LinearScale(gain=h.alpha_f_rot)))
        params = self._base_params.replace(scaling=scaling)
        try:
            station = SlaveStation(params, h.architecture, self.dt_s, environment=environment_for(h.environment),
                                   arch_params=tp.parse_arch_params(h.arch_params))
        except Exception as exc:  # noqa: BLE001 -- whatever the configuration broke is the master's to hear
            c["bad_configs"] += 1
            self._refuse(addr, tp.RefuseCode.BAD_CONFIG, f"the slave could not build its station: {exc}")
            return
        down, up = self.channel_params
        token = secrets.randbits(32) or 1
        self._s = _Session(token, addr, h, station, (Channel(down, self.dt_s), Channel(up, self.dt_s)))
        c["sessions"] += 1
        self._info_seq = 0
        self._tx_seq = 0
        self._send_info(self._s)
        self._event(f"session 0x{token:08x} for {addr[0]}:{addr[1]}: {h.architecture} {h.arch_params}, environment "
                    f"{tp.ENVIRONMENTS[h.environment]}, alpha_p {h.alpha_p:g}/{h.alpha_p_rot:g}, alpha_f "
                    f"{h.alpha_f:g}/{h.alpha_f_rot:g}, TTL {h.ttl_us / 1e3:g} ms")

    def _send_info(self, s: _Session) -> None:
        f = self.faults
        data = tp.encode_info(self._info_seq, _now_us(), hello_nonce=s.nonce, lockstep=self.lockstep,
                              rate_hz=self.rate_hz, ttl_us=int(round(s.ttl_s * 1e6)),
                              session_timeout_us=int(round(self._session_timeout(s) * 1e6)),
                              delay_ms=f["delay_ms"], loss=f["loss"], jitter_ms=f["jitter_ms"], seed=f["seed"],
                              name="haptic-slave", session=s.token, key=self.key)
        self._info_seq += 1
        self._send(data, s.addr)

    def _end_session(self, why: str = "ended") -> None:
        s = self._s
        if s is not None:
            self._ended.append(s.token)
            s.station.reset()  # at rest
            self._event(f"session 0x{s.token:08x} {why} after {s.tick} ticks of epoch {s.epoch}; the slave is at rest")
        self._s = None

    def _on_control(self, s: _Session, pkt: tp.Control) -> None:
        c = self.counters
        if pkt.op is tp.ControlOp.BYE:
            if pkt.epoch == s.epoch:
                self._end_session("ended by the master (BYE)")
            else:
                c["replayed_controls"] += 1
            return
        # RESET
        if pkt.epoch == s.epoch and pkt.nonce == s.reset_nonce and s.reset_cache and not s.dead:
            s.rx_s = time.monotonic()
            c["retransmits_answered"] += 1
            for d in s.reset_cache:  # the answer was lost: the same answer again
                self._send(d, s.addr)
            return
        if pkt.epoch != s.epoch + 1 or pkt.nonce == 0 or pkt.nonce in s.nonces:
            c["replayed_controls"] += 1
            return
        now = time.monotonic()
        if len(s.nonces) < 65536:
            s.nonces.add(pkt.nonce)
        s.reset_nonce = pkt.nonce
        s.epoch = pkt.epoch
        s.dead = s.hold = s.rest = False
        s.rx_s = s.epoch_s = s.last_down_s = now
        s.last_down = s.newest_down = -1
        s.seen.clear()
        s.tick = 0
        st = s.station
        st.reset()
        s.down_ch.reset()
        s.up_ch.reset()
        # exactly InProcessLink.reset: the first up message enters the channel at tick 0
        s.up_ch.send(0, st.sense(0))
        c["resets"] += 1
        s.cache = s.reset_cache = self._send_ups(s, tp.ACK_RESET, s.up_ch.receive(0))

    def _on_down(self, s: _Session, d: tp.Down) -> None:
        c = self.counters
        now = time.monotonic()
        if d.epoch != s.epoch or s.dead:
            c["stale_epoch"] += 1
            return
        if self.lockstep:
            if d.seq == s.last_down and s.cache:
                s.rx_s = now
                c["duplicated"] += 1
                c["retransmits_answered"] += 1
                for data in s.cache:
                    self._send(data, s.addr)
                return
            if d.seq != s.last_down + 1:
                c["out_of_order" if d.seq < s.last_down else "seq_jumps"] += 1
                return
            s.rx_s = now
            s.last_down = d.seq
            c["rx_downs"] += 1
            k = d.seq
            if d.has_msg:
                s.down_ch.send(k, np.asarray(d.values, dtype=np.float64))
            # exactly InProcessLink.step(k)
            st = s.station
            st.actuate(k, s.down_ch.receive(k))
            s.up_ch.send(k + 1, st.sense(k + 1))
            s.tick = k + 1
            c["steps"] += 1
            s.cache = self._send_ups(s, k, s.up_ch.receive(k + 1))
            return
        # real time: a window against duplicates and replays, a bound on the jump
        if d.seq in s.seen:
            c["duplicated"] += 1
            return
        if d.seq <= s.newest_down - WINDOW:
            c["out_of_order"] += 1
            return
        if s.newest_down >= 0 and d.seq > s.newest_down + MAX_DOWN_RATE_HZ * max(now - s.last_down_s, 0.0) + WINDOW:
            c["seq_jumps"] += 1
            return
        if s.newest_down < 0 and d.seq > MAX_DOWN_RATE_HZ * (now - s.epoch_s) + WINDOW:
            c["seq_jumps"] += 1
            return
        s.seen.append(d.seq)
        s.rx_s = now
        c["rx_downs"] += 1
        if d.seq > s.newest_down:
            s.newest_down = d.seq
            s.last_down_s = now
        if s.hold:
            s.hold = False  # the master is back within the hold
        if d.has_msg:
            s.down_ch.send(s.tick, np.asarray(d.values, dtype=np.float64))

    # ----------------------------------------------------------------------------- the slave's clock
    def _watch(self, now: float) -> None:
        """TTL rules: hold, rest, session expiry."""
        s = self._s
        if s is None:
            return
        silent = now - s.rx_s
        if self._expired(s, now):
            self.counters["sessions_expired"] += 1
            self._end_session(f"expired: the master was silent for {silent:.2f} s")
            return
        if s.dead or self.lockstep:
            return
        if silent > 2.0 * s.ttl_s and not s.rest:
            s.rest = True
            s.dead = True  # the epoch is over: the master must RESET
            self.counters["rests"] += 1
            s.station.port.reset()  # the servo's reference back to home, through its rate limiter
            self._event(f"master silent {silent * 1e3:.0f} ms (> 2 TTL): the servo goes back to rest; epoch {s.epoch} over")
        elif silent > s.ttl_s and not s.hold:
            s.hold = True
            self.counters["holds"] += 1
            self._event(f"master silent {silent * 1e3:.0f} ms (> TTL): the servo holds its last reference")

    def _rt_tick(self) -> None:
        with self._lock:
            self._drain(budget=32)
            now = time.monotonic()
            self._watch(now)
            s = self._s
            if s is None or s.epoch == 0:
                return
            if s.rest:
                # back to rest on the slave's own clock, no messages taken or sent but a heartbeat
                st = s.station
                st.actuate(s.tick, [])
                st.sense(s.tick + 1)
                s.tick += 1
                self._send_ups(s, tp.ACK_RESET if s.newest_down < 0 else s.newest_down, [])
                return
            j = s.tick
            st = s.station
            st.actuate(j, s.down_ch.receive(j))
            s.up_ch.send(j + 1, st.sense(j + 1))
            s.tick = j + 1
            self.counters["steps"] += 1
            self._send_ups(s, tp.ACK_RESET if s.newest_down < 0 else s.newest_down, s.up_ch.receive(j + 1))

    # ----------------------------------------------------------------------------- serve
    def serve(self, duration_s: float | None = None) -> None:
        """Serve until ``stop()``, ``duration_s`` or Ctrl-C."""
        if self._sock is None:
            self.bind()
        self._stop.clear()
        end = time.monotonic() + duration_s if duration_s is not None else math.inf
        try:
            if self.lockstep:
                while not self._stop.is_set() and time.monotonic() < end:
                    # wait outside the lock: a thread that inspects the session (a test, a status
                    # line) must not starve behind a loop that re-takes the lock at once
                    try:
                        select.select([self._sock], [], [], 0.02)
                    except (OSError, ValueError):
                        return  # the socket was closed under us (stop())
                    with self._lock:
                        self._drain(0.0)
                        self._watch(time.monotonic())
                return
            from haptic.pacing import RealtimeLoop

            self._loop = RealtimeLoop(self._rt_tick, self.rate_hz, batch_ticks=4, spin_s=self.spin_s)
            if self._stop.is_set():
                return
            self._loop.run(duration_s)
        except KeyboardInterrupt:
            return
        finally:
            with self._lock:
                self._end_session("ended: the slave stops")

    def start(self) -> "SlaveServer":
        """Bind and serve in a background thread (tests); ``stop()`` ends it."""
        if self._sock is None:
            self.bind()
        self._thread = threading.Thread(target=self.serve, name="haptic-slave", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        self._stop.set()
        if self._loop is not None:
            self._loop.stop()

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "SlaveServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stats(self) -> dict:
        out = dict(self.counters)
        s = self._s
        out["session_live"] = s is not None
        if s is not None:
            out["epoch"] = s.epoch
            out["tick"] = s.tick
            out["channel"] = {"down": s.down_ch.stats(), "up": s.up_ch.stats()}
        out["faults"] = dict(self.faults)
        return out
