"""``haptic serve --slave udp://HOST:PORT``: the page's bilateral session with the slave in another
process (``haptic slave``), reached across UDP (``haptic.tele.udp``, docs/slave-protocol.md).

The master stays what the page simulates (``MasterSim`` on ``scene.xml``, the page's hand, scripts,
mode and gains); the slave is ``haptic.tele.udp.udp_slave``'s ``TeleSlave`` and the master runs
behind its ``LinkGuard``, so a link that goes down turns the master's motors off (0 N) on the next
tick while the session keeps ticking (the hand still moves the grip; the page says *slave link
down* and offers *Reconnect slave*).

* Environment: the page's checkbox, as the in-process session has it: off is ``free`` (free
  space), on is ``scene`` (the scene's wall at +x and sample at -z, both), the slave's
  ``haptic.tele.protocol.ENVIRONMENTS`` codes. The environment and the scalings travel in the
  handshake, so changing them on the page reconnects (a new session, the master from home).
* Architecture: ``--architecture`` (default ``controllers.teleop.DEFAULT_ARCHITECTURE``), designed
  by ``controllers.teleop.design(arch, round_trip, k)`` for the round trip the slave declares and
  the stiffest contact the page can switch on (``alpha_f alpha_p k_wall``), as ``haptic contact
  --slave`` designs for its environment.
* The slave's bodies in the page's ``scene.xml`` are posed from what the slave reports (``x_s``
  of its newest up message); contacts are off in that scene, so this never touches the master.
* :meth:`RemoteSlaveSession.link_status`: the link's URL, mode, what the slave declared (round
  trip, loss, jitter), the counters, lost messages, whether it is down and why, the master's
  applied force.

:class:`RemoteSlaveSessionProcess` runs the same session in a worker process (the link's socket
lives there) with the status as JSON in shared memory, as the device page's worker does.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from viewer.process import SessionProcess
from viewer.session import Session, SessionConfig

__all__ = ["slave_environment", "check_slave_url", "RemoteSlaveSession", "RemoteSlaveSessionProcess"]


def slave_environment(config: SessionConfig) -> str:
    """The slave's environment code for the page's checkbox: ``scene`` (wall and sample) or ``free``."""
    return "scene" if config.wall_enabled else "free"


def check_slave_url(url: str) -> str:
    """Every check of ``--slave URL`` that needs no datagram (one line, ``SlaveLinkError``): the URL and
    its options (``haptic.tele.udp.parse_slave_url``), a readable key file, and no unkeyed link beyond
    loopback. Returns ``udp://HOST:PORT``."""
    import ipaddress
    import socket

    from haptic.tele import protocol as tp
    from haptic.tele.udp import SlaveLinkError, parse_slave_url

    host, port, opts = parse_slave_url(url)
    if opts["key_file"]:
        try:
            key = tp.load_key(opts["key_file"])
        except (OSError, ValueError) as exc:
            raise SlaveLinkError(f"--slave {url!r}: key_file: {exc}") from None
        if len(key) < 16:
            raise SlaveLinkError(f"--slave {url!r}: a shared key needs at least 16 bytes, got {len(key)}")
        return f"udp://{host}:{port}"
    try:
        addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0][4][0]
    except OSError as exc:
        raise SlaveLinkError(f"--slave {url!r}: cannot resolve host ({exc})") from None
    try:
        loop = ipaddress.ip_address(addr.split("%", 1)[0]).is_loopback
    except ValueError:
        loop = False
    if not loop:
        raise SlaveLinkError(
            f"--slave {url!r}: refusing an unauthenticated link to a slave beyond loopback ({addr}); give the "
            "slave's shared key with ?key_file=PATH (every datagram then carries an HMAC)")
    return f"udp://{host}:{port}"


def _no_pacing(k: int) -> None:
    """A real-time ``UdpLink.step`` under the session's pacer: nothing to do."""


