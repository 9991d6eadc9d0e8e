"""``haptic serve --device URL``: the control spine on a *device* (sim://, udp://, replay://).

In device mode the page shows a device, not a simulation it owns: the master model is posed from
the device's samples (joint positions), and the loop runs on the device at the device's rate,
through the safety layer (``haptic.drivers.SafeDevice``), never waiting for the browser.

The loop is ``haptic.loop.ControlLoop`` with a ``haptic.loop.DeviceMaster``: the same tick, force
law and default design (``haptic.design``) as ``haptic table1`` and ``haptic bilateral``; the hand
is the device's (its F/T sensor gives F_o), and the page's pulse buttons are the loop's F_ext
(``haptic.inputs.SquareWave`` on the chosen axis). Settings (:class:`DeviceConfig`): mode
``none`` / ``pd`` / ``pd_sm`` (default ``pd_sm``), design ``default`` (the hand-in-the-loop design)
or ``pulses`` (the pulse experiment's: zero PD gains and ``haptic.design.pulse_compensator``, for
pulses on a free handle), and *F_in from F/T sensor* (off: F_o = 0, the pulses alone).

Safety: the loop commands only while the device is ENABLED and the sample is valid. A fault (link
down, command timeout, velocity trip, e-stop) latches in the ``SafeDevice``, which writes exactly
zero from that tick on; the loop then stops commanding (it keeps ticking so the link monitor can
report the link coming back) until the page's *Re-enable* clears the fault. A dropped link thus
ends in zero force on both ends (the device's own watchdog zeroes it too).

Pacing: a free-running network device paces the loop (each tick takes the device's next STATE in
order, ``UdpBackend.wait_for_new``: ``haptic.pacing.RealtimeLoop(paced=False)``); a lockstep device
(sim://, ``device-emulator --lockstep``, replay://) is paced against the wall clock in batches
like the simulated session. :class:`DeviceSessionProcess` runs the loop in a worker process with
the same shared-memory ring as ``viewer.process.SessionProcess``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from viewer.process import (
    _N_STATS,
    _S_PRIO,
    _S_READY,
    _arm,
    _export_stats,
    _ParentWatch,
    _raise_priority,
    _SharedBlock,
    _WorkerProcess,
)
from viewer.ring import SignalRing
from viewer.session import _COMMON_SIGNALS, _column_slices, _LoopThread, ring_index

__all__ = [
    "DEVICE_DESIGNS",
    "DEVICE_MODES",
    "DEVICE_SIGNALS",
    "DEVICE_ROW_WIDTH",
    "PULSE_AMPLITUDES_N",
    "DeviceConfig",
    "DeviceSession",
    "DeviceSessionProcess",
    "dcol",
]

DEVICE_MODES = ("none", "pd", "pd_sm")
#: ``default``: the default design (``haptic.design.default_design``, a hand on the grip);
#: ``pulses``: the pulse experiment's law (zero PD gains, ``haptic.design.pulse_compensator``).
DEVICE_DESIGNS = ("default", "pulses")
#: The amplitudes of the page's pulse buttons [N] (Figs. 10-23).
PULSE_AMPLITUDES_N = (0.1, 0.01, 0.005, 0.001)

#: Row layout of the device ring: name -> columns (``f_o`` is the force the F/T sensor measures:
#: the operator's force on the handle, the force felt). Each column is named by its
#: ``haptic.loop.SIGNALS`` source, in the ring and in a recording; the rest: ``viewer.session.RING_EXTRAS``.
DEVICE_SIGNALS: dict[str, int] = {
    **_COMMON_SIGNALS,
    "f_ext": 3,
    "f_mot": 3,
    "f_act": 3,
    "joint_pos": 6,
    "device_state": 1,
    "link_state": 1,
    "fault_cause": 1,
}
_DCOL, DEVICE_ROW_WIDTH = _column_slices(DEVICE_SIGNALS)
_DEVICE_RING_INDEX = ring_index(DEVICE_SIGNALS, n_extra=3)

#: ``device_state`` codes in the ring.
STATE_CODES = {"disconnected": 0.0, "disabled": 1.0, "enabled": 2.0, "fault": 3.0}
#: ``link_state`` codes in the ring.
LINK_CODES = {"up": 0.0, "degraded": 1.0, "down": 2.0}


def dcol(name: str) -> slice:
    """Column slice of signal ``name`` in a device ring row."""
    return _DCOL[name]


@dataclass(frozen=True, slots=True, kw_only=True)
class DeviceConfig:
    """Settings of a device session (the page's controls)."""

    mode: str = "pd_sm"
    """Force law (``haptic.loop.ForceLaw``): ``none`` (motors off: the pulses do nothing), ``pd`` or ``pd_sm``."""
    design: str = "default"
    """``default`` or ``pulses`` (``DEVICE_DESIGNS``)."""
    pulse_axis: int = 0
    """Axis of the square pulses: 0, 1, 2 = x, y, z."""
    pulse_amplitude_n: float = 0.1
    """Square-pulse amplitude A [N]."""
    pulse_period_s: float = 2.0
    """Square-pulse period [s] (``haptic run`` / ``haptic pulses`` default)."""
    use_sensor: bool = True
    """F_o from the device's F/T sensor (off, or without a sensor: F_o = 0)."""
    design_rig: str = "auto"
    """The rig preset the ``default`` design is made for (``haptic.design.design_for_rig``; ``ideal``:
    the default design); ``auto``: ``haptic.experiments.bilateral_device.device_design_rig``'s
    choice once the device is open (the lab rig's design on a free-running device, as ``haptic
    bilateral --device`` does), resolved by the session."""

    def __post_init__(self) -> None:
        if self.mode not in DEVICE_MODES:
            raise ValueError(f"unknown device mode {self.mode!r}; choose one of {', '.join(DEVICE_MODES)}")
        if self.pulse_axis not in (0, 1, 2):
            raise ValueError(f"pulse_axis must be 0, 1 or 2 (x, y, z), got {self.pulse_axis!r}")
        if not (math.isfinite(self.pulse_amplitude_n) and 0.0 <= self.pulse_amplitude_n <= 1.0):
            raise ValueError(f"pulse_amplitude_n must be in [0, 1] N, got {self.pulse_amplitude_n!r}")
        if self.design not in DEVICE_DESIGNS:
            raise ValueError(f"unknown design {self.design!r}; choose one of {', '.join(DEVICE_DESIGNS)}")
        if not (math.isfinite(self.pulse_period_s) and self.pulse_period_s > 0):
            raise ValueError(f"pulse_period_s must be positive, got {self.pulse_period_s!r}")
        from haptic.rig import RIG_PRESETS

        if self.design_rig != "auto" and self.design_rig not in RIG_PRESETS:
            raise ValueError(f"unknown design rig {self.design_rig!r}; choose auto or one of {', '.join(RIG_PRESETS)}")

    def params(self):
        """``haptic.bilateral.BilateralParams`` of these settings (``auto``: the default design)."""
        from controllers import PDParams
        from haptic.design import pulse_compensator
        from haptic.experiments.bilateral_device import device_params

        p = device_params(self.mode, None if self.design_rig == "auto" else self.design_rig)
        if self.design == "pulses":
            p = p.replace(pd=(PDParams(kp=0.0),) * 6, compensator=(pulse_compensator("device"),) * 6)
        return p

    def law(self, dt_s: float, device=None):
        """The loop's ``haptic.loop.ForceLaw`` for these settings; on ``device`` (an open
        ``SafeDevice``) with the safety net against its effort limits, as ``haptic bilateral --device``
        runs it (``haptic.experiments.bilateral_device.device_law``)."""
        from haptic.bilateral import force_law
        from haptic.experiments.bilateral_device import device_law

        return force_law(self.params(), dt_s) if device is None else device_law(device, self.params(), dt_s)

    def summary(self) -> dict[str, object]:
        """Flat dict for the recording's parameter panel."""
        law = self.law(4e-4)
        cs = law.compensator
        return {
            "mode": self.mode,
            "design": f"{self.design} (rig {self.design_rig}): K_p {tuple(round(p.kp, 3) for p in law.pd[:3])}, {cs[0].variant}, Gamma "
                      f"{tuple(round(c.switching_gain_n, 3) for c in cs[:3])} N, T_f "
                      f"{tuple(c.relay_filter_tau_s for c in cs[:3])} s",
            "pulse axis": "xyz"[self.pulse_axis],
            "pulse A [N]": self.pulse_amplitude_n,
            "pulse period [s]": self.pulse_period_s,
            "F_o from F/T sensor": self.use_sensor,
        }


def _nan_safe_json(obj) -> object:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_safe_json(v) for k, v in obj.items()}
    return obj


