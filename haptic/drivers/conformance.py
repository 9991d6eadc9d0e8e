"""Driver conformance suite: the contract every backend must meet under ``SafeDevice``.

Run it on any backend, without pytest::

    python -m haptic.drivers.conformance sim://
    python -m haptic.drivers.conformance udp://127.0.0.1:7700      # a running device-emulator

(a free-running UDP device is ticked once per STATE it streams) or from Python with
``run_conformance(factory)``, where ``factory()`` returns a new, unopened
``DeviceBackend`` for the device under test. tests/test_conformance.py runs it on the simulated
and the UDP device in CI; on a real device run it on the bench with the handle free to move along
the tested axis (about 0.3 m of travel, at most a few newtons).

Checks (each opens a fresh device):

``zero_force_on_connect``
    After ``open()`` the state is DISABLED and every tick writes exactly zero, also after
    ``enable()`` with no command.
``nan_rejected``
    A NaN or Inf command is rejected (``CommandAck.accepted`` False), what is written stays finite;
    ``nan_fault_after`` consecutive rejections latch FAULT(NAN_INPUT) with zero output.
``clamp_keeps_direction``
    An over-limit force command is scaled to the force limit with cosine similarity 1.
``stale_command_decays``
    A command that is not renewed is applied for its TTL, decays to exactly zero within
    ``stale_decay_s`` after it, and FAULT(COMMAND_TIMEOUT) latches after ``stale_fault_after_s``.
``estop_latency``
    ``estop()`` makes the very next tick write zero and latches FAULT(ESTOP); ``clear_fault()``
    then works and the device can be enabled again.
``units_and_frames``
    0.1 N of operator force into the reference model 20/(s+8) (``controllers.law.KernelLaw.compensator``,
    the force-law kernel's compensator, with the robust design) moves the handle at 0.25 m/s along +axis within 2 %, and
    -0.1 N at -0.25 m/s: SI units, sign convention and axis order end to end.
``samples_valid_or_nan``
    Every sample seen is either valid with finite joint positions and velocities, or invalid with
    NaN everywhere.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from haptic.drivers.safety import SafeDevice, SafetyLimits
from haptic.drivers.types import DeviceBackend, DeviceError, DeviceState, FaultCause, Sample, describe_cause

__all__ = ["CheckResult", "ConformanceReport", "run_conformance", "CHECKS", "main"]


@dataclass(frozen=True, slots=True)
class CheckResult:
    """Outcome of one check."""

    name: str
    passed: bool
    detail: str
    """What was measured (numbers with units)."""


@dataclass(slots=True)
class ConformanceReport:
    """All check results for one device."""

    device: str
    results: list[CheckResult] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """True when every check passed."""
        return all(r.passed for r in self.results)

    def format(self) -> str:
        """One line per check."""
        lines = [f"conformance of {self.device}:"]
        for r in self.results:
            lines.append(f"  [{'PASS' if r.passed else 'FAIL'}] {r.name}: {r.detail}")
        lines.append("  all passed" if self.passed else "  FAILED")
        return "\n".join(lines)


class _Seen:
    """Collects every sample the suite reads, for ``samples_valid_or_nan``."""

    def __init__(self) -> None:
        self.bad: list[str] = []
        self.n = 0

    def check(self, s: Sample) -> Sample:
        self.n += 1
        arrays = (s.joint_pos, s.joint_vel)  # wrenches may be NaN when the device does not measure them
        if s.valid:
            if not all(np.isfinite(a).all() for a in arrays):
                self.bad.append(f"valid sample {s.seq} has non-finite values")
        elif not all(np.isnan(a).all() for a in arrays + (s.wrench_measured, s.wrench_applied)):
            self.bad.append(f"invalid sample {s.seq} has non-NaN values")
        return s


def _written(dev: SafeDevice) -> np.ndarray:
    """What the last tick wrote to the backend (after ramp-in)."""
    return dev.last_written.copy()


def _device(factory, limits: SafetyLimits) -> SafeDevice:
    backend = factory()
    dev = SafeDevice(backend, limits)
    dev.open()
    if hasattr(backend, "wait_for_new") and not getattr(backend, "lockstep", True):
        # A free-running network device: tick once per device sample, in order, so one tick is one
        # device period (the suite is not paced by a wall-clock loop).
        backend.wait_for_new = True
        dev._clock = dev._lockstep_clock
    try:
        dev.backend.reset()
    except DeviceError:
        pass  # a real device cannot be reset: it starts where it is
    if dev.backend.fault()[0]:
        # device latches outlive sessions (protocol 2): a previous check may have left the watchdog
        # latched; each check starts from a device whose latches were cleared on purpose
        dev.backend.clear()
    return dev


def _enable_ramped(dev: SafeDevice, seen: "_Seen") -> None:
    """Enable and run the ramp-in with zero command, so checks see full authority."""
    dev.enable()
    zero = np.zeros(6)
    for _ in range(int(math.ceil(dev.limits.ramp_in_s / dev.period_s)) + 1):
        dev.command(zero)
        _tick(dev, seen)


def _tick(dev: SafeDevice, seen: _Seen, n: int = 1) -> Sample:
    s = dev.sample
    for _ in range(n):
        s = seen.check(dev.tick())
    return s


def _check_zero_on_connect(factory, limits, seen, axis) -> CheckResult:
    dev = _device(factory, limits)
    try:
        if dev.state is not DeviceState.DISABLED:
            return CheckResult("zero_force_on_connect", False, f"state after open is {dev.state.value}")
        worst = 0.0
        for _ in range(20):
            _tick(dev, seen)
            worst = max(worst, float(np.abs(_written(dev)).max()))
        dev.enable()
        for _ in range(20):
            _tick(dev, seen)
            worst = max(worst, float(np.abs(_written(dev)).max()))
        return CheckResult("zero_force_on_connect", worst == 0.0,
                           f"max |written effort| over 20 disabled + 20 enabled ticks without command = {worst:g}")
    finally:
        dev.close()


def _check_nan(factory, limits, seen, axis) -> CheckResult:
    dev = _device(factory, limits)
    try:
        _enable_ramped(dev, seen)
        e = np.zeros(6)
        e[axis] = 0.5
        dev.command(e)
        _tick(dev, seen, 5)
        acks = []
        for bad in (math.nan, math.inf, -math.inf):
            b = e.copy()
            b[axis] = bad
            acks.append(dev.command(b))
            _tick(dev, seen)
            if not np.isfinite(_written(dev)).all():
                return CheckResult("nan_rejected", False, f"non-finite effort written after {bad} command")
        rejected = not any(a.accepted for a in acks)
        st = dev.status()
        faulted = st.state is DeviceState.FAULT and bool(st.cause & FaultCause.NAN_INPUT)
        _tick(dev, seen)
        zero = float(np.abs(_written(dev)).max()) == 0.0
        ok = rejected and faulted and zero
        return CheckResult("nan_rejected", ok, f"NaN/+Inf/-Inf rejected={rejected}; after "
                           f"{limits.nan_fault_after} rejections FAULT(NAN_INPUT)={faulted}, output zero={zero}")
    finally:
        dev.close()


def _check_clamp(factory, limits, seen, axis) -> CheckResult:
    lim = limits.replace(max_force_n=2.0)
    dev = _device(factory, lim)
    try:
        _enable_ramped(dev, seen)
        cmd = np.zeros(6)
        cmd[:3] = (30.0, -20.0, 10.0)
        worst_cos, worst_norm = 1.0, 0.0
        for _ in range(6):
            dev.command(cmd)
            _tick(dev, seen)
            w = _written(dev)[:3]
            n = float(np.linalg.norm(w))
            worst_norm = max(worst_norm, n)
            if n > 0:
                worst_cos = min(worst_cos, float(np.dot(w, cmd[:3]) / (n * np.linalg.norm(cmd[:3]))))
        ok = worst_cos > 1.0 - 1e-9 and worst_norm <= 2.0 + 1e-9 and worst_norm > 1.9
        return CheckResult("clamp_keeps_direction", ok,
                           f"command |F| = {np.linalg.norm(cmd[:3]):.1f} N -> written |F| max {worst_norm:.4f} N "
                           f"(limit 2 N), min cosine similarity {worst_cos:.12f}")
    finally:
        dev.close()


def _check_stale(factory, limits, seen, axis) -> CheckResult:
    dev = _device(factory, limits)
    try:
        _enable_ramped(dev, seen)
        e = np.zeros(6)
        e[axis] = 0.3
        ttl = 0.010
        dev.command(e, ttl_s=ttl)
        t0 = dev.now_s()
        log = []
        deadline = ttl + limits.stale_fault_after_s + 0.05
        while dev.now_s() - t0 < deadline:
            _tick(dev, seen)
            log.append((dev.now_s() - t0, abs(float(_written(dev)[axis])), dev.state))
            if dev.state is DeviceState.FAULT:
                break
        fresh = [f for t, f, s in log if t <= ttl - 2 * dev.period_s]
        after = [f for t, f, s in log if t >= ttl + limits.stale_decay_s + dev.period_s]
        t_fault = next((t for t, f, s in log if s is DeviceState.FAULT), math.nan)
        held = bool(fresh) and min(fresh) > 0.0
        decayed = bool(after) and max(after) == 0.0
        cause = dev.status().cause
        faulted = bool(cause & FaultCause.COMMAND_TIMEOUT) and t_fault <= ttl + limits.stale_fault_after_s + 3 * dev.period_s
        ok = held and decayed and faulted
        return CheckResult("stale_command_decays", ok,
                           f"ttl {ttl * 1e3:g} ms: applied while fresh={held}; exactly 0 from "
                           f"{(ttl + limits.stale_decay_s) * 1e3:g} ms={decayed}; FAULT(COMMAND_TIMEOUT) at "
                           f"{t_fault * 1e3:.1f} ms (limit {(ttl + limits.stale_fault_after_s) * 1e3:g} ms)")
    finally:
        dev.close()


def _check_estop(factory, limits, seen, axis) -> CheckResult:
    dev = _device(factory, limits)
    try:
        _enable_ramped(dev, seen)
        e = np.zeros(6)
        e[axis] = 0.3
        for _ in range(5):
            dev.command(e)
            _tick(dev, seen)
        before = abs(float(_written(dev)[axis]))
        t_call = time.perf_counter()
        dev.estop()
        dev.command(e)  # a command after the e-stop must not revive the force
        ticks = 0
        while ticks < 10:
            _tick(dev, seen)
            ticks += 1
            if float(np.abs(_written(dev)).max()) == 0.0:
                break
        latency_s = time.perf_counter() - t_call
        st = dev.status()
        latched = st.state is DeviceState.FAULT and bool(st.cause & FaultCause.ESTOP)
        cleared = dev.clear_fault()
        dev.enable()
        re_enabled = dev.state is DeviceState.ENABLED
        ok = before > 0.0 and ticks == 1 and latched and cleared and re_enabled
        return CheckResult("estop_latency", ok,
                           f"zero after {ticks} tick(s) ({latency_s * 1e3:.3f} ms wall), FAULT(ESTOP) latched={latched}, "
                           f"clear_fault={cleared}, re-enable={re_enabled}")
    finally:
        dev.close()


def _check_units(factory, limits, seen, axis, duration_s: float = 1.6) -> CheckResult:
    from controllers.law import KernelLaw
    from haptic.kernels import law_step
    from haptic.params import REFERENCE_ROTATION, REFERENCE_TRANSLATION, ROBUST_COMPENSATOR

    ref = REFERENCE_TRANSLATION if axis < 3 else REFERENCE_ROTATION
    out = []
    for amp in (0.1, -0.1):
        dev = _device(factory, limits)
        try:
            _enable_ramped(dev, seen)
            dt = dev.period_s
            ctrl = KernelLaw.compensator(ROBUST_COMPENSATOR, ref, dt, step=law_step)
            e = np.zeros(6)
            n = int(round(duration_s / dt))
            tail = int(round(0.25 / dt))
            v_axis = np.empty(tail)
            v_other = np.empty(tail)
            s = dev.sample
            for k in range(n):
                e[axis] = ctrl.step_compensator(amp, float(s.joint_pos[axis]))[0]
                dev.command(e)
                s = _tick(dev, seen)
                if k >= n - tail:
                    v = s.joint_vel
                    v_axis[k - (n - tail)] = v[axis]
                    v_other[k - (n - tail)] = float(np.max(np.abs(np.delete(v[:3] if axis < 3 else v[3:], axis % 3))))
            out.append((amp, float(np.mean(v_axis)), float(np.max(v_other)), dev.status()))
        finally:
            dev.close()
    ideal = 0.1 * ref.dc_gain_m_per_s_per_n
    ok = True
    parts = []
    for amp, v, other, st in out:
        target = math.copysign(ideal, amp)
        err = (v - target) / ideal
        ok &= abs(err) <= 0.02 and other <= 0.01 * ideal and st.state is DeviceState.ENABLED
        parts.append(f"F_in {amp:+g} N -> v {v:+.5f} (target {target:+.3f}, {100 * err:+.2f} %), "
                     f"other axes <= {other:.2e}")
        if st.state is not DeviceState.ENABLED:  # say why, so a failure is not a bare number
            parts[-1] += f" [device {st.state.value}: {describe_cause(st.cause)} -- {st.message}]"
    return CheckResult("units_and_frames", ok, "; ".join(parts))


CHECKS: dict[str, Callable] = {
    "zero_force_on_connect": _check_zero_on_connect,
    "nan_rejected": _check_nan,
    "clamp_keeps_direction": _check_clamp,
    "stale_command_decays": _check_stale,
    "estop_latency": _check_estop,
    "units_and_frames": _check_units,
}
"""Check name -> function ``(factory, limits, seen, axis) -> CheckResult``."""


def run_conformance(factory: Callable[[], DeviceBackend], *, name: str = "device", axis: int = 0,
                    limits: SafetyLimits | None = None, only: list[str] | None = None) -> ConformanceReport:
    """Run the suite.

    Args:
        factory: returns a new, unopened backend of the device under test (called once per check).
        name: label for the report.
        axis: axis the motion checks use (0 = x).
        limits: safety limits (default: ``SafetyLimits(ramp_in_s=0.05)`` to keep the suite short).
        only: run just these checks (names from ``CHECKS``).

    Returns:
        The report; ``report.passed`` tells the verdict. Exceptions inside a check are reported as
        a failure of that check, never raised.
    """
    limits = limits or SafetyLimits(ramp_in_s=0.05)
    report = ConformanceReport(name)
    seen = _Seen()
    for cname, fn in CHECKS.items():
        if only and cname not in only:
            continue
        try:
            report.results.append(fn(factory, limits, seen, axis))
        except Exception as exc:  # noqa: BLE001 -- a crashing driver fails its check, loudly
            report.results.append(CheckResult(cname, False, f"raised {type(exc).__name__}: {exc}"))
    report.results.append(CheckResult("samples_valid_or_nan", not seen.bad,
                                      f"{seen.n} samples checked" + (f"; {seen.bad[:3]}" if seen.bad else "")))
    return report


def main(argv: list[str] | None = None) -> int:
    """``python -m haptic.drivers.conformance URL [--axis x]``: print the report, exit 1 on failure."""
    import argparse

    from haptic.drivers.url import backend_from_url
    from haptic.params import AXIS_NAMES

    p = argparse.ArgumentParser(prog="python -m haptic.drivers.conformance", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("url", help="sim://, udp://host:port, ...")
    p.add_argument("--axis", default="x", choices=AXIS_NAMES)
    args = p.parse_args(argv)
    report = run_conformance(lambda: backend_from_url(args.url), name=args.url, axis=AXIS_NAMES.index(args.axis))
    print(report.format())
    return 0 if report.passed else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
