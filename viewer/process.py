"""Run a :class:`viewer.session.Session` in its own process, behind the same interface.

Why a process: in one Python process the 2.5 kHz loop competes for the GIL with viser's event
loop and the render thread; with a browser connected on a 2-core machine that cost 36 % missed
deadlines and a real-time factor of 0.93 (measured, docs/viewer.md). The worker process owns the
MuJoCo master and the controllers; the parent sees

* the signal ring in shared memory (``SignalRing`` over a ``SharedMemory`` block),
* the master's ``qpos`` and the loop statistics in a second small shared block,
* a one-way pipe for commands (hand target, scripts, config, pause, reset, stop), polled by the
  physics loop once per batch (~1 ms).

The worker asks for ``SCHED_FIFO`` priority (or failing that ``nice -10``) so the browser and
other processes cannot preempt the physics for milliseconds; it exits when its parent dies.
"""

from __future__ import annotations

import atexit
import mmap
import multiprocessing as mp
import os
import tempfile
import time

import numpy as np

from viewer.ring import SignalRing
from viewer.session import ROW_WIDTH, SessionConfig, SessionStats

__all__ = ["SessionProcess"]

_N_STATS = 24  # steps, missed, skipped, max_late, busy, wall, rtf, hist[8], time, priority, ready, pid...
_S_STEPS, _S_MISSED, _S_SKIPPED, _S_MAXLATE, _S_BUSY, _S_WALL, _S_RTF = range(7)
_S_HIST = 7  # 8 entries
_S_TIME, _S_PRIO, _S_READY = 15, 16, 17
_S_NET = 18  # 3 entries: the safety net's level on x, y, z (-1: no net)
_PRIORITY_NAMES = {0.0: "normal", 1.0: "nice -10", 2.0: "SCHED_FIFO"}


class _SharedBlock:
    """A file-backed shared mapping (``/dev/shm`` when present): the parent creates and removes it.

    Plain ``mmap`` rather than ``multiprocessing.shared_memory``: the latter's resource tracker
    and ``__del__`` complain while numpy views of the block are alive, which they are until exit.
    """

    def __init__(self, size: int, path: str | None = None) -> None:
        if path is None:
            folder = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, path = tempfile.mkstemp(prefix="haptic-serve-", dir=folder)
            os.ftruncate(fd, size)
            self.owner = True
        else:
            fd = os.open(path, os.O_RDWR)
            self.owner = False
        self.path = path
        self.buf = mmap.mmap(fd, size)
        os.close(fd)

    def unlink(self) -> None:
        if self.owner:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass


def _raise_priority() -> float:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return 2.0
    except (AttributeError, PermissionError, OSError):
        pass
    try:
        os.nice(-10)
        return 1.0
    except (AttributeError, PermissionError, OSError):
        return 0.0


def apply_command(session, cmd: str, arg) -> bool:
    """One command from the page's process to the session in the worker; False: not a session command."""
    if cmd == "hand":
        session.hand_target_m = arg
    elif cmd == "script":
        session.run_script(arg)
    elif cmd == "config":
        session.set_config(arg)
    elif cmd == "pause":
        session.paused = bool(arg)
    elif cmd == "reset":
        session.reset()
    elif cmd == "stop":
        session.request_stop()
    else:
        return False
    return True


def _export_stats(stats: np.ndarray, session) -> None:
    """Worker side, once per batch: the loop statistics and the session time into the shared block."""
    st = session.stats
    stats[_S_STEPS] = st.steps
    stats[_S_MISSED] = st.missed
    stats[_S_SKIPPED] = st.skipped
    stats[_S_MAXLATE] = st.max_late_s
    stats[_S_BUSY] = st.busy_s
    stats[_S_WALL] = st.wall_s
    stats[_S_RTF] = st.rtf
    stats[_S_HIST : _S_HIST + 8] = st.late_hist
    stats[_S_TIME] = session.session_time_s
    levels = session.net_levels
    stats[_S_NET : _S_NET + 3] = levels if levels is not None else (-1.0, -1.0, -1.0)


class _ParentWatch:
    """Worker side: stops the session's loop once the parent process is gone (checked once a second)."""

    __slots__ = ("parent", "last_check")

    def __init__(self) -> None:
        self.parent = os.getppid()
        self.last_check = time.monotonic()

    def check(self, session) -> None:
        now = time.monotonic()
        if now - self.last_check > 1.0:
            self.last_check = now
            if os.getppid() != self.parent:
                session.request_stop()


def _arm(session, on_batch, stats: np.ndarray) -> None:
    """Worker side, before ``session.run_forever()``: install and run the batch hook once, freeze the
    garbage collector, mark the worker ready."""
    session.on_batch = on_batch
    on_batch()
    # The hot path allocates only short-lived temporaries (freed by refcount); a cyclic GC pass
    # over the imported modules would stall the loop for milliseconds.
    import gc

    gc.collect()
    gc.freeze()
    gc.disable()
    stats[_S_READY] = 1.0