class _DisplayMixin:
    """What the viewer needs besides the loop: the local (never stepped) master model posed from
    the ring's joint positions, and the handle position."""

    def _init_display(self) -> None:
        from haptic.master import MasterSim

        # The model the page draws: the device is this master (the emulator serves it; a real
        # device of the same kinematics shows the same).
        self.sim = MasterSim(friction="none", scene="scene_master.xml")
        self.grip_home_m = self.sim.data.xpos[self.sim.grip_body_id].copy()

    def refresh_kinematics(self) -> None:
        """Pose the local model from the newest valid joint positions in the ring."""
        import mujoco

        _, rows = self.ring.latest(1)
        if not rows.shape[0]:
            return
        q = rows[-1, _DCOL["joint_pos"]]
        if not np.all(np.isfinite(q)):
            return  # keep the last good pose: never draw NaN (or zero) as a position
        self.sim.set_pose(q)
        mujoco.mj_kinematics(self.sim.model, self.sim.data)

    def handle_pos_m(self) -> np.ndarray:
        _, rows = self.ring.latest(1)
        q = rows[-1, _DCOL["x_m"]] if rows.shape[0] else np.zeros(3)
        return self.grip_home_m + np.nan_to_num(q)

    # The simulated session's hand interface: there is none in device mode (a real hand moves a
    # real device); kept so the server's role handling can release "the hand" unconditionally.
    @property
    def hand_target_m(self):
        return None

    @hand_target_m.setter
    def hand_target_m(self, value) -> None:
        pass


