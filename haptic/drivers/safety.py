"""The safety layer every driver runs under: ``SafeDevice`` wraps any ``DeviceBackend``.

Drivers cannot bypass it: ``SafeDevice`` is the only object that calls ``backend.write``. One servo
tick (``SafeDevice.tick``) does, in this fixed order:

1. **E-stop**: if ``estop()`` was called (from any thread or a signal handler: it only sets a
   flag), FAULT(ESTOP), and ``backend.estop()`` forwards it to the device.
2. **Device / link faults**: ``backend.fault()`` (link down, device watchdog, hardware) -> FAULT.
3. **Command time-to-live**: the mailbox command is used as is while ``age <= ttl``; then it decays
   linearly to exactly zero over ``stale_decay_s`` (flag STALE); at ``age > ttl +
   stale_fault_after_s`` FAULT(COMMAND_TIMEOUT). Non-finite commands never reach the mailbox
   (rejected in ``command()``, before any limiter: a NaN-unsafe limiter cannot be fooled);
   ``nan_fault_after`` consecutive rejections -> FAULT(NAN_INPUT).
4. **Position gate and soft workspace walls**: without a valid sample (before the first tick's
   read, or when the latest sample is invalid) the target is zero; otherwise a spring-damper
   pushes back inside ``wall_margin`` of each joint limit (added to the command, so the clamp
   below still bounds the total).
5. **Clamp keeping direction**: the force (first three axes) and the torque (last three) are each
   scaled by one factor so that every axis is within its effort limit and the norm within
   ``max_force_n`` / ``max_torque_n_m`` (Force Dimension's MOTOR_SATURATED semantics, not a per-axis
   clip that turns the vector).
6. **Rate of change**: the change per tick of the force (torque) vector is limited to
   ``max_force_rate_n_per_s * period`` (the paper's "rate of change" safety function, Sect. 1.1),
   again scaling the change vector so it keeps its direction.
7. **Ramp-in**: after ``enable()`` the output is multiplied by ``min(1, t / ramp_in_s)``.
8. **Gate**: anything but ENABLED outputs exactly zero. A fault zeroes the output on the same tick
   (no slew limit on the way to zero: zero is always safe), powers the backend off
   (``backend.disable()``) and latches with its cause and message until ``clear_fault()``, which
   succeeds only once the cause is gone.

After ``backend.write`` and ``backend.read`` the new sample is checked: a non-finite sample is
replaced by an invalid (NaN) one, ``invalid_sample_fault_after`` consecutive invalid samples ->
FAULT(INVALID_SAMPLE); an axis faster than ``velocity_limit`` -> FAULT(VELOCITY), so the force is zero
from the next tick on.
"""

from __future__ import annotations

import math
import time

import numpy as np

from haptic.drivers.limits import Flag, SafetyLimits, _clamp3, _slew3, clamp_keep_direction
from haptic.drivers.types import (
    CommandAck,
    DeviceBackend,
    DeviceError,
    DeviceSpec,
    DeviceState,
    DeviceStatus,
    FaultCause,
    N_AXES,
    Pacing,
    Sample,
    describe_cause,
    invalid_sample,
)

__all__ = ["SafetyLimits", "Flag", "SafeDevice", "clamp_keep_direction"]


_ZERO6 = np.zeros(N_AXES)
_ZERO6.setflags(write=False)
# plain ints for the hot path (IntFlag arithmetic costs ~2 us per operation)
_STALE, _WALL, _CLAMP, _SLEW, _RAMP, _GATED = (int(f) for f in (Flag.STALE, Flag.WALL, Flag.CLAMP, Flag.SLEW,
                                                              Flag.RAMP, Flag.GATED))
_ESTOP = int(FaultCause.ESTOP)