def _worker(ring_name: str, state_name: str, capacity: int, conn, nq: int, config: SessionConfig,
            friction: str, backend: str, deadline_s: float, realtime: bool) -> None:
    from viewer.session import Session

    ring_shm = _SharedBlock(SignalRing.nbytes(ROW_WIDTH, capacity), ring_name)
    state_shm = _SharedBlock(8 * (_N_STATS + nq), state_name)
    try:
        ring = SignalRing(ROW_WIDTH, capacity, buffer=ring_shm.buf)
        state = np.frombuffer(state_shm.buf, dtype=np.float64, count=_N_STATS + nq)
        stats, qpos_out = state[:_N_STATS], state[_N_STATS:]
        session = Session(config, friction=friction, backend=backend, ring=ring, deadline_s=deadline_s)
        stats[_S_PRIO] = _raise_priority() if realtime else 0.0
        watch = _ParentWatch()
        qpos = session.sim.data.qpos

        def on_batch() -> None:
            while conn.poll():
                apply_command(session, *conn.recv())
            _export_stats(stats, session)
            qpos_out[:] = qpos
            watch.check(session)

        _arm(session, on_batch, stats)
        session.run_forever()
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass
    finally:
        # numpy views into the blocks are still alive here; the mappings go with the process.
        pass


class _WorkerProcess:
    """Parent side of a loop run in a worker process: the shared ring and state blocks, the command
    pipe, start / stop, and the attributes read from the shared statistics.

    Subclasses call :meth:`_init_worker` and set ``_what`` (error messages), ``_join_s`` (how long
    :meth:`stop` waits for the worker) and ``_check_script``.
    """

    _what = "physics"
    _join_s = 3.0

    def _init_worker(self, row_width: int, ring_capacity: int, state_bytes: int, n_state: int, target,
                     args: tuple, name: str) -> None:
        """Create the shared blocks, the ring (cleared), the state view (zeroed), the pipe and the
        (not yet started) worker ``target(ring_path, state_path, ring_capacity, conn, *args)``."""
        self._ring_shm = _SharedBlock(SignalRing.nbytes(row_width, ring_capacity))
        self._state_shm = _SharedBlock(state_bytes)
        self.ring = SignalRing(row_width, ring_capacity, buffer=self._ring_shm.buf)
        self.ring.clear()
        self._state = np.frombuffer(self._state_shm.buf, dtype=np.float64, count=n_state)
        self._state[:] = 0.0
        ctx = mp.get_context("spawn")  # never fork a process that runs viser's threads
        self._conn_r, self._conn_w = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(
            target=target,
            args=(self._ring_shm.path, self._state_shm.path, ring_capacity, self._conn_r, *args),
            name=name,
            daemon=True,
        )
        self._script: str | None = None
        self._closed = False
        atexit.register(self.stop)

    # -- lifecycle
    def _start_worker(self, timeout_s: float) -> bool:
        """Start the worker and wait until it reports (ready or failed); False if already started or closed."""
        if self._proc.is_alive() or self._closed:
            return False
        self._proc.start()
        t_end = time.monotonic() + timeout_s
        while self._state[_S_READY] == 0.0:
            if not self._proc.is_alive() and self._state[_S_READY] == 0.0:
                raise RuntimeError(f"{self._what} process exited with code {self._proc.exitcode}")
            if time.monotonic() > t_end:
                raise RuntimeError(f"{self._what} process did not start in time")
            time.sleep(0.02)
        return True

    def stop(self) -> None:
        """Stop the worker and free the shared memory (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._proc.is_alive():
                self._send("stop", None)
                self._proc.join(timeout=self._join_s)
                if self._proc.is_alive():
                    self._proc.terminate()
                    self._proc.join(timeout=2.0)
        except (ValueError, AssertionError):  # never started
            pass
        for shm in (self._ring_shm, self._state_shm):
            shm.unlink()  # the mappings stay valid for views that still exist (ring, recorder)

    def _send(self, cmd: str, arg) -> None:
        try:
            self._conn_w.send((cmd, arg))
        except (BrokenPipeError, OSError):
            pass

    # -- the session interface the viewer uses
    @property
    def config(self):
        return self._config

    def set_config(self, config) -> None:
        self._config = config
        self._send("config", config)

    def update_config(self, **changes):
        from dataclasses import replace

        new = replace(self._config, **changes)
        self.set_config(new)
        return new

    @property
    def script(self) -> str | None:
        return self._script

    def _check_script(self, name: str | None) -> None:
        raise NotImplementedError

    def run_script(self, name: str | None) -> None:
        self._check_script(name)
        self._script = name
        self._send("script", name)

    @property
    def stats(self) -> SessionStats:
        s = self._state
        if s is None:
            return SessionStats()
        return SessionStats(
            steps=int(s[_S_STEPS]), missed=int(s[_S_MISSED]), skipped=int(s[_S_SKIPPED]),
            max_late_s=float(s[_S_MAXLATE]), busy_s=float(s[_S_BUSY]), wall_s=float(s[_S_WALL]),
            rtf=float(s[_S_RTF]), late_hist=[int(x) for x in s[_S_HIST : _S_HIST + 8]],
        )

    @property
    def priority(self) -> str:
        """Scheduling the worker obtained: ``SCHED_FIFO``, ``nice -10`` or ``normal``."""
        return _PRIORITY_NAMES.get(float(self._state[_S_PRIO]), "normal") if self._state is not None else "stopped"

    @property
    def net_levels(self) -> tuple[int, ...] | None:
        """The safety net's level on x, y, z as the worker last exported it (None: no net)."""
        if self._state is None or self._state[_S_NET] < 0:
            return None
        return tuple(int(v) for v in self._state[_S_NET : _S_NET + 3])

    @property
    def session_time_s(self) -> float:
        return float(self._state[_S_TIME]) if self._state is not None else 0.0