class DeviceSession(_DisplayMixin, _LoopThread):
    """The spine on a device (see the module docstring), in the calling process.

    Args:
        url: device URL (``sim://``, ``udp://host:port``, ``replay://file.npz``); ignored with ``device``.
        config: initial :class:`DeviceConfig`.
        device: an already opened ``SafeDevice`` (tests); default ``haptic.drivers.open_device(url)``.
        ring: signal ring to write (default: a private one of ``ring_capacity`` rows).
        deadline_s: a wall-clock-paced tick is *missed* when it finishes this late [s].
        display: build the local model for the viewer (a worker process does not need it).

    Raises:
        DeviceConnectionError: the device did not answer.
    """

    backend = "device"
    _thread_name = "device-loop"
    _join_s = 3.0

    def __init__(self, url: str = "sim://", config: DeviceConfig | None = None, *, device=None,
                 ring: SignalRing | None = None, ring_capacity: int = 20_000, deadline_s: float = 2.0e-3,
                 batch_s: float = 1.0e-3, max_lag_s: float = 0.1, display: bool = True) -> None:
        from dataclasses import replace

        from haptic.drivers import open_device
        from haptic.experiments.bilateral_device import SampleTimedMaster, device_design_rig, free_running
        from haptic.inputs import SquareWave
        from haptic.loop import ControlLoop
        from haptic.pacing import RealtimeLoop

        self.url = url
        self.config = config or DeviceConfig()
        self.device = device if device is not None else open_device(url)
        dev = self.device
        be = dev.backend
        self.device_paced = free_running(be)
        # The design, as haptic bilateral --device chooses it: the one named, else the lab rig's on a
        # free-running device and the default design on a lockstep one.
        self.auto_design_rig, auto_why = device_design_rig(be, None)
        if self.config.design_rig == "auto":
            self.config = replace(self.config, design_rig=self.auto_design_rig)
            self.design_why = auto_why
        else:
            self.design_why = "--design-rig"
        if self.device_paced:
            # A free-running network device paces the loop: each tick takes its next STATE in order.
            be.wait_for_new = True
        self.dt_s = dev.spec.period_s
        self.ring = ring if ring is not None else SignalRing(DEVICE_ROW_WIDTH, ring_capacity)
        self.on_batch = None
        self.recorder = None
        self.session_time_s = 0.0
        self.script: str | None = None
        self._pending_config: DeviceConfig | None = None
        self._pending_reenable = False
        self._pending_script: tuple | None = None
        self._thread: threading.Thread | None = None
        c = self.config
        # haptic bilateral --device's master: bursts read in order, the law's velocity estimate on the
        # device's sample times; the enable ramp runs before the law's first tick (not on a replay: it
        # plays its samples whatever is commanded, and the ramp would skip the recording's first 0.5 s).
        self.master = SampleTimedMaster(dev, use_sensor=c.use_sensor, name=url,
                                        ramp_in_on_reset=dev.spec.driver != "replay")
        self.pulses = SquareWave(c.pulse_amplitude_n, c.pulse_period_s, self.dt_s, axis=c.pulse_axis)
        self.pulses.active = False
        self.loop = ControlLoop(self.master, c.law(self.dt_s, dev), input_force=self.pulses)
        self.master.law = self.loop.law
        self._stats_requested = False
        self._signals = self.loop.signals
        self._row = np.zeros(DEVICE_ROW_WIDTH)
        self.has_sensor = bool(dev.spec.has_force_sensor)
        """Whether the device declares an F/T sensor (its samples may still be NaN)."""
        self.status_info: dict = {}
        """Snapshot of the device status and counters (:meth:`publish_status`), JSON-ready."""
        self._status_t = 0.0
        if display:
            self._init_display()
        from haptic.drivers import DeviceError

        try:
            # As every run of the spine starts: a simulated device goes home (and its rig's hand
            # restarts), the device is enabled; a real device refuses to go home and stays put.
            self.loop.reset()
        except DeviceError:
            self.enable()  # no valid first sample yet, or a latched fault: the page shows it
        self.publish_status()
        batch = max(1, int(round(batch_s / self.dt_s)))
        self._pacer = RealtimeLoop(self._tick, 1.0 / self.dt_s, batch_ticks=batch, spin_s=0.0,
                                   deadline_s=deadline_s, max_lag_s=max_lag_s, on_batch=self._batch_hook,
                                   pause_gc=False, paced=not self.device_paced)

    @property
    def sensor_seen(self) -> bool:
        """Whether a finite measured wrench has arrived."""
        return self.master.sensor_seen

    @property
    def commands_sent(self) -> int:
        return self.master.commands_sent

    # ------------------------------------------------------------------ inputs
    def run_script(self, name: str | None) -> None:
        """``"pulses"`` starts the square pulses (from their positive half); None stops them."""
        if name not in (None, "pulses"):
            raise ValueError(f"device mode has only the 'pulses' script, got {name!r}")
        self.script = name
        self._pending_script = (name,)

    def reenable(self) -> None:
        """Clear a latched fault (once its cause is gone), home a simulated device, enable (next batch)."""
        self._pending_reenable = True

    def reset(self) -> None:
        self.run_script(None)
        self.reenable()

    def enable(self) -> None:
        dev = self.device
        from haptic.drivers import DeviceState

        if dev.state is DeviceState.FAULT and not dev.clear_fault():
            return
        dev.enable()
        self.loop.law.reset()

    def _apply_pending(self) -> None:
        from haptic.drivers import DeviceError

        if self._pending_reenable:
            self._pending_reenable = False
            try:
                self.loop.reset()  # a simulated device goes home; a real one stays where the hand is
            except DeviceError:
                pass  # still faulted (the cause is not gone): the page keeps showing it
        pc = self._pending_config
        if pc is not None:
            self._pending_config = None
            if pc.design_rig == "auto":
                from dataclasses import replace

                pc = replace(pc, design_rig=self.auto_design_rig)
            if (pc.mode, pc.design, pc.design_rig) != (self.config.mode, self.config.design, self.config.design_rig):
                self.loop.reconfigure(law=pc.law(self.dt_s, self.device))
                self.master.law = self.loop.law  # the master's velocity estimate is the law's
                if pc.design_rig != self.config.design_rig:
                    self.design_why = "set on the page"
            self.master.use_sensor = pc.use_sensor
            self.pulses.amplitude_n = pc.pulse_amplitude_n
            self.pulses.period_s = pc.pulse_period_s
            self.pulses.axis = pc.pulse_axis
            self.config = pc
        ps = self._pending_script
        if ps is not None:
            self._pending_script = None
            self.pulses.active = ps[0] == "pulses"
            if self.pulses.active:
                self.pulses.restart(self.loop.k)
                self.loop.law.reset()  # a run starts from rest, like haptic run / haptic pulses

    def request_stats(self) -> None:
        """Put the device's full statistics (``SafeDevice.stats()``: the command age's percentiles
        among them, too slow for every status refresh) in the next status (``device_stats``)."""
        self._stats_requested = True

    def _batch_hook(self) -> None:
        if self._pending_reenable or self._pending_config is not None or self._pending_script is not None:
            self._apply_pending()
        now = time.monotonic()
        if now - self._status_t >= 0.1 or self._stats_requested:
            self._status_t = now
            self.publish_status()
        hook = self.on_batch
        if hook is not None:
            hook()

    # ------------------------------------------------------------------ the tick
    def _tick(self) -> None:
        dev = self.device
        enabled = dev.state.value == "enabled"
        self.loop.tick()
        row = self._row
        row[:-3] = self._signals.flat[_DEVICE_RING_INDEX]
        if not enabled:
            row[_DCOL["f_mot"]] = np.nan  # nothing commanded: the safety layer holds zero
        if not self.master.sensor_valid:
            row[_DCOL["f_o"]] = np.nan  # no (finite) reading: unknown, never zero as data
        st = dev.status()
        row[-3] = STATE_CODES[st.state.value]
        row[-2] = LINK_CODES[st.link.value]
        row[-1] = float(int(st.cause))
        self.session_time_s += self.dt_s
        self.ring.append(self.session_time_s, row)

    def step(self) -> None:
        """One device period (pending inputs first)."""
        if self._pending_reenable or self._pending_config is not None or self._pending_script is not None:
            self._apply_pending()
        self._tick()

    # ------------------------------------------------------------------ status
    def publish_status(self) -> dict:
        """Refresh :attr:`status_info`: state, cause, message, link, ramp, safety and link counters.

        The counters are the ones ``SafeDevice.stats()`` reports (safety counters plus the
        backend's, e.g. the UDP link's lost / late / duplicated / out-of-order / corrupt), read
        without the RTT percentiles ``stats()`` computes, which would stall the loop.
        """
        dev = self.device
        st = dev.status()
        counters = dict(dev.counters)
        counters.update(getattr(dev.backend, "counters", {}))
        rtt = getattr(dev.backend, "rtt_s", math.nan)
        info = {
            "url": self.url,
            "name": dev.spec.name,
            "driver": dev.spec.driver,
            "pacing": dev.spec.pacing.value + (" (device-paced stream)" if self.device_paced else ""),
            "rate_hz": dev.spec.nominal_rate_hz,
            "state": st.state.value,
            "cause": (st.cause.name or str(int(st.cause))) if st.cause else "none",
            "message": st.message,
            "link": st.link.value,
            "ramp": st.ramp,
            "has_sensor": self.has_sensor,
            "sensor_seen": self.sensor_seen,
            "commands_sent": self.commands_sent,
            "max_force_applied_n": dev.max_force_applied_n,
            "rtt_ms": rtt * 1e3 if rtt == rtt else None,
            "counters": counters,
            "script": self.script,
            "time_s": self.session_time_s,
            "design_rig": self.config.design_rig,
            "design_why": self.design_why,
            "net": self.loop.law.net_summary(),
            "sample_gaps": self.master.gaps,
        }
        if self._stats_requested:
            self._stats_requested = False
            st = dev.stats()
            info["device_stats"] = {k: v for k, v in st.items()
                                    if k.startswith(("cmd_age", "backlog", "rtt_p")) or k in ("superseded", "late")}
        self.status_info = _nan_safe_json(info)
        return self.status_info

    def status(self) -> dict:
        """The latest status snapshot (refreshed by the loop about 10 times a second)."""
        return self.status_info

    def _run(self) -> None:
        try:
            self._pacer.run()
        finally:
            self.close_device()

    def stop(self) -> None:
        """Stop the loop (the device is closed: zero effort, disabled)."""
        self._join()
        self.close_device()

    def close_device(self) -> None:
        """Zero the effort, disable and close the device (idempotent)."""
        self.device.close()
        try:
            self.publish_status()
        except Exception:  # noqa: BLE001 - a status snapshot must not mask the close
            pass

    @property
    def priority(self) -> str:
        return "thread in the server process"