class SafeDevice:
    """The public haptic device: a backend under the safety layer (see the module docstring).

    Args:
        backend: any ``DeviceBackend``.
        limits: ``SafetyLimits``; defaults derive every cap from ``backend.spec``.
        clock: ``() -> seconds`` used for command ages and ramp-in; default: the tick clock
            (``ticks * period``, deterministic) for ``LOCKSTEP`` and ``DEVICE_PACED`` backends (one
            tick is one device period by construction), else ``time.monotonic``.

    Use as a context manager, or call ``open()`` / ``close()``. Commands go through ``command()``
    (latest wins, thread-safe); ``tick()`` runs one servo cycle (call it from one thread only:
    ``haptic.drivers.RealtimeLoop`` or a lockstep harness).
    """

    def __init__(self, backend: DeviceBackend, limits: SafetyLimits | None = None, *, clock=None) -> None:
        self.backend = backend
        self.limits = limits if limits is not None else SafetyLimits()
        self._user_clock = clock
        self._clock = clock or self._lockstep_clock
        self._ticks = 0
        self._state = DeviceState.DISCONNECTED
        self._cause = FaultCause.NONE
        self._message = ""
        self._estop = False
        self._mailbox: tuple[np.ndarray, float, float] | None = None
        self._nan_run = 0
        self._invalid_run = 0
        self._t_enable = 0.0
        self._ramp = 0.0
        self._flags = Flag.NONE
        self._out = np.zeros(N_AXES)
        self.last_written = np.zeros(N_AXES)
        """(6,) effort written to the backend on the last tick, after ramp-in [N, N m]."""
        self._last_valid: Sample | None = None
        self._plaus_prev: tuple | None = None  # (sample, its positions, its velocities as lists)
        self.sample: Sample = invalid_sample(math.nan)
        """The newest sample (invalid until the first tick)."""
        self._configure(backend.spec)
        self.counters = {
            "ticks": 0, "commands": 0, "nan_rejected": 0, "stale_ticks": 0, "wall_ticks": 0,
            "clamp_ticks": 0, "slew_ticks": 0, "invalid_samples": 0, "faults": 0,
        }
        self.max_force_applied_n = 0.0
        """Largest force norm ever written to the backend [N]."""
        self.max_torque_applied_n_m = 0.0
        """Largest torque norm ever written to the backend [N m]."""

    # ----------------------------------------------------------------------------- configuration
    def _configure(self, spec: DeviceSpec) -> None:
        lim = self.limits
        if self._user_clock is None:
            ticked = spec.pacing in (Pacing.LOCKSTEP, Pacing.DEVICE_PACED)
            self._clock = self._lockstep_clock if ticked else time.monotonic
        self.spec = spec
        self.period_s = spec.period_s
        # the tightest of the device's declaration, the caller's limits and the host's own ceilings:
        # a device cannot raise what the host lets through by declaring large limits
        effort = np.minimum(spec.effort_limit, lim.host_effort_limit)
        self.effort_limit = np.minimum(effort, lim.effort_limit) if lim.effort_limit is not None else effort
        self.max_force_n = min(spec.max_force_n, lim.max_force_n or math.inf, lim.host_max_force_n)
        self.max_torque_n_m = min(spec.max_torque_n_m, lim.max_torque_n_m or math.inf, lim.host_max_torque_n_m)
        self._force_step = lim.max_force_rate_n_per_s * self.period_s
        self._torque_step = lim.max_torque_rate_n_m_per_s * self.period_s
        self._lim_f = tuple(float(v) for v in self.effort_limit[:3])
        self._lim_t = tuple(float(v) for v in self.effort_limit[3:])
        self._vel_limit = tuple(float(v) for v in lim.velocity_limit)
        self.workspace_lo = np.maximum(spec.workspace_lo, lim.host_workspace_lo)
        self.workspace_hi = np.minimum(spec.workspace_hi, lim.host_workspace_hi)
        self._wall_lo = self.workspace_lo + lim.wall_margin
        self._wall_hi = self.workspace_hi - lim.wall_margin
        self._wall_lo_l = self._wall_lo.tolist()
        self._wall_hi_l = self._wall_hi.tolist()
        self._pos_lo = tuple((self.workspace_lo - lim.position_tolerance).tolist())
        self._pos_hi = tuple((self.workspace_hi + lim.position_tolerance).tolist())
        self._jump_tol = tuple(lim.jump_tolerance.tolist())

    def _lockstep_clock(self) -> float:
        return self._ticks * self.period_s

    def now_s(self) -> float:
        """The clock command ages are measured on [s]."""
        return self._clock()

    # ----------------------------------------------------------------------------- lifecycle
    def open(self) -> "SafeDevice":
        """Open the backend; state DISABLED, zero effort written.

        Raises:
            DeviceConnectionError: from the backend.
        """
        if self._state is not DeviceState.DISCONNECTED:
            return self
        self.backend.open()
        self._configure(self.backend.spec)  # a network device reports its spec on open
        self._state = DeviceState.DISABLED
        self._out[:] = 0.0
        return self

    def close(self) -> None:
        """Zero the effort, disable and close the backend (idempotent; never raises)."""
        if self._state is DeviceState.DISCONNECTED:
            return
        self._out[:] = 0.0
        try:
            self.backend.disable()
        except Exception:  # noqa: BLE001 -- closing must always reach backend.close
            pass
        finally:
            self.backend.close()
            self._state = DeviceState.DISCONNECTED

    def __enter__(self) -> "SafeDevice":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def enable(self) -> None:
        """Power the actuators and start the ramp-in; the mailbox is cleared (bumpless enable).

        Raises:
            DeviceError: not open, or a fault is latched (call ``clear_fault()`` first).
        """
        if self._state is DeviceState.ENABLED:
            return
        if self._state is DeviceState.DISCONNECTED:
            raise DeviceError("enable(): device is not open")
        if self._state is DeviceState.FAULT:
            raise DeviceError(f"enable(): fault latched ({self._cause!r}: {self._message}); call clear_fault()")
        self._mailbox = None
        self._nan_run = 0
        self._plaus_prev = None  # the jump check compares samples of one enabled stretch only
        self.backend.enable()
        self._t_enable = self._clock()
        self._ramp = 0.0
        self._out[:] = 0.0
        self._state = DeviceState.ENABLED

    def disable(self) -> None:
        """Zero the effort at once and power the actuators off (a latched fault stays latched)."""
        self._out[:] = 0.0
        self._mailbox = None
        if self._state is DeviceState.DISCONNECTED:
            return
        self.backend.disable()
        if self._state is DeviceState.ENABLED:
            self._state = DeviceState.DISABLED

    def estop(self) -> None:
        """Emergency stop: safe to call from any thread or a signal handler (it only sets a flag).
        The next tick writes zero and latches FAULT(ESTOP)."""
        self._estop = True

    def clear_fault(self) -> bool:
        """Leave FAULT for DISABLED if the cause is gone; returns whether it was cleared.

        The software e-stop is released by this call; a velocity, link or device fault must have
        disappeared (checked on the current sample and ``backend.fault()``).

        Outside FAULT, a device-side watchdog latch the safety layer has not seen yet (left by an
        earlier session whose host went silent: the force is already zero) is cleared too, so an
        experiment that starts with ``clear_fault()`` can run. A device e-stop latched by someone else
        is not: the next tick latches FAULT(ESTOP), and a second, deliberate ``clear_fault()`` releases it.
        """
        if self._state is not DeviceState.FAULT:
            if self._state is not DeviceState.DISCONNECTED:
                cause, _ = self.backend.fault()
                if cause == FaultCause.DEVICE_WATCHDOG:
                    self.backend.clear()
                    return not self.backend.fault()[0]
            return True
        self.backend.clear()
        cause, _ = self.backend.fault()
        if cause:
            return False
        s = self._last_valid
        if self._cause & FaultCause.VELOCITY and s is not None and np.any(np.abs(s.joint_vel) > self.limits.velocity_limit):
            return False
        self._estop = False
        self._cause = FaultCause.NONE
        self._message = ""
        self._nan_run = 0
        self._invalid_run = 0
        self._mailbox = None
        self._state = DeviceState.DISABLED
        return True

    def _fault(self, cause: FaultCause, message: str) -> None:
        if self._state is not DeviceState.FAULT:
            self.counters["faults"] += 1
            self._message = message
        elif not self._message:
            self._message = message
        self._cause |= cause
        self._state = DeviceState.FAULT
        self._out[:] = 0.0
        self._mailbox = None
        try:
            self.backend.disable()  # power off: a fault always ends in zero force, also device-side
        except Exception:  # noqa: BLE001 -- the zero written this tick still gates the output
            pass

    # ----------------------------------------------------------------------------- commands
    def command(self, effort, ttl_s: float | None = None) -> CommandAck:
        """Set the commanded ``(6,)`` generalized effort [N, N m] (latest wins).

        Args:
            effort: (6,) effort along AXIS_NAMES, base frame; a scalar is not accepted.
            ttl_s: time-to-live [s]; default ``limits.command_ttl_s``.

        Returns:
            ``CommandAck``; non-finite or mis-shaped commands are rejected and counted (the previous
            command keeps ageing toward zero), never coerced to zero.
        """
        self.counters["commands"] += 1
        try:
            arr = np.array(effort, dtype=np.float64)
        except (TypeError, ValueError):
            return self._reject("effort is not numeric")
        if arr.shape != (N_AXES,):
            return self._reject(f"effort must have shape ({N_AXES},), got {arr.shape}")
        ttl = self.limits.command_ttl_s if ttl_s is None else ttl_s
        # math.isfinite per entry: a third of np.isfinite(...).all() on six values
        if not (all(map(math.isfinite, arr.tolist())) and math.isfinite(ttl) and ttl > 0):
            return self._reject("non-finite effort or ttl")
        self._nan_run = 0
        self._mailbox = (arr, self._clock(), ttl)
        return CommandAck(True)

    def _reject(self, reason: str) -> CommandAck:
        self.counters["nan_rejected"] += 1
        self._nan_run += 1
        if self._nan_run >= self.limits.nan_fault_after and self._state is DeviceState.ENABLED:
            self._fault(FaultCause.NAN_INPUT, f"{self._nan_run} consecutive rejected commands ({reason})")
        return CommandAck(False, reason)

    # ----------------------------------------------------------------------------- servo tick
    def tick(self) -> Sample:
        """One servo cycle: safety chain, ``backend.write``, ``backend.read``, sample checks.

        Returns:
            The new sample (also in ``self.sample``).
        """
        if self._state is DeviceState.DISCONNECTED:
            raise DeviceError("tick(): device is not open")
        now = self._clock()
        lim = self.limits
        flags = 0
        # 1-2. e-stop, device and link faults
        if self._estop and not self._cause & _ESTOP:
            self._fault(FaultCause.ESTOP, "estop() called")
            try:
                self.backend.estop()
            except Exception:  # noqa: BLE001 -- the host side is already at zero
                pass
        cause, msg = self.backend.fault()
        if cause:
            self._fault(cause, msg)
        out = self._out
        if self._state is DeviceState.ENABLED:
            # 3. command time-to-live
            box = self._mailbox
            if box is None:
                target = _ZERO6
            else:
                cmd, t_issue, ttl = box
                age = now - t_issue
                if age <= ttl:
                    target = cmd
                else:
                    flags |= _STALE
                    late = age - ttl
                    target = cmd * (1.0 - late / lim.stale_decay_s) if late < lim.stale_decay_s else _ZERO6
                    if late > lim.stale_fault_after_s:
                        if not self.sample.valid:
                            # the host had nothing valid to command from: the device's samples
                            # stopped or went stale, which is the link's fault, not the host's
                            self._fault(FaultCause.LINK_DOWN,
                                        f"no valid sample from the device for the last {age * 1e3:.1f} ms, so no "
                                        f"fresh command (ttl {ttl * 1e3:.1f} ms); link {self.backend.link_state().value}")
                        else:
                            self._fault(FaultCause.COMMAND_TIMEOUT,
                                        f"no fresh command for {age * 1e3:.1f} ms (ttl {ttl * 1e3:.1f} ms)")
            s = self._last_valid
            if self._state is DeviceState.ENABLED and s is not None and self.sample.valid:
                # 4. soft workspace walls
                x = s.joint_pos
                # inside every wall? (plain floats: four numpy calls cost more than six comparisons;
                # a NaN position cannot get here, the sample would be invalid)
                x0, x1, x2, x3, x4, x5 = x.tolist()
                l0, l1, l2, l3, l4, l5 = self._wall_lo_l
                h0, h1, h2, h3, h4, h5 = self._wall_hi_l
                if not (l0 <= x0 <= h0 and l1 <= x1 <= h1 and l2 <= x2 <= h2 and l3 <= x3 <= h3 and l4 <= x4 <= h4
                        and l5 <= x5 <= h5):
                    flags |= _WALL
                    over = x - self._wall_hi
                    under = self._wall_lo - x
                    v = s.joint_vel
                    pen = np.maximum(over, 0.0) - np.maximum(under, 0.0)  # signed penetration
                    outward = (pen * v) > 0.0
                    target = target - lim.wall_stiffness * pen - lim.wall_damping * v * outward
            elif self._state is DeviceState.ENABLED:
                target = _ZERO6  # no trustworthy position: no force
            if self._state is DeviceState.ENABLED:
                # 5-7 in plain floats: ~15 numpy calls on 3-vectors cost more than the arithmetic
                tl = target.tolist()
                ol = out.tolist()
                fl, cf = _clamp3(tl[0], tl[1], tl[2], self._lim_f, self.max_force_n)
                tq, ct = _clamp3(tl[3], tl[4], tl[5], self._lim_t, self.max_torque_n_m)
                if cf or ct:
                    flags |= _CLAMP
                # 6. rate of change
                fl, sf = _slew3(ol[0], ol[1], ol[2], fl, self._force_step)
                tq, st = _slew3(ol[3], ol[4], ol[5], tq, self._torque_step)
                if sf or st:
                    flags |= _SLEW
                # 7. ramp-in (applied to what is written; the slew state stays unramped)
                ramp = 1.0 if lim.ramp_in_s == 0.0 else min(1.0, (now - self._t_enable) / lim.ramp_in_s)
                self._ramp = ramp
                out[:] = fl + tq
                if ramp < 1.0:
                    flags |= _RAMP
                    written = out * ramp
                else:
                    written = out
        if self._state is not DeviceState.ENABLED:
            # 8. gate: DISABLED or FAULT -> exactly zero
            out[:] = 0.0
            self._ramp = 0.0
            written = _ZERO6
            flags |= _GATED
        self.backend.write(written)
        self.last_written[:] = written
        wl = written.tolist()
        fn = math.sqrt(wl[0] * wl[0] + wl[1] * wl[1] + wl[2] * wl[2])
        tn = math.sqrt(wl[3] * wl[3] + wl[4] * wl[4] + wl[5] * wl[5])
        if fn > self.max_force_applied_n:
            self.max_force_applied_n = fn
        if tn > self.max_torque_applied_n_m:
            self.max_torque_applied_n_m = tn
        # sample checks
        sample = self.backend.read()
        self._ticks += 1
        c = self.counters
        c["ticks"] += 1
        if sample.valid:
            pl = sample.joint_pos.tolist()
            vl = sample.joint_vel.tolist()
            total = sum(pl) + sum(vl)  # NaN or Inf anywhere makes it non-finite
            if total - total != 0.0:
                sample = invalid_sample(sample.t_host_s, sample.seq)
        if sample.valid and lim.plausibility_checks:
            why = self._implausible(sample, pl, vl)
            if why:
                self._fault(FaultCause.IMPLAUSIBLE, why)
        if sample.valid:
            self._invalid_run = 0
            self._last_valid = sample
            vmax = self._vel_limit
            for i in range(6):
                if abs(vl[i]) > vmax[i]:
                    self._fault(FaultCause.VELOCITY, f"axis {i} at {abs(vl[i]):.3g} > limit {vmax[i]:.3g}")
                    break
        else:
            c["invalid_samples"] += 1
            self._invalid_run += 1
            if self._invalid_run >= lim.invalid_sample_fault_after and self._state is DeviceState.ENABLED:
                self._fault(FaultCause.INVALID_SAMPLE, f"{self._invalid_run} consecutive invalid samples")
        if flags & _STALE:
            c["stale_ticks"] += 1
        if flags & _WALL:
            c["wall_ticks"] += 1
        if flags & _CLAMP:
            c["clamp_ticks"] += 1
        if flags & _SLEW:
            c["slew_ticks"] += 1
        self._flags = flags
        self.sample = sample
        return sample

    def _implausible(self, s: Sample, pl: list, vl: list) -> str:
        """Why sample ``s`` (positions ``pl``, velocities ``vl`` as lists) cannot be true ("" when
        plausible): a position beyond the workspace plus ``position_tolerance``, device time
        running backwards, or (while ENABLED, against the previous sample) a jump the reported
        velocities cannot explain."""
        lo, hi = self._pos_lo, self._pos_hi
        for i in range(6):
            if not lo[i] <= pl[i] <= hi[i]:
                return (f"axis {i} reported at {pl[i]:.6g}, outside the workspace "
                        f"[{lo[i]:.4g}, {hi[i]:.4g}] (tolerance included)")
        if self._state is not DeviceState.ENABLED:
            self._plaus_prev = None
            return ""
        last = self._plaus_prev
        self._plaus_prev = (s, pl, vl)
        if last is None:
            return ""
        prev, ppl, pvl = last
        if prev.seq == s.seq and prev.t_device_s == s.t_device_s:
            return ""
        dt = s.t_device_s - prev.t_device_s
        if dt < 0.0:
            return f"device time went backwards: {prev.t_device_s:.6f} s -> {s.t_device_s:.6f} s"
        if not math.isfinite(dt):
            dt = self.period_s
        dt = min(dt, 1.0)
        tol = self._jump_tol
        # zip instead of indexing: the check runs every tick
        for i, (p, pp, v, pv, t) in enumerate(zip(pl, ppl, vl, pvl, tol)):
            va, pva = abs(v), abs(pv)
            allowed = 1.5 * (pva if pva > va else va) * dt + t
            if abs(p - pp) > allowed:
                return (f"axis {i} jumped {p - pp:+.6g} in {dt * 1e3:.3g} ms; the reported velocity "
                        f"allows at most {allowed:.3g}")
        return ""

    # ----------------------------------------------------------------------------- introspection
    @property
    def state(self) -> DeviceState:
        """Current lifecycle state."""
        return self._state

    @property
    def applied(self) -> np.ndarray:
        """(6,) effort written on the last tick before ramp-in [N, N m] (a copy)."""
        return self._out.copy()

    def status(self) -> DeviceStatus:
        """Lifecycle state, latched cause, link health, ramp and last governor flags."""
        return DeviceStatus(
            state=self._state, cause=self._cause, link=self.backend.link_state(), message=self._message,
            ramp=self._ramp, governor_flags=int(self._flags),
        )

    def fault_summary(self) -> str:
        """One line: the state, the latched causes in words and the first fault's message, e.g.
        ``"FAULT: LINK_DOWN: the network link to the device is down -- udp://...: no valid STATE for 120 ms"``."""
        if self._state is not DeviceState.FAULT:
            return f"{self._state.value.upper()}: no fault"
        line = f"FAULT: {describe_cause(self._cause)}"
        return f"{line} -- {self._message}" if self._message else line

    def stats(self) -> dict:
        """Safety counters plus the backend's own statistics (link counters for UDP)."""
        out = dict(self.counters)
        out["state"] = self._state.value
        out["cause"] = str(self._cause) if self._cause else "none"
        out["max_force_applied_n"] = self.max_force_applied_n
        out["max_torque_applied_n_m"] = self.max_torque_applied_n_m
        out.update(self.backend.stats())
        return out