class SessionProcess(_WorkerProcess):
    """A session whose physics runs in a worker process (same attributes the viewer uses).

    Args:
        config: initial ``SessionConfig``.
        friction: master friction law.
        backend: ``"bilateral"`` (haptic.bilateral on scene.xml) or ``"master"``.
        deadline_s: missed-deadline threshold of the loop statistics [s].
        ring_capacity: rows of the shared signal ring.
        realtime: let the worker raise its scheduling priority.
    """

    def __init__(self, config: SessionConfig | None = None, *, friction: str = "stiction",
                 backend: str = "bilateral", deadline_s: float = 2.0e-3, ring_capacity: int = 20_000,
                 realtime: bool = True) -> None:
        from haptic.master import MasterSim
        from viewer.session import BACKENDS

        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.backend = backend
        # A local, never-stepped master: the model for the scene and MjData for the viewer's poses.
        self.sim = MasterSim(friction=friction, scene="scene.xml" if backend == "bilateral" else "scene_master.xml")
        self.dt_s = self.sim.control_period_s
        self._config = config or SessionConfig()
        self.grip_home_m = self.sim.data.xpos[self.sim.grip_body_id].copy()
        nq = self.sim.model.nq
        self._hand: np.ndarray | None = None
        self._paused = False
        self._recorder = None
        self._init_worker(ROW_WIDTH, ring_capacity, 8 * (_N_STATS + nq), _N_STATS + nq, _worker,
                          (nq, self._config, friction, backend, deadline_s, realtime), "haptic-physics")

    # -- lifecycle
    def start(self, timeout_s: float = 30.0) -> None:
        """Start the worker and wait until its loop runs."""
        self._start_worker(timeout_s)

    def stop(self) -> None:
        """Stop the worker and free the shared memory (idempotent)."""
        super().stop()
        self._state = None

    # -- the Session interface the viewer uses (config, scripts, stats: see _WorkerProcess)
    @property
    def hand_target_m(self) -> np.ndarray | None:
        return self._hand

    @hand_target_m.setter
    def hand_target_m(self, value) -> None:
        self._hand = None if value is None else np.asarray(value, dtype=float).copy()
        self._send("hand", self._hand)

    def _check_script(self, name: str | None) -> None:
        if name not in (None, "spiral", "pulses"):
            raise ValueError(f"unknown script {name!r}")

    @property
    def paused(self) -> bool:
        return self._paused

    @paused.setter
    def paused(self, value: bool) -> None:
        self._paused = bool(value)
        self._send("pause", self._paused)

    def reset(self) -> None:
        self._script = None
        self._hand = None
        self._send("reset", None)

    @property
    def recorder(self):
        return self._recorder

    @recorder.setter
    def recorder(self, rec) -> None:
        # The worker writes the shared ring; a recorder built on it (``ring=session.ring``)
        # drains it by itself, so nothing has to cross the process boundary.
        self._recorder = rec

    def refresh_kinematics(self) -> None:
        """Copy the worker's qpos into the local MjData and recompute the body poses."""
        import mujoco

        if self._state is None:
            return
        self.sim.data.qpos[:] = self._state[_N_STATS:]
        mujoco.mj_kinematics(self.sim.model, self.sim.data)

    def handle_pos_m(self) -> np.ndarray:
        t, rows = self.ring.latest(1)
        from viewer.session import col

        return self.grip_home_m + (rows[-1, col("x_m")] if rows.shape[0] else 0.0)
