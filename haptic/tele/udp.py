"""The master's end of a UDP tele link: ``udp://HOST:PORT`` to ``haptic slave`` (docs/slave-protocol.md).

:class:`UdpLink` implements ``haptic.tele.link.Link`` (``reset / send / step / receive / close``)
over ``haptic.tele.protocol``:

* ``connect()`` (on the first ``reset``) says HELLO with the run's configuration (architecture,
  its parameters, scalings, environment, period, TTL) and waits for INFO (the session token and
  the slave's mode) or a REFUSE, which becomes a :class:`SlaveLinkError` naming the bad value. A
  URL beyond loopback without ``?key_file=`` is refused before any datagram is sent.
* ``reset()`` sends CONTROL RESET (a new epoch) and waits for its answer: the station and its
  channels at rest, and the up messages due at tick 0.
* lockstep slave: ``step(k)`` sends DOWN ``k`` (the message of ``send(k)``) and waits for the
  answer (UP ack ``k``: every part), retransmitting the DOWN; ``receive(k + 1)`` returns its up
  messages. This is ``InProcessLink`` with the channels at the slave.
* real-time slave: ``send(k)`` sends DOWN ``k`` at once, ``receive(k)`` takes every UP that has
  arrived, ``step(k)`` paces the master to the wall clock (``t0 + (k + 1) dt``).

Receive rules: only the slave's address (a connected socket), a valid CRC / MAC, the session's
token, the current epoch; lockstep answers by their ack, real-time UPs through a window of 64
seqs (duplicates and replays dropped) and a bound on the jump; every up message finite, its tick
no later than the slave can have reached, its scaled force within the master's force limiter
(``BilateralParams.force_limits``). A datagram that breaks a rule is dropped whole and counted.

TTL: a slave silent beyond ``ttl_ms`` (lockstep: an unanswered DOWN; real time: no valid UP)
puts the link DOWN (:attr:`down`, :attr:`down_reason`): it sends nothing more, and
:class:`LinkGuard`, around the master, turns the motors off on the next tick (a device: its
e-stop) and reports the fault, so the run ends in zero force and names the slave link.

URL options: ``key_file=PATH`` (shared key; required beyond loopback), ``ttl_ms`` (default 250,
1..2000), ``connect_timeout_ms`` (default 3000).
"""

from __future__ import annotations

import collections
import json
import math
import secrets
import select
import socket
import time
from urllib.parse import parse_qs, urlsplit

import numpy as np

from haptic.tele import protocol as tp
from haptic.tele.link import LinkDown

__all__ = ["UdpLink", "LinkGuard", "SlaveLinkError", "parse_slave_url", "udp_slave", "LinkDown", "DEFAULT_TTL_MS"]

DEFAULT_TTL_MS: float = 250.0
"""Default TTL of the link [ms]: generous for a shared machine; a rig on a quiet network can use 10-50."""
URL_OPTIONS = ("key_file", "ttl_ms", "connect_timeout_ms")
WINDOW = 64
RESYNC_S: float = 2.0e-3
"""A real-time master more than this behind its schedule [s] restarts the schedule from now."""
SPIN_S: float = 2.0e-4
"""A real-time master sleeps each wait but its last ``SPIN_S`` [s], which it spins (sleep overshoots ~60 us)."""
TTL_MARGIN_S: float = 2.0e-3
"""The link goes down this long (or 2 % of the TTL, if more) before one TTL of silence: the tick that
turns the motors off (~0.2 ms) and a late wake-up of this process (a select() on a loaded machine
returned 2.6 ms late at load 6) then still end within the TTL."""


class SlaveLinkError(ValueError):
    """The slave link cannot be set up (bad URL or option, refused handshake, no answer): a user
    error, one line, exit status 2."""