# ============================================================================== worker process
# The statistics block is viewer.process's layout; the device status (JSON) follows it.
_STATUS_BYTES = 8192  # [seq (int64), length (int64), JSON bytes]


def _write_status(buf: memoryview, seq_arr: np.ndarray, info: dict) -> None:
    data = json.dumps(info, default=float).encode()[: _STATUS_BYTES - 16]
    seq_arr[0] += 1  # odd: writing
    seq_arr[1] = len(data)
    buf[16 : 16 + len(data)] = data
    seq_arr[0] += 1  # even: done


def _device_worker(ring_path: str, state_path: str, capacity: int, conn, url: str, config: DeviceConfig,
                   deadline_s: float, realtime: bool) -> None:
    ring_shm = _SharedBlock(SignalRing.nbytes(DEVICE_ROW_WIDTH, capacity), ring_path)
    state_shm = _SharedBlock(8 * _N_STATS + _STATUS_BYTES, state_path)
    stats = np.frombuffer(state_shm.buf, dtype=np.float64, count=_N_STATS)
    status_view = memoryview(state_shm.buf)[8 * _N_STATS :]
    status_seq = np.frombuffer(state_shm.buf, dtype=np.int64, count=2, offset=8 * _N_STATS)
    try:
        ring = SignalRing(DEVICE_ROW_WIDTH, capacity, buffer=ring_shm.buf)
        try:
            session = DeviceSession(url, config, ring=ring, deadline_s=deadline_s, display=False)
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which raises it
            _write_status(status_view, status_seq, {"error": str(exc), "error_type": type(exc).__name__})
            stats[_S_READY] = -1.0
            return
        stats[_S_PRIO] = _raise_priority() if realtime else 0.0
        watch = _ParentWatch()
        last_status = [-1.0]

        def on_batch() -> None:
            while conn.poll():
                cmd, arg = conn.recv()
                if cmd == "script":
                    session.run_script(arg)
                elif cmd == "config":
                    session.set_config(arg)
                elif cmd == "reenable":
                    session.reenable()
                elif cmd == "stop":
                    session.request_stop()
                elif cmd == "stats":
                    session.request_stats()
            _export_stats(stats, session)
            if session.status_info.get("time_s") != last_status[0]:
                last_status[0] = session.status_info.get("time_s")
                _write_status(status_view, status_seq, session.status_info)
            watch.check(session)

        _arm(session, on_batch, stats)
        try:
            session.run_forever()
        finally:
            _write_status(status_view, status_seq, session.status_info)
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass


