"""``haptic serve --device URL``: the compensated control loop on a *device* (sim://, udp://, replay://).

In device mode the page shows a device, not a simulation it owns: the master model is posed from
the device's samples (joint positions), and the loop below runs on the device at the device's rate,
through the safety layer (``haptic.drivers.SafeDevice``), never waiting for the browser.

One tick (:meth:`DeviceSession.step`, one device period Ts), translations x, y, z:

1. take the device's latest sample (``SafeDevice.sample``, read at the end of the previous tick):
   ``x[k]``, ``v[k]`` and the grip F/T sensor's force ``F_meas[k]`` (NaN without a sensor);
2. ``F_in = F_button + F_meas``: the square pulse of the page's buttons on the chosen axis (the
   operator force of Figs. 10-23, applied by the motors since no hand applies it) plus, when the
   device has a sensor and *Use F/T sensor* is on, what the real hand pushes with;
3. mode ``compensated``: ``F_sys = F_in + F_comp`` from ``controllers.ModelFollowingCompensator``
   (``haptic.params.ROBUST_COMPENSATOR`` by default, or the per-axis Table 1 settings:
   ``DeviceConfig.compensator``; reference model ``REFERENCE_AXES``: 20/(s+8), so 0.1 N gives
   0.25 m/s); mode ``none``: ``F_sys = F_in`` (the friction is left in);
4. the hand already applies ``F_meas`` itself, so the motors get ``F_mot = F_sys - F_meas``
   (= ``F_button + F_comp``), gimbal torques zero; ``SafeDevice.command(F_mot)`` then
   ``SafeDevice.tick()``.

Safety: the loop commands only while the device is ENABLED and the sample is valid. A fault (link
down, command timeout, velocity trip, e-stop) latches in the ``SafeDevice``, which writes exactly
zero from that tick on; the loop then stops commanding (it keeps ticking so the link monitor can
report the link coming back) until the page's *Re-enable* clears the fault. A dropped link thus
ends in zero force on both ends (the device's own watchdog zeroes it too).

Pacing: a free-running network device paces the loop (each tick takes the device's next STATE in
order, ``UdpBackend.wait_for_new``); a lockstep device (sim://, ``device-emulator --lockstep``,
replay://) is paced against the wall clock in batches like the simulated session
(:meth:`DeviceSession._paced_run`). :class:`DeviceSessionProcess` runs the loop in a worker
process with the same shared-memory ring as ``viewer.process.SessionProcess``.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, replace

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
from viewer.session import _COMMON_SIGNALS, SessionStats, _column_slices, _LoopThread

__all__ = [
    "DEVICE_COMPENSATORS",
    "DEVICE_MODES",
    "DEVICE_SIGNALS",
    "DEVICE_ROW_WIDTH",
    "PULSE_AMPLITUDES_N",
    "DeviceConfig",
    "DeviceSession",
    "DeviceSessionProcess",
    "dcol",
]

DEVICE_MODES = ("none", "compensated")
#: Compensator settings of the device loop: ``robust`` = ``haptic.params.ROBUST_COMPENSATOR`` on every
#: axis (the pulse experiment's, ``haptic run``'s default); ``table1`` = the per-axis Table 1 settings
#: (``haptic.experiments.table1.default_params("pd_sm")``: boundary layer, Gamma up to ~9 N, T_f
#: 20-30 ms), which a hand on the grip needs (measured in docs/viewer.md).
DEVICE_COMPENSATORS = ("robust", "table1")
#: The amplitudes of the page's pulse buttons [N] (Figs. 10-23).
PULSE_AMPLITUDES_N = (0.1, 0.01, 0.005, 0.001)

#: Row layout of the device ring: name -> columns. Names follow viewer.recording (``f_felt_n`` is the
#: force the F/T sensor measures: the operator's force on the handle, the force felt).
DEVICE_SIGNALS: dict[str, int] = {
    **_COMMON_SIGNALS,
    "f_button_n": 3,
    "f_cmd_n": 3,
    "f_written_n": 3,
    "joint_pos": 6,
    "torque_meas_n_m": 3,
    "device_state": 1,
    "link_state": 1,
    "fault_cause": 1,
}
_DCOL, DEVICE_ROW_WIDTH = _column_slices(DEVICE_SIGNALS)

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

    mode: str = "compensated"
    """``none`` (F_sys = F_in) or ``compensated`` (sliding-mode model following)."""
    pulse_axis: int = 0
    """Axis of the square pulses: 0, 1, 2 = x, y, z."""
    pulse_amplitude_n: float = 0.1
    """Square-pulse amplitude A [N]."""
    pulse_period_s: float = 2.0
    """Square-pulse period [s] (``haptic run`` / ``haptic pulses`` default)."""
    use_sensor: bool = True
    """Add the measured operator force to F_in when the device has an F/T sensor."""
    compensator: str = "robust"
    """Compensator settings, one of ``DEVICE_COMPENSATORS``."""

    def compensator_params(self) -> list:
        """One ``controllers.CompensatorParams`` per translation axis."""
        if self.compensator == "robust":
            from haptic.params import ROBUST_COMPENSATOR

            return [ROBUST_COMPENSATOR] * 3
        from haptic.experiments.table1 import default_params

        return list(default_params("pd_sm").compensator[:3])

    def __post_init__(self) -> None:
        if self.mode not in DEVICE_MODES:
            raise ValueError(f"unknown device mode {self.mode!r}; choose one of {', '.join(DEVICE_MODES)}")
        if self.pulse_axis not in (0, 1, 2):
            raise ValueError(f"pulse_axis must be 0, 1 or 2 (x, y, z), got {self.pulse_axis!r}")
        if not (math.isfinite(self.pulse_amplitude_n) and 0.0 <= self.pulse_amplitude_n <= 1.0):
            raise ValueError(f"pulse_amplitude_n must be in [0, 1] N, got {self.pulse_amplitude_n!r}")
        if self.compensator not in DEVICE_COMPENSATORS:
            raise ValueError(f"unknown compensator {self.compensator!r}; choose one of {', '.join(DEVICE_COMPENSATORS)}")
        if not (math.isfinite(self.pulse_period_s) and self.pulse_period_s > 0):
            raise ValueError(f"pulse_period_s must be positive, got {self.pulse_period_s!r}")

    def summary(self) -> dict[str, object]:
        """Flat dict for the recording's parameter panel."""
        cs = self.compensator_params()
        return {
            "mode": self.mode,
            "compensator": f"{self.compensator}: {cs[0].variant}, Gamma "
                           f"{tuple(round(c.switching_gain_n, 3) for c in cs)} N, T_f {tuple(c.relay_filter_tau_s for c in cs)} s",
            "reference": "REFERENCE_AXES[:3] (20/(s+8))",
            "pulse axis": "xyz"[self.pulse_axis],
            "pulse A [N]": self.pulse_amplitude_n,
            "pulse period [s]": self.pulse_period_s,
            "F_in from F/T sensor": self.use_sensor,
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
        self.grip_home_m = self.sim.data.xpos[self.sim._grip_id].copy()  # noqa: SLF001
        self._qidx = list(self.sim._qpos_index)  # noqa: SLF001 - AXIS_NAMES index -> qpos index

    def refresh_kinematics(self) -> None:
        """Pose the local model from the newest valid joint positions in the ring."""
        import mujoco

        _, rows = self.ring.latest(1)
        if not rows.shape[0]:
            return
        q = rows[-1, _DCOL["joint_pos"]]
        if not np.all(np.isfinite(q)):
            return  # keep the last good pose: never draw NaN (or zero) as a position
        d = self.sim.data
        for i, j in enumerate(self._qidx):
            d.qpos[j] = q[i]
        mujoco.mj_kinematics(self.sim.model, d)

    def handle_pos_m(self) -> np.ndarray:
        _, rows = self.ring.latest(1)
        q = rows[-1, _DCOL["pos_m"]] if rows.shape[0] else np.zeros(3)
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
    """The device loop (see the module docstring), in the calling process.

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
        from controllers import ModelFollowingCompensator
        from haptic.drivers import DeviceState, open_device
        from haptic.params import REFERENCE_AXES

        self._DeviceState = DeviceState
        self.url = url
        self.config = config or DeviceConfig()
        self.device = device if device is not None else open_device(url)
        dev = self.device
        be = dev.backend
        self.device_paced = hasattr(be, "wait_for_new") and not getattr(be, "lockstep", False)
        if self.device_paced:
            # A free-running network device paces the loop: each tick takes its next STATE in order.
            be.wait_for_new = True
        self.dt_s = dev.spec.period_s
        self.ring = ring if ring is not None else SignalRing(DEVICE_ROW_WIDTH, ring_capacity)
        self.stats = SessionStats()
        self.batch_s = batch_s
        self.lead_s = batch_s
        self.deadline_s = deadline_s
        self.max_lag_s = max_lag_s
        self.paused = False
        self.on_batch = None
        self.recorder = None
        self.session_time_s = 0.0
        self.script: str | None = None
        self._script_t0 = 0.0
        self._pending_config: DeviceConfig | None = None
        self._pending_reenable = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reference = list(REFERENCE_AXES[:3])
        self._mfc = ModelFollowingCompensator(self.config.compensator_params(), self._reference, self.dt_s, 3)
        self._row = np.zeros(DEVICE_ROW_WIDTH)
        self._effort = np.zeros(6)
        self._zero3 = np.zeros(3)
        self._nan3 = np.full(3, np.nan)
        self.has_sensor = bool(dev.spec.has_force_sensor)
        """Whether the device declares an F/T sensor (its samples may still be NaN)."""
        self.sensor_seen = False
        """Whether a finite measured wrench has arrived."""
        self.commands_sent = 0
        self.status_info: dict = {}
        """Snapshot of the device status and counters (:meth:`publish_status`), JSON-ready."""
        self._status_t = 0.0
        self._hook_user = None
        if display:
            self._init_display()
        self.enable()
        self.publish_status()

    # ------------------------------------------------------------------ inputs
    def set_config(self, config: DeviceConfig) -> None:
        """Apply new settings at the next tick."""
        self._pending_config = config

    def update_config(self, **changes) -> DeviceConfig:
        new = replace(self._pending_config or self.config, **changes)
        self.set_config(new)
        return new

    def run_script(self, name: str | None) -> None:
        """``"pulses"`` starts the square pulses (from their positive half); None stops them."""
        if name not in (None, "pulses"):
            raise ValueError(f"device mode has only the 'pulses' script, got {name!r}")
        self._script_t0 = self.session_time_s
        self._mfc.reset()  # a run starts from rest, like haptic run / haptic pulses
        self.script = name

    def reenable(self) -> None:
        """Clear a latched fault (once its cause is gone), home a simulated device, enable (next tick)."""
        self._pending_reenable = True

    def reset(self) -> None:
        self.script = None
        self.reenable()

    def enable(self) -> None:
        dev = self.device
        if dev.state is self._DeviceState.FAULT and not dev.clear_fault():
            return
        dev.enable()
        self._mfc.reset()

    def _do_reenable(self) -> None:
        from haptic.drivers import DeviceError

        dev = self.device
        dev.disable()
        try:
            dev.backend.reset()  # simulators go home; a real device refuses (it stays where the hand is)
        except (DeviceError, NotImplementedError, AttributeError):
            pass
        if dev.clear_fault():
            dev.enable()
            self._mfc.reset()

    # ------------------------------------------------------------------ the hot path
    def step(self) -> None:
        """One device period: control law, ``SafeDevice.command``, ``SafeDevice.tick``."""
        if self._pending_reenable:
            self._pending_reenable = False
            self._do_reenable()
        pc = self._pending_config
        if pc is not None:
            self._pending_config = None
            if pc.compensator != self.config.compensator:
                from controllers import ModelFollowingCompensator

                self._mfc = ModelFollowingCompensator(pc.compensator_params(), self._reference, self.dt_s, 3)
            elif pc.mode != self.config.mode:
                self._mfc.reset()
            self.config = pc
        c = self.config
        dev = self.device
        s = dev.sample
        row = self._row
        D = _DCOL
        fb = row[D["f_button_n"]]
        fb[:] = 0.0
        if self.script == "pulses":
            t = self.session_time_s - self._script_t0
            a = c.pulse_amplitude_n
            fb[c.pulse_axis] = a if (t % c.pulse_period_s) < 0.5 * c.pulse_period_s else -a
        enabled = dev.state is self._DeviceState.ENABLED
        if s.valid:
            q = s.joint_pos[:3]
            fm = s.wrench_measured[:3]
            sensor = bool(np.isfinite(fm).all())
            if sensor:
                self.sensor_seen = True
            use = sensor and c.use_sensor
            f_in = row[D["f_in_n"]]
            np.add(fb, fm, out=f_in) if use else np.copyto(f_in, fb)
            self._mfc.step(f_in, q)
            if c.mode == "compensated":
                f_sys = self._mfc.f_sys
                row[D["f_comp_n"]] = self._mfc.f_comp
            else:
                f_sys = f_in
                row[D["f_comp_n"]] = 0.0
            row[D["f_sys_n"]] = f_sys
            f_cmd = row[D["f_cmd_n"]]
            np.subtract(f_sys, fm, out=f_cmd) if use else np.copyto(f_cmd, f_sys)
            row[D["pos_m"]] = q
            row[D["v_m_per_s"]] = s.joint_vel[:3]
            row[D["v_ref_m_per_s"]] = self._mfc.v_ref
            row[D["s_m_per_s"]] = self._mfc.s
            row[D["f_felt_n"]] = fm
            row[D["torque_meas_n_m"]] = s.wrench_measured[3:6]
            row[D["joint_pos"]] = s.joint_pos
            if enabled:
                e = self._effort
                e[:3] = f_cmd
                dev.command(e)
                self.commands_sent += 1
            else:
                row[D["f_cmd_n"]] = np.nan  # nothing commanded: the safety layer holds zero
        else:
            # No trustworthy position: command nothing new (the TTL decays the last command to zero
            # and the safety layer latches the fault); the page shows NaN, never zeros, as data.
            for name in ("pos_m", "v_m_per_s", "f_felt_n", "f_in_n", "f_sys_n", "f_cmd_n", "torque_meas_n_m",
                         "joint_pos", "v_ref_m_per_s", "s_m_per_s", "f_comp_n"):
                row[D[name]] = np.nan
        dev.tick()
        row[D["f_written_n"]] = dev.last_written[:3]
        row[D["device_state"]] = STATE_CODES[dev.state.value]
        row[D["link_state"]] = LINK_CODES[dev.backend.link_state().value]
        row[D["fault_cause"]] = float(int(dev._cause))  # noqa: SLF001 - the latched cause bits
        self.session_time_s += self.dt_s
        self.ring.append(self.session_time_s, row)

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
        }
        self.status_info = _nan_safe_json(info)
        return self.status_info

    def status(self) -> dict:
        """The latest status snapshot (refreshed by the loop about 10 times a second)."""
        return self.status_info

    # ------------------------------------------------------------------ loop
    def _paced_run(self) -> None:
        """Wall-clock pacing in batches (the simulated session's scheme, ``Session._run``): run the
        ticks that came due, sleep once per batch. A batch ends after ``batch_s`` of work at the
        latest, so the command and status hook runs even when ticks block (a lockstep network
        device waits up to its link timeout per tick once it is gone)."""
        from viewer.session import _LATE_EDGES_S

        dt = self.dt_s
        perf = time.perf_counter
        st = self.stats
        hist = st.late_hist
        t0 = perf()
        k = 0
        rtf_wall0, rtf_steps0 = t0, 0
        while not self._stop.is_set():
            self._batch_hook()
            now = perf()
            due = int((now - t0 + self.lead_s) / dt)
            lag = due - k
            if lag * dt > self.max_lag_s:
                # The device (or this machine) cannot keep up: resync instead of bursting, counted.
                st.skipped += lag
                k = due
                lag = 0
            b0 = perf()
            n = 0
            while n < lag:
                self.step()
                n += 1
                k += 1
                end = perf()
                late = end - (t0 + k * dt)
                if late > self.deadline_s:
                    st.missed += 1
                if late > st.max_late_s:
                    st.max_late_s = late
                i = 0
                while i < 7 and late >= _LATE_EDGES_S[i]:
                    i += 1
                hist[i] += 1
                if end - b0 > self.batch_s:
                    break
            st.steps += n
            end = perf()
            st.busy_s += end - b0
            st.wall_s = end - t0
            if end - rtf_wall0 >= 1.0:
                st.rtf = (st.steps - rtf_steps0) * dt / (end - rtf_wall0)
                rtf_wall0, rtf_steps0 = end, st.steps
            if n >= lag:
                time.sleep(max(self.batch_s, t0 + (k + 1) * dt - self.lead_s - perf()))

    def _device_paced_run(self) -> None:
        """Tick back to back: each read waits for the device's next STATE, so the device sets the rate."""
        st = self.stats
        perf = time.perf_counter
        t0 = perf()
        last_end = t0
        rtf_wall0, rtf_steps0 = t0, 0
        hook_every = max(1, int(round(self.batch_s / self.dt_s)))
        hist = st.late_hist
        from viewer.session import _LATE_EDGES_S

        while not self._stop.is_set():
            self._batch_hook()
            for _ in range(hook_every):
                b0 = perf()
                self.step()
                end = perf()
                st.busy_s += end - b0
                # "late": the gap between two ticks beyond one device period (a stall of the
                # stream or of this loop); a miss when it exceeds the deadline.
                late = end - last_end - self.dt_s
                last_end = end
                if late > self.deadline_s:
                    st.missed += 1
                if late > st.max_late_s:
                    st.max_late_s = late
                i = 0
                while i < 7 and late >= _LATE_EDGES_S[i]:
                    i += 1
                hist[i] += 1
                st.steps += 1
            now = perf()
            st.wall_s = now - t0
            if now - rtf_wall0 >= 1.0:
                st.rtf = (st.steps - rtf_steps0) * self.dt_s / (now - rtf_wall0)
                rtf_wall0, rtf_steps0 = now, st.steps

    def _run(self) -> None:
        self._hook_user = self.on_batch
        try:
            if self.device_paced:
                self._device_paced_run()
            else:
                self.on_batch = self._batch_hook  # Session._run calls it once per batch
                try:
                    self._paced_run()
                finally:
                    self.on_batch = self._hook_user
        finally:
            self.close_device()

    def _batch_hook(self) -> None:
        now = time.monotonic()
        if now - self._status_t >= 0.1:
            self._status_t = now
            self.publish_status()
        hook = self._hook_user
        if hook is not None:
            hook()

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
                    session._stop.set()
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