class RemoteSlaveSession(Session):
    """A :class:`viewer.session.Session` (backend ``bilateral``) whose slave is ``haptic slave`` at ``url``.

    Args:
        url: ``udp://HOST:PORT[?key_file=...&ttl_ms=...]``.
        config: the page's settings (environment: ``slave_environment``).
        architecture: ``controllers.teleop.ARCHITECTURES`` name (default: the default architecture).
        other keywords: :class:`Session`'s.

    Raises:
        SlaveLinkError: bad URL or options, refused handshake, no slave answering (before any tick).
    """

    def __init__(self, url: str, config: SessionConfig | None = None, *, architecture: str | None = None,
                 friction: str = "stiction", ring=None, ring_capacity: int = 20_000, batch_s: float = 1.0e-3,
                 deadline_s: float = 2.0e-3, max_lag_s: float = 0.1) -> None:
        from controllers.teleop import ARCHITECTURES, DEFAULT_ARCHITECTURE
        from haptic.tele.udp import SlaveLinkError

        arch = architecture or DEFAULT_ARCHITECTURE
        if arch not in ARCHITECTURES:
            raise SlaveLinkError(f"unknown architecture {arch!r}; choose one of {', '.join(ARCHITECTURES)}")
        self.slave_url = url
        self.architecture = arch
        self.connections = 0
        """Sessions opened with the slave (the first one and every reconnect)."""
        self.link_downs = 0
        """Times the link went down."""
        self.link_note = ""
        """The last reconnect's outcome in words ("" when none failed)."""
        self.last_down_reason = ""
        self._was_down = False
        self._pending_reconnect = False
        self._connecting: threading.Thread | None = None
        self._swap = None
        self._link_key = None
        self._resumed = False
        self._paused_at = 0.0
        super().__init__(config, friction=friction, backend="bilateral", ring=ring, ring_capacity=ring_capacity,
                         batch_s=batch_s, deadline_s=deadline_s, max_lag_s=max_lag_s)
        if not self.link.lockstep:
            from haptic.pacing import RealtimeLoop

            # a slave on its own clock: one tick per wake-up, so DOWNs leave one period apart (as
            # UdpLink's own pacing would send them), not in bursts of a batch
            self._pacer = RealtimeLoop(self._tick, 1.0 / self.dt_s, batch_ticks=1, spin_s=0.0, deadline_s=deadline_s,
                                       max_lag_s=max_lag_s, on_batch=self._batch_hook, pause_gc=False)
        import mujoco

        m = self.sim.model
        self._slave_qadr = [int(m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"slave/{n}_flexure")])
                            for n in ("x", "y", "z")]
        self._slave_dadr = [int(m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"slave/{n}_flexure")])
                            for n in ("x", "y", "z")]

    # ------------------------------------------------------------------ the link
    def _k_env(self, config: SessionConfig) -> float:
        """The stiffest contact the page can switch on, in master units (``alpha_f alpha_p k``) [N/m]."""
        from haptic.bilateral import SlaveEnvironment

        e = SlaveEnvironment.from_model(self.sim.model)
        k = max(e.wall_stiffness_n_per_m, e.sample_stiffness_n_per_m)
        return config.force_scale * config.position_scale * k

    def _open(self, params, config: SessionConfig):
        """``(TeleSlave, LinkGuard)``: a new session with the slave for ``config``."""
        from controllers.teleop import design
        from haptic.tele.udp import udp_slave

        arch, k = self.architecture, self._k_env(config)
        tele, guard = udp_slave(self.slave_url, params, arch, slave_environment(config), self.dt_s,
                                arch_params=lambda rt: design(arch, rt, k), master=self.sim)
        if not tele.link.lockstep:
            # a real-time link's step only paces the master to its own clock; the session's pacer
            # already does (one tick per wake-up, below), and two clocks would fight
            tele.link.step = _no_pacing
        return tele, guard

    @staticmethod
    def _key(config: SessionConfig) -> tuple:
        """What the handshake carries of the page's settings (a change needs a new session)."""
        return (slave_environment(config), config.position_scale, config.force_scale)

    def _bilateral_loop(self, params):
        from haptic.bilateral import BilateralLoop, SlaveEnvironment

        tele, guard = self._open(params, self.config)
        self.connections += 1
        self._link_key = self._key(self.config)
        env = SlaveEnvironment.from_model(self.sim.model, enabled=self.config.wall_enabled)  # the page's drawing
        try:
            return BilateralLoop(params, sim=guard, environment=env, hand=self.hand, slave=tele)
        except BaseException:
            tele.close()
            raise

    def _new_slave(self, params, config: SessionConfig) -> None:
        if self._key(config) != self._link_key:
            self._pending_reconnect = True  # the environment or a scaling changed: a new session

    @property
    def link(self):
        """The ``haptic.tele.udp.UdpLink`` in use."""
        return self.loop.slave.link

    @property
    def guard(self):
        """The ``LinkGuard`` around the master."""
        return self.loop.master

    def reconnect(self) -> None:
        """Open a new session with the slave (the master from home, the hand released); applied in the
        background from the next batch, the old link kept (motors off if it is down) until then."""
        self._pending_reconnect = True

    def _start_reconnect(self) -> None:
        self._pending_reconnect = False
        if self._connecting is not None:
            return
        config = self._pending_config or self.config
        link = self.link
        if not link.down:
            # the slave serves one session at a time: end this one first (BYE), and mark it down so
            # that the guard keeps the motors off (0 N) until the new session is in
            link.close()
            link._go_down("closed by the page for a reconnect")
            self._was_down = True  # not a fault: not counted in link_downs

        def run() -> None:
            try:
                self._swap = ("ok", self._open(config.params(self.friction), config), config)
            except Exception as exc:  # noqa: BLE001 - reported on the page, the session goes on
                self._swap = ("error", f"{type(exc).__name__}: {exc}", config)

        self.link_note = "reconnecting…"
        self._connecting = threading.Thread(target=run, name="slave-reconnect", daemon=True)
        self._connecting.start()

    def _finish_reconnect(self) -> None:
        from haptic.tele.link import LinkDown

        kind, value, config = self._swap
        self._swap = None
        self._connecting = None
        if kind == "error":
            self.link_note = f"reconnect failed: {value}"
            return
        tele, guard = value
        old = self.loop.slave
        loop = self.loop
        loop.reconfigure(slave=tele, master=guard)  # BilateralLoop: its sim follows the master
        self.connections += 1
        self._link_key = self._key(config)
        self._was_down = False
        try:
            old.close()
        except OSError:
            pass
        self.script = None
        self.hand.reset()
        self.pulses.active = False
        try:
            loop.reset()  # master home, law at rest, a fresh epoch on the new link
            self.link_note = ""
        except LinkDown as exc:
            self.link_note = f"reconnected, then: {exc}"

    def _apply_pending(self) -> None:
        from haptic.tele.link import LinkDown

        if self._pending_reset and self.link.down:
            # a reset of a dead link is a reconnect (its RESET would not be answered)
            self._pending_reset = False
            self.pulses.active = False
            self._pending_reconnect = True
        try:
            super()._apply_pending()
        except LinkDown as exc:
            self.link_note = f"reset: {exc}"

    def _batch_hook(self) -> None:
        self._link_hook()
        super()._batch_hook()

    def step(self) -> None:
        """One control period (the link's bookkeeping and pending inputs first)."""
        self._link_hook()
        super().step()

    def wait_reconnect(self, timeout_s: float = 10.0) -> bool:
        """Stepping by hand: wait for a reconnect in flight and apply it; False if none finished."""
        t_end = time.monotonic() + timeout_s
        self._link_hook()
        while self._connecting is not None and time.monotonic() < t_end:
            time.sleep(0.01)
            self._link_hook()
        return self._connecting is None

    def _link_hook(self) -> None:
        """Between batches: count a link going down, start or finish a reconnect."""
        link = self.link
        if link.down and not self._was_down:
            self._was_down = True
            self.link_downs += 1
            self.last_down_reason = link.down_reason
        if self._resumed:
            self._resumed = False
            # a pause the slave cannot tell from a dead master (real time: beyond half the TTL; lockstep:
            # near its 5 s session timeout) has ended or is about to end the link: a new session
            paused_s = time.monotonic() - self._paused_at
            if link.down or paused_s > (4.0 if link.lockstep else 0.5 * link.ttl_s):
                self._pending_reconnect = True
        if self._pending_reconnect:
            self._start_reconnect()
        if self._swap is not None:
            self._finish_reconnect()

    @property
    def paused(self) -> bool:
        return self._pacer.paused

    @paused.setter
    def paused(self, value: bool) -> None:
        was = self._pacer.paused
        self._pacer.paused = bool(value)
        if value and not was:
            self._paused_at = time.monotonic()
        if was and not value:
            self._resumed = True  # a pause longer than the TTL ends the link: resume reconnects

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        super()._tick()
        xs = self.loop.slave.pos_l  # the slave as its newest up message reports it
        q, v = self.sim.data.qpos, self.sim.data.qvel
        for i in range(3):
            q[self._slave_qadr[i]] = xs[i]
            v[self._slave_dadr[i]] = 0.0

    def _run(self) -> None:
        link = self.link
        if not link.lockstep and not link.down and time.monotonic() - link.last_rx_s > 0.5 * link.ttl_s:
            # built long before it started (the page is built in between): a real-time slave heard no
            # DOWN for a TTL and holds or has ended the session; start on a new one
            self._start_reconnect()
            self._connecting.join()
            self._finish_reconnect()
        super()._run()

    def close_link(self) -> None:
        """BYE to the slave and close the socket."""
        try:
            self.loop.slave.close()
        except OSError:
            pass

    def stop(self) -> None:
        super().stop()
        self.close_link()

    def link_status(self) -> dict:
        """The link as the page shows it (module docstring); JSON-able."""
        link, guard = self.link, self.guard
        c = link.counters
        info = link.info
        applied = [float(v) for v in self.sim.applied()[:3]]
        if link.lockstep:
            lost = c["retransmits"]
        else:  # UP seqs that never arrived (the slave numbers its UPs per session)
            lost = max(0, link._newest_up + 1 - c["rx_ups"] - c["stale"] - c["bad_values"])
        return {
            "url": link.name, "architecture": self.architecture, "environment": slave_environment(self.config),
            "lockstep": link.lockstep, "ttl_ms": link.ttl_s * 1e3,
            "round_trip_ms": None if info is None else info.delay_ms,
            "loss": None if info is None else info.loss, "jitter_ms": None if info is None else info.jitter_ms,
            "arch_params": dict(link.arch_params),
            "down": bool(link.down), "down_reason": link.down_reason if link.down else "",
            "last_down_reason": self.last_down_reason,
            "fault": guard.fault_text() if link.down else "",
            "motors_off": guard.zeroed_at_s is not None,
            "lost": int(lost), "rx_ups": c["rx_ups"], "tx_downs": c["tx_downs"], "retransmits": c["retransmits"],
            "late_ticks": c["late_ticks"], "resyncs": c["resyncs"], "corrupt": c["corrupt"],
            "duplicated": c["duplicated"], "out_of_order": c["out_of_order"],
            "connections": self.connections, "link_downs": self.link_downs,
            "reconnecting": self._connecting is not None, "note": self.link_note,
            "motor_applied_n": applied, "motor_applied_max_n": max(abs(v) for v in applied),
            "time_s": self.session_time_s,
        }