class DeviceSessionProcess(_DisplayMixin, _WorkerProcess):
    """A :class:`DeviceSession` in a worker process (the device is opened and ticked there).

    Same interface as :class:`DeviceSession` for the viewer; :meth:`start` raises
    ``DeviceConnectionError`` when the worker could not open the device.
    """

    backend = "device"
    _what = "device"
    _join_s = 5.0

    def __init__(self, url: str, config: DeviceConfig | None = None, *, deadline_s: float = 2.0e-3,
                 ring_capacity: int = 20_000, realtime: bool = True) -> None:
        self.url = url
        self._config = config or DeviceConfig()
        self._init_display()
        self.dt_s = self.sim.control_period_s  # replaced by the device's period once it runs
        self._init_worker(DEVICE_ROW_WIDTH, ring_capacity, 8 * _N_STATS + _STATUS_BYTES, _N_STATS, _device_worker,
                          (url, self._config, deadline_s, realtime), "haptic-device-loop")
        self._status_seq = np.frombuffer(self._state_shm.buf, dtype=np.int64, count=2, offset=8 * _N_STATS)
        self._status_seq[:] = 0
        self._status_cache: dict = {}
        self.paused = False
        self.recorder = None

    def start(self, timeout_s: float = 30.0) -> None:
        """Start the worker; wait until the device is open and the loop runs."""
        from haptic.drivers import DeviceConnectionError, DeviceError

        if not self._start_worker(timeout_s):
            return
        if self._state[_S_READY] < 0:
            info = self.status()
            msg = info.get("error", "device could not be opened")
            self._proc.join(timeout=5.0)
            kind = {"DeviceConnectionError": DeviceConnectionError, "ValueError": ValueError}.get(
                info.get("error_type"), DeviceError)
            raise kind(msg)
        info = self.status()
        if info.get("rate_hz"):
            self.dt_s = 1.0 / float(info["rate_hz"])

    def stop(self) -> None:
        """Stop the worker (it closes the device: zero effort) and free the shared memory."""
        super().stop()

    def _check_script(self, name: str | None) -> None:
        if name not in (None, "pulses"):
            raise ValueError(f"device mode has only the 'pulses' script, got {name!r}")

    def reenable(self) -> None:
        self._send("reenable", None)

    def request_stats(self) -> None:
        """As :meth:`DeviceSession.request_stats` (the worker computes them)."""
        self._send("stats", None)

    def reset(self) -> None:
        self._script = None
        self._send("script", None)
        self._send("reenable", None)

    def status(self) -> dict:
        """The worker's latest status snapshot (JSON through shared memory, seqlock-read)."""
        for _ in range(5):
            s0 = int(self._status_seq[0])
            if s0 % 2:
                time.sleep(0.0005)
                continue
            n = int(self._status_seq[1])
            data = bytes(self._state_shm.buf[8 * _N_STATS + 16 : 8 * _N_STATS + 16 + n])
            if int(self._status_seq[0]) != s0 or n == 0:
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