def _is_loopback(address: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(address.split("%", 1)[0]).is_loopback
    except ValueError:
        return False


def _now_us() -> int:
    return time.monotonic_ns() // 1000


def parse_slave_url(url: str) -> tuple[str, int, dict]:
    """``udp://HOST:PORT[?key_file=PATH&ttl_ms=N&connect_timeout_ms=N]`` -> (host, port, options).

    Raises:
        SlaveLinkError: not such a URL, a port outside 1..65535, an unknown or bad option.
    """
    if not isinstance(url, str) or not url.startswith("udp://"):
        raise SlaveLinkError(f"--slave {url!r}: not a udp://HOST:PORT URL")
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        raise SlaveLinkError(f"--slave {url!r}: the port must be a number in 1..65535") from None
    host = parts.hostname
    if not host or port is None or not 0 < port < 65536 or parts.path not in ("", "/"):
        raise SlaveLinkError(f"--slave {url!r}: expected udp://HOST:PORT with a port in 1..65535")
    q = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
    bad = sorted(set(q) - set(URL_OPTIONS))
    if bad:
        raise SlaveLinkError(f"--slave {url!r}: unknown option {bad[0]!r}; options: {', '.join(URL_OPTIONS)}")
    opts: dict = {"ttl_ms": DEFAULT_TTL_MS, "connect_timeout_ms": 3000.0, "key_file": q.get("key_file")}
    for name, lo, hi in (("ttl_ms", tp.MIN_TTL_US * 1e-3, tp.MAX_TTL_US * 1e-3), ("connect_timeout_ms", 10.0, 60_000.0)):
        if name in q:
            try:
                v = float(q[name])
            except ValueError:
                raise SlaveLinkError(f"--slave {url!r}: option {name}={q[name]!r} is not a number") from None
            if not (math.isfinite(v) and lo <= v <= hi):
                raise SlaveLinkError(f"--slave {url!r}: option {name}={q[name]!r} outside {lo:g}..{hi:g}")
            opts[name] = v
    if opts["key_file"] is not None and not opts["key_file"]:
        raise SlaveLinkError(f"--slave {url!r}: key_file= names no file")
    return host, port, opts


class UdpLink:
    """A ``Link`` to ``haptic slave`` (module docstring).

    Args:
        url: ``udp://HOST:PORT`` with options.
        architecture: the architecture's name (``controllers.teleop.ARCHITECTURES``).
        environment: ``haptic.tele.protocol.ENVIRONMENTS`` name.
        scaling: the run's ``haptic.scaling.BilateralScaling`` (linear: its gains are sent).
        dt_s: control period [s].
        arch_params: the ports' keyword arguments (JSON-able), or ``f(round_trip_s) -> dict``: then the
            link first asks the slave for its declared channel (a probe HELLO, no session) and sends
            ``f`` of its round-trip delay (an architecture designed for the delay it will see).
        force_limits: ``haptic.scaling.SafetyLimits`` of the scaled force: an up message beyond them is
            dropped (None: no bound beyond finiteness).
        key: shared key (overrides ``key_file=``).

    Raises:
        SlaveLinkError: a bad URL, option, key file, architecture name or scaling (before any datagram).
    """

    def __init__(self, url: str, *, architecture: str, environment: str, scaling, dt_s: float,
                 arch_params: dict | None = None, force_limits=None, key: bytes | None = None) -> None:
        from controllers.teleop import ARCHITECTURES

        self.url = url
        self.host, self.port, opts = parse_slave_url(url)
        self.name = f"udp://{self.host}:{self.port}"
        self.ttl_s = opts["ttl_ms"] * 1e-3
        self.connect_timeout_s = opts["connect_timeout_ms"] * 1e-3
        if key is None and opts["key_file"]:
            try:
                key = tp.load_key(opts["key_file"])
            except (OSError, ValueError) as exc:
                raise SlaveLinkError(f"--slave {url!r}: key_file: {exc}") from None
        if key is not None and len(key) < 16:
            raise SlaveLinkError(f"--slave {url!r}: a shared key needs at least 16 bytes, got {len(key)}")
        self.key = key or None
        if architecture not in ARCHITECTURES:
            raise SlaveLinkError(f"unknown architecture {architecture!r}; choose one of {', '.join(ARCHITECTURES)}")
        if environment not in tp.ENVIRONMENTS:
            raise SlaveLinkError(f"unknown slave environment {environment!r}; choose one of {', '.join(tp.ENVIRONMENTS)}")
        if not (scaling.position.is_linear and scaling.force.is_linear):
            raise SlaveLinkError("a slave across a link takes linear scalings only (alpha_p, alpha_f); this run's are "
                                 "not linear")
        self.architecture = architecture
        self.environment = environment
        self._arch_fn = arch_params if callable(arch_params) else None
        self._set_arch_params({} if self._arch_fn is not None else arch_params)
        pg, fg = scaling.position.gains_at_zero, scaling.force.gains_at_zero
        self._alphas = (float(pg[0]), float(pg[3]), float(fg[0]), float(fg[3]))
        self.dt_s = float(dt_s)
        if force_limits is not None:
            self._f_max = np.array([force_limits.max_translation] * 3 + [force_limits.max_rotation] * 3) * (1 + 1e-9)
        else:
            self._f_max = None
        self._sock: socket.socket | None = None
        self.info: tp.Info | None = None
        self.session = 0
        self.epoch = 0
        self.down = False
        self.down_reason = ""
        self.last_rx_s = -math.inf
        self._ctl_seq = 0
        self._hello_seq = 0
        self._pending_down = None
        self._ups: list = []
        self._newest_up = -1
        self._seen: collections.deque = collections.deque(maxlen=WINDOW)
        self._answer_min_seq = 0
        self._t0 = 0.0
        self._epoch_s = 0.0
        self.counters = {"tx_downs": 0, "rx_ups": 0, "retransmits": 0, "corrupt": 0, "foreign": 0, "stale": 0,
                         "duplicated": 0, "out_of_order": 0, "seq_jumps": 0, "bad_values": 0, "refusals": 0,
                         "late_ticks": 0, "resyncs": 0, "resets": 0}

    def _set_arch_params(self, arch_params) -> None:
        self.arch_params = dict(arch_params or {})
        try:
            self._arch_json = json.dumps(self.arch_params, sort_keys=True, allow_nan=False)
            tp.parse_arch_params(self._arch_json)  # the bounds the slave applies, checked here first
        except (TypeError, ValueError) as exc:
            raise SlaveLinkError(f"arch_params {self.arch_params!r} cannot go in the handshake: {exc}") from None
        if len(self._arch_json.encode()) > tp.ARCH_PARAMS_MAX:
            raise SlaveLinkError(f"arch_params is {len(self._arch_json)} bytes of JSON; at most {tp.ARCH_PARAMS_MAX}")

    # ----------------------------------------------------------------------------- session
    @property
    def lockstep(self) -> bool:
        return bool(self.info and self.info.lockstep)

    def connect(self) -> None:
        """HELLO until INFO (or REFUSE / timeout).

        Raises:
            SlaveLinkError: beyond loopback without a key (nothing sent), a refusal, no answer.
        """
        try:
            infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        except OSError as exc:
            raise SlaveLinkError(f"slave link {self.name}: cannot resolve host ({exc})") from None
        family, _, _, _, addr = infos[0]
        if self.key is None and not _is_loopback(addr[0]):
            raise SlaveLinkError(
                f"slave link {self.name}: refusing an unauthenticated link to a slave beyond loopback ({addr[0]}); "
                "give the slave's shared key with ?key_file=PATH (every datagram then carries an HMAC)")
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.setblocking(False)
        sock.connect(addr)  # only the slave's datagrams reach this socket
        self._sock = sock
        if self._arch_fn is not None:
            # arch_params designed for the slave's declared channel: ask it first (a probe opens no session)
            probe = self._handshake("", "{}", probe=True)
            self._set_arch_params(self._arch_fn(probe.delay_ms * 1e-3))
        self.info = self._handshake(self.architecture, self._arch_json)
        self.session = self.info.session
        if abs(self.info.rate_hz * self.dt_s - 1.0) > 1e-9:
            self._close_socket()
            raise SlaveLinkError(f"slave link {self.name}: the slave runs at {self.info.rate_hz:g} Hz, this master at "
                                 f"{1 / self.dt_s:g} Hz")
        self.last_rx_s = time.monotonic()

    def _handshake(self, architecture: str, arch_json: str, *, probe: bool = False) -> tp.Info:
        """HELLO (repeated every 0.1 s) until the INFO that answers it; a REFUSE or no answer is a
        ``SlaveLinkError``. A probe (no architecture) gets an INFO of session 0 and opens nothing."""
        nonce = secrets.randbits(32) or 1
        a = self._alphas
        hello = tp.encode_hello(0, _now_us(), nonce=nonce, environment=tp.ENVIRONMENTS.index(self.environment),
                                ttl_us=int(round(self.ttl_s * 1e6)), dt_s=self.dt_s, alpha_p=a[0], alpha_p_rot=a[1],
                                alpha_f=a[2], alpha_f_rot=a[3], architecture=architecture, arch_params=arch_json,
                                key=self.key)
        end = time.monotonic() + self.connect_timeout_s
        next_hello = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hello:
                try:
                    self._sock.send(hello)
                except OSError:
                    pass
                next_hello = now + 0.1
            for pkt in self._read(0.02, raw=True):
                if isinstance(pkt, tp.Info) and pkt.hello_nonce == nonce and (probe or pkt.session):
                    return pkt
                if isinstance(pkt, tp.Refuse):
                    self._close_socket()
                    raise SlaveLinkError(f"slave link {self.name} refused the session ({pkt.code.name}): {pkt.text}")
        self._close_socket()
        raise SlaveLinkError(f"slave link {self.name}: no INFO answer within {self.connect_timeout_s:g} s (is "
                             f"`haptic slave --port {self.port}` running"
                             + (", with the same --key-file" if self.key else "") + "?)")

    def _close_socket(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _go_down(self, why: str) -> None:
        if not self.down:
            self.down = True
            self.down_s = time.monotonic()
            silent = self.down_s - self.last_rx_s
            self.down_reason = f"slave link {self.name} down: {why}, silent {silent * 1e3:.1f} ms (TTL {self.ttl_s * 1e3:g} ms)"

    @property
    def _deadline_s(self) -> float:
        """When the slave's silence makes the link down: ``TTL_MARGIN_S`` before one TTL after its last
        message, so the motors are off (on the next tick's actuation) within one TTL of it."""
        return self.last_rx_s + self.ttl_s - self._margin_s

    @property
    def _margin_s(self) -> float:
        return max(TTL_MARGIN_S, 0.02 * self.ttl_s)

    # ----------------------------------------------------------------------------- receive
    def _read(self, timeout_s: float, *, raw: bool = False) -> list:
        """Datagrams that arrive within ``timeout_s``: decoded messages (``raw``) or accepted UPs."""
        sock = self._sock
        out = []
        if sock is None:
            return out
        if timeout_s > 0:
            r, _, _ = select.select([sock], [], [], timeout_s)
            if not r:
                return out
        for _ in range(256):
            try:
                data = sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionError:
                continue  # ICMP port unreachable for an earlier datagram (a dead slave: the TTL decides)
            except OSError:
                break
            pkt, why = tp.decode(data, self.key)
            if pkt is None:
                self.counters["corrupt"] += 1
                continue
            if raw:
                out.append(pkt)
                continue
            if isinstance(pkt, tp.Refuse):
                # only the slave's address reaches this socket, and with a key only an authenticated
                # REFUSE decodes: a NO_SESSION means the session is gone (zero force either way)
                self.counters["refusals"] += 1
                if pkt.code is tp.RefuseCode.NO_SESSION and self.session:
                    self._go_down(f"the slave ended the session ({pkt.text})")
                continue
            if not isinstance(pkt, tp.Up):
                self.counters["corrupt"] += 1
                continue
            if pkt.session != self.session:
                self.counters["foreign"] += 1
                continue
            if pkt.epoch != self.epoch:
                self.counters["stale"] += 1
                continue
            out.append(pkt)
        return out

    def _valid_ups(self, pkt: tp.Up, max_tick: float) -> list | None:
        """The datagram's up messages as arrays, or None (dropped whole) when one breaks a rule."""
        from controllers.teleop import block

        ups = []
        for u in pkt.ups:
            a = np.array(u, dtype=np.float64)
            t = a[0]
            if not (t >= 0 and t == int(t) and t <= max_tick):
                return None
            if self._f_max is not None and np.any(np.abs(block(a, "f_rm")) > self._f_max):
                return None
            ups.append(a)
        return ups

    def _await(self, ack: int, max_tick: float, resend, what: str, since: float = 0.0) -> list | None:
        """Lockstep: every part of the answer ``ack``; resend every ``retx`` s; None once the slave was
        silent for the TTL since its last message (or since ``since``, a RESET's send, if later)."""
        sent = time.monotonic()
        retx = min(0.02, self.ttl_s / 4.0)
        next_tx = sent + retx
        parts: dict[int, list] = {}
        n_parts = None
        while True:
            now = time.monotonic()
            left = max(self._deadline_s, since + self.ttl_s - self._margin_s) - now if since else self._deadline_s - now
            if left <= 0:
                self._go_down(f"no answer to {what} within the TTL")
                return None
            for pkt in self._read(min(left, max(next_tx - now, 0.0), retx)):
                if pkt.ack != ack or pkt.seq < self._answer_min_seq:
                    self.counters["stale"] += 1
                    continue
                if pkt.part in parts:
                    self.counters["duplicated"] += 1
                    continue
                if n_parts is not None and pkt.parts != n_parts:
                    self.counters["bad_values"] += 1
                    continue
                ups = self._valid_ups(pkt, max_tick)
                if ups is None:
                    self.counters["bad_values"] += 1
                    continue
                n_parts = pkt.parts
                parts[pkt.part] = (pkt.seq, ups)
                self.last_rx_s = time.monotonic()
                self.counters["rx_ups"] += 1
            if n_parts is not None and len(parts) == n_parts:
                self._answer_min_seq = max(s for s, _ in parts.values()) + 1
                return [u for i in range(n_parts) for u in parts[i][1]]
            if time.monotonic() >= next_tx:
                self.counters["retransmits"] += 1
                resend()
                next_tx = time.monotonic() + retx

    # ----------------------------------------------------------------------------- Link
    def reset(self) -> None:
        """A new epoch: the station and its channels at rest, the up messages due at tick 0 taken.

        Raises:
            SlaveLinkError: the first connect failed.
            LinkDown: the slave did not answer the RESET within the TTL (or its connect timeout, the first time).
        """
        if self.down:
            raise LinkDown(self.down_reason)
        if self._sock is None:
            self.connect()
        self.epoch += 1
        self.counters["resets"] += 1
        self._ctl_seq += 1
        nonce = secrets.randbits(32) or 1
        msg = tp.encode_control(self._ctl_seq, _now_us(), tp.ControlOp.RESET, nonce=nonce, epoch=self.epoch,
                                session=self.session, key=self.key)
        self._newest_up = -1
        self._seen.clear()
        self._answer_min_seq = 0
        self._pending_down = None

        def resend():
            try:
                self._sock.send(msg)
            except OSError:
                pass

        resend()
        saved_ttl = self.ttl_s
        self.ttl_s = max(self.ttl_s, self.connect_timeout_s)  # the slave builds its station on RESET
        try:
            if self.lockstep:
                ups = self._await(tp.ACK_RESET, 0, resend, "the RESET", since=time.monotonic())
            else:
                ups = self._await_first_up(resend)
        finally:
            self.ttl_s = saved_ttl
        if ups is None:
            raise LinkDown(self.down_reason)
        self._ups = ups
        self._t0 = self._epoch_s = time.monotonic()

    def _await_first_up(self, resend) -> list | None:
        """Real time: the first UP of the new epoch (the RESET's answer or the stream after it)."""
        sent = time.monotonic()
        next_tx = sent + 0.02
        while True:
            now = time.monotonic()
            if now - sent > self.ttl_s:
                self._go_down("no answer to the RESET within the TTL")
                return None
            for pkt in self._read(0.005):
                ups = self._valid_ups(pkt, 64)
                if ups is None:
                    self.counters["bad_values"] += 1
                    continue
                self._seen.append(pkt.seq)
                self._newest_up = pkt.seq
                self.last_rx_s = time.monotonic()
                self.counters["rx_ups"] += 1
                return ups
            if now >= next_tx:
                resend()
                next_tx = now + 0.02

    def send(self, k: int, down: np.ndarray) -> None:
        if self.down or self._sock is None:
            return
        self._pending_down = (k, down)
        if not self.lockstep:
            self._tx_down(k, down)

    def _tx_down(self, k: int, values) -> bytes:
        data = tp.encode_down(k, _now_us(), epoch=self.epoch, values=values, session=self.session, key=self.key)
        try:
            self._sock.send(data)
        except OSError:
            pass
        self.counters["tx_downs"] += 1
        return data

    def step(self, k: int) -> None:
        if self.down or self._sock is None:
            return
        if self.lockstep:
            pd = self._pending_down
            values = pd[1] if pd is not None and pd[0] == k else None
            self._pending_down = None
            data = self._tx_down(k, values)

            def resend():
                try:
                    self._sock.send(data)
                except OSError:
                    pass

            # silence counts from the slave's last message, the master's own time included: a master
            # that stalled for a TTL has no business pushing on a hand with what it last heard
            ups = self._await(k, k + 1, resend, f"DOWN {k}")
            self._ups = ups if ups is not None else []
            return
        # real time: the master's clock
        target = self._t0 + (k + 1) * self.dt_s
        wait = target - time.monotonic()
        if wait > 0.0:
            if wait > SPIN_S:
                time.sleep(wait - SPIN_S)  # a shared machine: sleep most of the wait, spin only its end
            while time.monotonic() < target:
                pass
        elif wait < -self.dt_s:
            self.counters["late_ticks"] += 1
            if wait < -RESYNC_S:
                # fallen behind (the host did not run us): start the schedule again from now instead of
                # running ticks back to back, which would add the lag to the link's delay for ever
                self._t0 -= wait
                self.counters["resyncs"] += 1

    def receive(self, k: int) -> list:
        if self.down or self._sock is None:
            return []
        if self.lockstep:
            ups, self._ups = self._ups, []
            return ups
        out, self._ups = self._ups, []
        now = time.monotonic()
        max_tick = (now - self._epoch_s) * self.info.rate_hz * 1.5 + WINDOW
        for pkt in self._read(0.0):
            if pkt.seq in self._seen:
                self.counters["duplicated"] += 1
                continue
            if pkt.seq <= self._newest_up - WINDOW:
                self.counters["out_of_order"] += 1
                continue
            if pkt.seq > self._newest_up + 2.0 * self.info.rate_hz * max(now - self.last_rx_s, 0.0) + WINDOW:
                self.counters["seq_jumps"] += 1
                continue
            ups = self._valid_ups(pkt, max_tick)
            if ups is None:
                self.counters["bad_values"] += 1
                continue
            self._seen.append(pkt.seq)
            self._newest_up = max(self._newest_up, pkt.seq)
            self.last_rx_s = time.monotonic()
            self.counters["rx_ups"] += 1
            out.extend(ups)
        if time.monotonic() > self._deadline_s:
            self._go_down("no valid UP within the TTL")
            return []
        return out

    def close(self) -> None:
        """BYE (the slave goes to rest) and close."""
        if self._sock is not None:
            try:
                self._ctl_seq += 1
                bye = tp.encode_control(self._ctl_seq, _now_us(), tp.ControlOp.BYE, nonce=secrets.randbits(32) or 1,
                                        epoch=self.epoch, session=self.session, key=self.key)
                self._sock.send(bye)
            except OSError:
                pass
            self._close_socket()

    def stats(self) -> dict:
        c = dict(self.counters)
        c["url"] = self.name
        c["lockstep"] = self.lockstep
        c["ttl_ms"] = self.ttl_s * 1e3
        c["down"] = self.down
        if self.info is not None:
            c["slave_faults"] = {"delay_ms": self.info.delay_ms, "loss": self.info.loss,
                                 "jitter_ms": self.info.jitter_ms, "seed": self.info.seed}
        return c


class LinkGuard:
    """A master (``MasterSim`` or ``DeviceMaster``) whose motors go off once its slave link is down.

    Everything is the master's except ``actuate`` (zero effort once ``link.down``: a ``MasterSim``
    gets the command that cancels its electronics offset, so the applied force is 0 N; a device
    gets its e-stop), ``faulted`` and ``fault_text`` (the link's reason), so that
    ``ControlLoop.run`` ends the run after the first tick at zero force with the slave link named.
    """

    def __init__(self, master, link) -> None:
        self._master = master
        self._link = link
        axes = getattr(master, "axes", None)
        self._off = [-float(a.offset_n) for a in axes] if axes is not None else [0.0] * 6
        self._zero_text = ""
        self.zeroed_at_s = None
        """When the motors were turned off (monotonic clock) after the link went down."""
        self.zeroed_after_s = None
        """How long after the slave's last message that was [s]."""
        self.force_before_n = None
        """The largest |applied force| on x/y/z just before [N]."""

    def __getattr__(self, name):
        return getattr(self._master, name)

    def actuate(self, effort, hand_wrench) -> None:
        link = self._link
        if not link.down:
            self._master.actuate(effort, hand_wrench)
            return
        if self.zeroed_at_s is None:
            before = self._master.applied()
            self.zeroed_at_s = time.monotonic()
            self.zeroed_after_s = self.zeroed_at_s - link.last_rx_s
            self.force_before_n = max(abs(v) for v in before[:3])
            self._zero_text = (f"; master motors off (0 N) {self.zeroed_after_s * 1e3:.1f} ms after the slave's last "
                               f"message, from {self.force_before_n:.3f} N")
        dev = getattr(self._master, "device", None)
        if dev is not None:
            dev.estop()  # the next SafeDevice.tick writes zero and latches
            return
        self._master.actuate(self._off, hand_wrench)

    @property
    def faulted(self) -> bool:
        if self._link.down and self.zeroed_at_s is not None:
            return True
        return bool(getattr(self._master, "faulted", False))

    def fault_text(self) -> str:
        if self._link.down:
            return self._link.down_reason + self._zero_text
        ft = getattr(self._master, "fault_text", None)
        return ft() if callable(ft) else ""


def udp_slave(url: str, params, architecture: str, environment: str, dt_s: float, *, arch_params=None, master=None):
    """``(TeleSlave, LinkGuard)`` for a run whose slave is ``haptic slave`` at ``url``.

    ``arch_params``: a dict, or ``f(round_trip_s) -> dict`` designed for the slave's declared channel
    (e.g. ``lambda rt: controllers.teleop.design(arch, rt, k)``, as an in-process run designs for its own).

    ``master``: the run's master (default a ``MasterSim`` on ``scene_master.xml`` with
    ``params.friction``, what ``BilateralLoop`` builds for a slave of its own).

    Raises:
        SlaveLinkError: bad URL / options / configuration, refused handshake, no slave answering.
    """
    from haptic.tele.link import TeleSlave

    link = UdpLink(url, architecture=architecture, environment=environment, scaling=params.scaling, dt_s=dt_s,
                   arch_params=arch_params, force_limits=params.force_limits)
    try:
        link.connect()  # the session (and, for designed arch_params, the slave's declared channel) first
        tele = TeleSlave(architecture, link, dt_s, arch_params=link.arch_params)
    except LinkDown as exc:
        link.close()
        raise SlaveLinkError(str(exc)) from None
    except BaseException:
        link.close()
        raise
    if master is None:
        from haptic.master import MasterSim

        master = MasterSim(friction=params.friction, scene="scene_master.xml")
    return tele, LinkGuard(master, link)