# ============================================================================== worker process
def _remote_worker(ring_path: str, state_path: str, capacity: int, conn, nq: int, url: str, config: SessionConfig,
                   architecture: str | None, friction: str, deadline_s: float, realtime: bool) -> None:
    from viewer.device_session import _STATUS_BYTES, _write_status
    from viewer.process import (_N_STATS, _S_PRIO, _S_READY, _arm, _export_stats, _ParentWatch, _raise_priority,
                                 _SharedBlock, apply_command)
    from viewer.ring import SignalRing
    from viewer.session import ROW_WIDTH

    ring_shm = _SharedBlock(SignalRing.nbytes(ROW_WIDTH, capacity), ring_path)
    state_shm = _SharedBlock(8 * (_N_STATS + nq) + _STATUS_BYTES, state_path)
    state = np.frombuffer(state_shm.buf, dtype=np.float64, count=_N_STATS + nq)
    stats, qpos_out = state[:_N_STATS], state[_N_STATS:]
    off = 8 * (_N_STATS + nq)
    status_view = memoryview(state_shm.buf)[off:]
    status_seq = np.frombuffer(state_shm.buf, dtype=np.int64, count=2, offset=off)
    try:
        ring = SignalRing(ROW_WIDTH, capacity, buffer=ring_shm.buf)
        try:
            session = RemoteSlaveSession(url, config, architecture=architecture, friction=friction, ring=ring,
                                         deadline_s=deadline_s)
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
            _write_status(status_view, status_seq, {"error": str(exc), "error_type": type(exc).__name__})
            stats[_S_READY] = -1.0
            return
        stats[_S_PRIO] = _raise_priority() if realtime else 0.0
        watch = _ParentWatch()
        qpos = session.sim.data.qpos
        last = [-math.inf]

        def on_batch() -> None:
            while conn.poll():
                cmd, arg = conn.recv()
                if cmd == "reconnect":
                    session.reconnect()
                else:
                    apply_command(session, cmd, arg)
            _export_stats(stats, session)
            qpos_out[:] = qpos
            now = time.monotonic()
            if now - last[0] >= 0.1:
                last[0] = now
                _write_status(status_view, status_seq, session.link_status())
            watch.check(session)

        _arm(session, on_batch, stats)
        try:
            session.run_forever()
        finally:
            _write_status(status_view, status_seq, session.link_status())
            session.close_link()
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass


