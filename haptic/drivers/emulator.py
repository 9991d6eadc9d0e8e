"""``haptic device-emulator``: the MuJoCo master served over UDP as if it were hardware.

The emulator plays the device firmware of ``docs/protocol.md``:

* answers HELLO with INFO and then streams STATE to that host (one session at a time; a new HELLO
  takes the session over);
* applies each COMMAND for at most its time-to-live after arrival (**device watchdog**): past it the
  effort is zero and ``FaultCause.DEVICE_WATCHDOG`` is reported in STATE.status until the host sends
  an unpowered command or CLEAR;
* clamps every command to the motor limits keeping its direction (firmware limit, independent of
  the host's safety layer);
* counts what it receives: corrupt, duplicated, out-of-order and lost COMMANDs.

Two modes: **real time** (default; free-running at ``rate_hz``, paced by ``RealtimeLoop``) and
**lockstep** (``lockstep=True``: one control period per COMMAND, answered by one STATE; a
retransmitted COMMAND with the same seq is answered again without stepping). Lockstep makes a run
over the network bit-identical to the in-process simulated device.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time

import numpy as np

from haptic.drivers import protocol as proto
from haptic.drivers.faults import FaultyLink, LinkFaults
from haptic.drivers.loop import RealtimeLoop
from haptic.drivers.safety import clamp_keep_direction
from haptic.drivers.sim import SimBackend
from haptic.drivers.types import FaultCause
from haptic.params import CONTROL_PERIOD_S

__all__ = ["DeviceEmulator", "DEFAULT_PORT"]

#: Default UDP port of the emulator.
DEFAULT_PORT: int = 7700


def _now_us() -> int:
    return time.monotonic_ns() // 1000


class DeviceEmulator:
    """Serve a simulated master over UDP.

    Args:
        host: address to bind (default loopback only; other hosts only when asked explicitly).
        port: UDP port (0: pick a free one, see ``port`` after ``bind()``).
        friction: MasterSim friction law.
        control_period_s: servo period [s].
        lockstep: step once per COMMAND instead of free-running.
        faults: fault injection on outgoing STATE datagrams.
        batch_ticks: real-time loop batch size.
        backend: a ``SimBackend`` to serve (default: a new one).
        rt_priority: run the real-time loop under ``SCHED_FIFO`` at this priority (see ``RealtimeLoop``);
            keep the loop's duty cycle below the kernel's 95 % RT budget (a batch of 1 with the default
            spin spins all the time and gets throttled for 50 ms every second).
        spin_s: the real-time loop's spin time before each batch [s].
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT, friction: str = "stiction",
                 control_period_s: float = CONTROL_PERIOD_S, lockstep: bool = False,
                 faults: LinkFaults | None = None, batch_ticks: int = 4, backend: SimBackend | None = None,
                 rt_priority: int | None = None, spin_s: float = 1.0e-3) -> None:
        self.host = host
        self.port = int(port)
        self.lockstep = lockstep
        self.faults = faults or LinkFaults()
        self.batch_ticks = batch_ticks
        self.rt_priority = rt_priority
        self.spin_s = spin_s
        self.backend = backend or SimBackend(friction=friction, control_period_s=control_period_s)
        self._sock: socket.socket | None = None
        self._link: FaultyLink | None = None
        self._client = None
        self._stop = threading.Event()
        self._loop: RealtimeLoop | None = None
        self._thread: threading.Thread | None = None
        self._zero = np.zeros(6)
        self._effort = np.zeros(6)
        self._cmd: proto.Command | None = None
        self._cmd_rx_s = -math.inf
        self._last_cmd_seq = -1
        self._echo_us = 0
        self._echo_rx_us = 0
        self._status = FaultCause.NONE
        self._epoch = 0
        self._tx_seq = 0
        self._info_seq = 0
        self._last_state: bytes | None = None
        self.counters = {
            "ticks": 0, "rx_commands": 0, "corrupt": 0, "duplicated": 0, "out_of_order": 0, "lost": 0,
            "watchdog_trips": 0, "sessions": 0, "resets": 0, "tx_states": 0,
        }
        self.max_force_n = 0.0
        """Largest force norm the emulated motors applied [N] (after the MasterSim clip)."""
        self.max_torque_n_m = 0.0
        """Largest torque norm the emulated motors applied [N m]."""

    # ----------------------------------------------------------------------------- setup
    def bind(self) -> int:
        """Open the simulated device and bind the socket; returns the UDP port."""
        self.backend.open()
        self.backend.enable()  # power is gated per command by the firmware logic below
        spec = self.backend.spec
        self._limit = spec.effort_limit
        self._max_f, self._max_t = spec.max_force_n, spec.max_torque_n_m
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((self.host, self.port))
        sock.setblocking(False)
        self.port = sock.getsockname()[1]
        self._sock = sock
        self._link = FaultyLink(sock, self.faults)
        return self.port

    @property
    def url(self) -> str:
        """``udp://host:port`` a client should open."""
        return f"udp://{self.host}:{self.port}"

    # ----------------------------------------------------------------------------- receive
    def _drain(self, timeout_s: float = 0.0) -> None:
        sock = self._sock
        if timeout_s > 0.0:
            r, _, _ = select.select([sock], [], [], timeout_s)
            if not r:
                return
        while True:
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self._handle(data, addr)

    def _handle(self, data: bytes, addr) -> None:
        c = self.counters
        pkt, _ = proto.decode(data)
        if pkt is None:
            c["corrupt"] += 1
            return
        if isinstance(pkt, proto.Hello):
            if self._client != addr:
                c["sessions"] += 1
            self._client = addr
            self._cmd = None
            self._last_cmd_seq = -1
            self._status = FaultCause.NONE
            self._send_info(addr)
            if self.lockstep:
                self._send_state()
            return
        if addr != self._client:
            return  # only the session's host may command the device
        if isinstance(pkt, proto.Command):
            if pkt.seq == self._last_cmd_seq:
                c["duplicated"] += 1
                if self.lockstep and self._last_state is not None:
                    self._link.sendto(self._last_state, self._client)  # retransmission: answer again
                return
            if pkt.seq < self._last_cmd_seq:
                c["out_of_order"] += 1
                return
            if self._last_cmd_seq >= 0 and pkt.seq > self._last_cmd_seq + 1:
                c["lost"] += pkt.seq - self._last_cmd_seq - 1
            c["rx_commands"] += 1
            self._last_cmd_seq = pkt.seq
            self._cmd = pkt
            self._cmd_rx_s = time.monotonic()
            self._echo_us = pkt.t_send_us
            self._echo_rx_us = _now_us()
            if not pkt.powered:
                self._status &= ~FaultCause.DEVICE_WATCHDOG
            if self.lockstep:
                self._step(lockstep_cmd=pkt)
            return
        if isinstance(pkt, proto.Control):
            if pkt.op is proto.ControlOp.RESET:
                self.backend.reset()
                self.backend.enable()
                self._epoch += 1
                c["resets"] += 1
                self._cmd = None
                self._status &= ~FaultCause.DEVICE_WATCHDOG
                self._send_state()
            elif pkt.op is proto.ControlOp.ESTOP:
                self._status |= FaultCause.ESTOP
            elif pkt.op is proto.ControlOp.CLEAR:
                self._status = FaultCause.NONE
            elif pkt.op is proto.ControlOp.BYE:
                self._client = None
                self._cmd = None
            return
        c["corrupt"] += 1  # INFO / STATE are never sent to a device

    # ----------------------------------------------------------------------------- firmware tick
    def _current_effort(self, now_s: float) -> np.ndarray:
        cmd = self._cmd
        if cmd is None or not cmd.powered or self._status & FaultCause.ESTOP:
            return self._zero
        if not self.lockstep and now_s - self._cmd_rx_s > cmd.ttl_us * 1e-6:
            if not self._status & FaultCause.DEVICE_WATCHDOG:
                self.counters["watchdog_trips"] += 1
            self._status |= FaultCause.DEVICE_WATCHDOG
            return self._zero
        if self._status & FaultCause.DEVICE_WATCHDOG:
            return self._zero
        e = self._effort
        e[:] = cmd.effort
        e[:3], _ = clamp_keep_direction(e[:3], self._limit[:3], self._max_f)
        e[3:], _ = clamp_keep_direction(e[3:], self._limit[3:], self._max_t)
        return e

    def _step(self, lockstep_cmd=None) -> None:
        effort = self._current_effort(time.monotonic())
        self.backend.write(effort)
        applied = self.backend.sim.motor_force()
        fn = float(np.linalg.norm(applied[:3]))
        tn = float(np.linalg.norm(applied[3:]))
        if fn > self.max_force_n:
            self.max_force_n = fn
        if tn > self.max_torque_n_m:
            self.max_torque_n_m = tn
        self.counters["ticks"] += 1
        self._send_state()

    def _send_state(self) -> None:
        if self._client is None:
            return
        s = self.backend.read()
        values = (*s.joint_pos, *s.joint_vel, *s.wrench_measured, *s.wrench_applied)
        now = _now_us()
        data = proto.encode_state(
            self._tx_seq, now, t_device_us=int(round(s.t_device_s * 1e6)), t_echo_us=self._echo_us,
            echo_hold_us=now - self._echo_rx_us if self._echo_us else 0, status=int(self._status),
            epoch=self._epoch, cmd_seq=max(self._last_cmd_seq, 0), values=values,
        )
        self._tx_seq += 1
        self._last_state = data
        self.counters["tx_states"] += 1
        self._link.sendto(data, self._client)

    def _send_info(self, addr) -> None:
        spec = self.backend.spec
        data = proto.encode_info(
            self._info_seq, _now_us(), rate_hz=spec.nominal_rate_hz, lockstep=self.lockstep,
            effort_limit=spec.effort_limit, workspace_lo=spec.workspace_lo, workspace_hi=spec.workspace_hi,
            max_force_n=spec.max_force_n, max_torque_n_m=spec.max_torque_n_m, name="mujoco-master-emulator",
        )
        self._info_seq += 1
        try:
            self._sock.sendto(data, addr)  # the handshake is not fault-injected
        except OSError:
            pass

    def _rt_tick(self) -> None:
        self._drain()
        self._link.pump()
        if self._client is not None:
            self._step()

    # ----------------------------------------------------------------------------- serve
    def serve(self, duration_s: float | None = None):
        """Serve until ``stop()``, ``duration_s`` or Ctrl-C. Returns the real-time ``LoopStats`` (None in
        lockstep)."""
        if self._sock is None:
            self.bind()
        self._stop.clear()
        try:
            if self.lockstep:
                end = time.monotonic() + duration_s if duration_s is not None else math.inf
                while not self._stop.is_set() and time.monotonic() < end:
                    self._drain(0.05)
                    self._link.pump()
                return None
            rate = self.backend.spec.nominal_rate_hz
            self._loop = RealtimeLoop(self._rt_tick, rate, batch_ticks=self.batch_ticks, rt_priority=self.rt_priority,
                                      spin_s=self.spin_s)
            if self._stop.is_set():
                return None
            return self._loop.run(duration_s)
        except KeyboardInterrupt:
            return None
        finally:
            self.backend.disable()

    def start(self) -> "DeviceEmulator":
        """Bind and serve in a background thread (tests); ``stop()`` ends it."""
        if self._sock is None:
            self.bind()
        self._thread = threading.Thread(target=self.serve, name="device-emulator", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask ``serve()`` to return after the current batch (safe from a signal handler)."""
        self._stop.set()
        if self._loop is not None:
            self._loop.stop()

    def stop(self) -> None:
        """Stop serving and close the socket."""
        self.request_stop()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "DeviceEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def stats(self) -> dict:
        """Emulator counters and the largest applied force / torque."""
        out = dict(self.counters)
        out["max_force_n"] = self.max_force_n
        out["max_torque_n_m"] = self.max_torque_n_m
        if self.faults.active and self._link is not None:
            out["injected_dropped"] = self._link.dropped
        return out