class RemoteSlaveSessionProcess(SessionProcess):
    """:class:`RemoteSlaveSession` in a worker process (``viewer.process.SessionProcess``'s interface,
    plus :meth:`link_status` and :meth:`reconnect`); :meth:`start` raises ``SlaveLinkError`` when the
    worker could not reach the slave."""

    _what = "physics (remote slave)"

    def __init__(self, url: str, config: SessionConfig | None = None, *, architecture: str | None = None,
                 friction: str = "stiction", deadline_s: float = 2.0e-3, ring_capacity: int = 20_000,
                 realtime: bool = True) -> None:
        from haptic.master import MasterSim
        from viewer.device_session import _STATUS_BYTES
        from viewer.process import _N_STATS
        from viewer.session import ROW_WIDTH

        self.backend = "bilateral"
        self.slave_url = url
        self.architecture = architecture
        self.sim = MasterSim(friction=friction, scene="scene.xml")  # never stepped: the page's model and poses
        self.dt_s = self.sim.control_period_s
        self._config = config or SessionConfig()
        self.grip_home_m = self.sim.data.xpos[self.sim.grip_body_id].copy()
        nq = self.sim.model.nq
        self._hand = None
        self._paused = False
        self._recorder = None
        self._status_off = 8 * (_N_STATS + nq)
        self._init_worker(ROW_WIDTH, ring_capacity, self._status_off + _STATUS_BYTES, _N_STATS + nq, _remote_worker,
                          (nq, url, self._config, architecture, friction, deadline_s, realtime), "haptic-physics")
        self._status_seq = np.frombuffer(self._state_shm.buf, dtype=np.int64, count=2, offset=self._status_off)
        self._status_seq[:] = 0
        self._status_cache: dict = {}

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the worker; wait until it reached the slave and its loop runs."""
        from haptic.tele.udp import SlaveLinkError
        from viewer.process import _S_READY

        if not self._start_worker(timeout_s):
            return
        if self._state[_S_READY] < 0:
            msg = self.link_status().get("error", "the slave could not be reached")
            self._proc.join(timeout=5.0)
            raise SlaveLinkError(msg)

    def reconnect(self) -> None:
        self._send("reconnect", None)

    def link_status(self) -> dict:
        """The worker's latest link status (JSON through shared memory, seqlock-read)."""
        import json

        if self._closed:
            return self._status_cache
        seq = self._status_seq
        for _ in range(5):
            s0 = int(seq[0])
            if s0 % 2:
                time.sleep(0.0005)
                continue
            n = int(seq[1])
            data = bytes(self._state_shm.buf[self._status_off + 16 : self._status_off + 16 + n])
            if int(seq[0]) != s0 or n == 0:
                continue
            try:
                self._status_cache = json.loads(data)
            except ValueError:
                continue
            break
        return self._status_cache

    @property
    def worker_alive(self) -> bool:
        return self._proc.is_alive()
