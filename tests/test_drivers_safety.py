"""Safety layer (haptic.drivers.safety) on a tiny fake backend: every rule of the fixed order."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic.drivers import (
    DeviceBackend,
    DeviceError,
    DeviceSpec,
    DeviceState,
    FaultCause,
    Flag,
    Pacing,
    SafeDevice,
    SafetyLimits,
    Sample,
    clamp_keep_direction,
    invalid_sample,
)

DT = 4e-4


class FakeBackend(DeviceBackend):
    """Unit masses on six free axes, lockstep; records every write."""

    def __init__(self, *, pos=None, vel=None, broken_after: int | None = None) -> None:
        self.spec = DeviceSpec(name="fake", driver="fake", pacing=Pacing.LOCKSTEP,
                               effort_limit=[10.0] * 3 + [1.0] * 3, max_force_n=10.0, max_torque_n_m=1.0)
        self.pos = np.zeros(6) if pos is None else np.asarray(pos, float).copy()
        self.vel = np.zeros(6) if vel is None else np.asarray(vel, float).copy()
        self.writes: list[np.ndarray] = []
        self.powered = False
        self.opened = False
        self.fault_cause = FaultCause.NONE
        self.broken_after = broken_after
        self.n = 0

    def open(self):
        self.opened = True

    def close(self):
        self.opened = False

    def enable(self):
        self.powered = True

    def disable(self):
        self.powered = False

    def write(self, effort):
        e = np.array(effort, dtype=float)
        self.writes.append(e)
        if self.powered:
            self.vel += e * DT
        self.pos += self.vel * DT

    def read(self):
        self.n += 1
        if self.broken_after is not None and self.n > self.broken_after:
            return invalid_sample(self.n * DT, self.n)
        return Sample(self.n, self.n * DT, self.n * DT, True, self.pos.copy(), self.vel.copy(),
                      np.full(6, np.nan), self.writes[-1] if self.writes else np.zeros(6))

    def fault(self):
        return self.fault_cause, "fake fault" if self.fault_cause else ""


def make(limits=None, **kw) -> tuple[SafeDevice, FakeBackend]:
    be = FakeBackend(**kw)
    dev = SafeDevice(be, limits or SafetyLimits(ramp_in_s=0.0))
    dev.open()
    dev.tick()  # the first sample: without one the safety layer outputs zero
    be.writes.clear()
    return dev, be


def fx(v: float) -> np.ndarray:
    e = np.zeros(6)
    e[0] = v
    return e


def test_open_is_disabled_and_writes_zero_until_enabled():
    dev, be = make()
    assert dev.state is DeviceState.DISABLED
    dev.command(fx(5.0))
    for _ in range(10):
        dev.tick()
    assert all(np.all(w == 0) for w in be.writes)
    dev.enable()
    for _ in range(10):
        dev.tick()
    assert all(np.all(w == 0) for w in be.writes), "enable() clears the mailbox: no jump on enable"
    dev.command(fx(1.0))
    dev.tick()
    assert be.writes[-1][0] == pytest.approx(1.0)


def test_tick_requires_open_and_enable_refuses_latched_fault():
    be = FakeBackend()
    dev = SafeDevice(be)
    with pytest.raises(DeviceError):
        dev.tick()
    dev.open()
    dev.enable()
    dev.estop()
    dev.tick()
    dev.disable()
    with pytest.raises(DeviceError, match="fault latched"):
        dev.enable()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_rejected_before_limiters_and_faults_after_n(bad):
    dev, be = make()
    dev.enable()
    dev.command(fx(2.0))
    dev.tick()
    ack = dev.command(fx(bad))
    assert not ack.accepted and ack.reason
    dev.tick()
    assert be.writes[-1][0] == pytest.approx(2.0), "previous command keeps ageing, not replaced by zero or NaN"
    for _ in range(dev.limits.nan_fault_after):
        dev.command(fx(bad))
    dev.tick()
    st = dev.status()
    assert st.state is DeviceState.FAULT and st.cause & FaultCause.NAN_INPUT
    assert np.all(be.writes[-1] == 0)


def test_misshaped_command_rejected():
    dev, _ = make()
    assert not dev.command([1.0, 2.0]).accepted
    assert not dev.command("abc").accepted
    assert not dev.command(fx(1.0), ttl_s=math.nan).accepted


vec3 = st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=3, max_size=3)


@given(vec3, st.lists(st.floats(0.01, 100.0), min_size=3, max_size=3), st.floats(0.01, 100.0))
@settings(max_examples=300, deadline=None)
def test_clamp_never_exceeds_and_keeps_direction(v, axis_limit, norm_limit):
    v = np.array(v)
    lim = np.array(axis_limit)
    out, _ = clamp_keep_direction(v, lim, norm_limit)
    assert np.all(np.abs(out) <= lim * (1 + 1e-9))
    assert np.linalg.norm(out) <= norm_limit * (1 + 1e-9)
    n_in, n_out = np.linalg.norm(v), np.linalg.norm(out)
    if n_in > 1e-9 and n_out > 0:
        assert np.dot(v, out) / (n_in * n_out) == pytest.approx(1.0, abs=1e-9)


@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=6, max_size=6))
@settings(max_examples=150, deadline=None)
def test_written_effort_always_within_limits_and_rate(cmd):
    dev, be = make(SafetyLimits(ramp_in_s=0.0))
    dev.enable()
    prev = np.zeros(6)
    for _ in range(4):
        dev.command(cmd)
        dev.tick()
        w = be.writes[-1]
        assert np.linalg.norm(w[:3]) <= 10.0 + 1e-9 and np.linalg.norm(w[3:]) <= 1.0 + 1e-9
        assert np.linalg.norm(w[:3] - prev[:3]) <= dev.limits.max_force_rate_n_per_s * DT + 1e-9
        assert np.linalg.norm(w[3:] - prev[3:]) <= dev.limits.max_torque_rate_n_m_per_s * DT + 1e-9
        prev = w


def test_rate_limit_flags_and_reaches_target():
    dev, be = make()
    dev.enable()
    step = dev.limits.max_force_rate_n_per_s * DT
    for k in range(1, 4):
        dev.command(fx(10.0))
        dev.tick()
        assert be.writes[-1][0] == pytest.approx(min(10.0, k * step))
        assert bool(dev.status().governor_flags & Flag.SLEW) == (k * step < 10.0)


def test_ramp_in_after_enable():
    dev, be = make(SafetyLimits(ramp_in_s=0.01))
    dev.enable()
    out = []
    for _ in range(40):
        dev.command(fx(1.0))
        dev.tick()
        out.append(be.writes[-1][0])
    assert out[0] < 0.1 and np.all(np.diff(out[:20]) >= -1e-12)
    assert out[-1] == pytest.approx(1.0)
    ramp_ticks = int(0.01 / DT)
    assert out[ramp_ticks + 2] == pytest.approx(1.0)


def test_stale_command_decays_to_exact_zero_then_faults():
    lim = SafetyLimits(ramp_in_s=0.0, command_ttl_s=0.004, stale_decay_s=0.002, stale_fault_after_s=0.01)
    dev, be = make(lim)
    dev.enable()
    dev.command(fx(1.0))
    t0 = dev.now_s()
    log = []
    for _ in range(60):
        t = dev.now_s() - t0  # the clock the tick's safety chain sees
        dev.tick()
        log.append((t, be.writes[-1][0], dev.state))
    fresh = [f for t, f, s in log if t <= 0.004 - DT]
    decaying = [f for t, f, s in log if 0.004 < t < 0.006]
    gone = [f for t, f, s in log if t >= 0.006 + DT]
    assert min(fresh) == pytest.approx(1.0)
    assert all(0.0 <= f < 1.0 for f in decaying) and np.all(np.diff(decaying) <= 0)
    assert max(gone) == 0.0
    t_fault = next(t for t, f, s in log if s is DeviceState.FAULT)
    assert 0.014 <= t_fault <= 0.014 + 3 * DT
    assert dev.status().cause & FaultCause.COMMAND_TIMEOUT


def test_soft_wall_pushes_back_inside_margin():
    dev, be = make(pos=[0.39, 0, 0, 0, 0, 0])
    dev.enable()
    dev.command(np.zeros(6))
    dev.tick()
    w = be.writes[-1]
    assert w[0] < 0.0, "pushed back toward the workspace"
    assert dev.status().governor_flags & Flag.WALL


def test_velocity_trip_latches_and_clear_requires_cause_gone():
    dev, be = make()
    dev.enable()
    be.vel[0] = 3.0
    dev.command(fx(1.0))
    dev.tick()
    st = dev.status()
    assert st.state is DeviceState.FAULT and st.cause & FaultCause.VELOCITY and "axis 0" in st.message
    dev.tick()
    assert np.all(be.writes[-1] == 0)
    assert not dev.clear_fault(), "still too fast"
    be.vel[:] = 0.0
    dev.tick()
    assert dev.clear_fault() and dev.state is DeviceState.DISABLED


def test_backend_fault_latches_until_gone():
    dev, be = make()
    dev.enable()
    be.fault_cause = FaultCause.LINK_DOWN
    dev.command(fx(1.0))
    dev.tick()
    assert dev.status().cause & FaultCause.LINK_DOWN and np.all(be.writes[-1] == 0)
    assert not be.powered, "a fault powers the backend off"
    assert not dev.clear_fault()
    be.fault_cause = FaultCause.NONE
    assert dev.clear_fault()


def test_estop_from_another_thread_zeroes_next_tick():
    dev, be = make()
    dev.enable()
    for _ in range(3):
        dev.command(fx(1.0))
        dev.tick()
    assert be.writes[-1][0] > 0
    t = threading.Thread(target=dev.estop)
    t.start()
    t.join()
    dev.command(fx(1.0))
    dev.tick()
    assert np.all(be.writes[-1] == 0)
    assert dev.status().cause & FaultCause.ESTOP
    assert dev.clear_fault()
    dev.enable()
    dev.command(fx(1.0))
    dev.tick()
    assert be.writes[-1][0] > 0


def test_invalid_samples_are_nan_and_fault_after_n():
    dev, be = make(broken_after=2)
    dev.enable()
    for _ in range(dev.limits.invalid_sample_fault_after + 3):
        dev.command(fx(1.0))
        s = dev.tick()
    assert not s.valid and np.isnan(s.joint_pos).all() and np.isnan(s.wrench_measured).all()
    assert dev.status().cause & FaultCause.INVALID_SAMPLE
    assert np.all(be.writes[-1] == 0)


def test_no_force_before_the_first_sample():
    be = FakeBackend()
    dev = SafeDevice(be, SafetyLimits(ramp_in_s=0.0))
    dev.open()
    dev.enable()
    dev.command(fx(1.0))
    dev.tick()
    assert np.all(be.writes[-1] == 0)
    dev.command(fx(1.0))
    dev.tick()
    assert be.writes[-1][0] == pytest.approx(1.0)


def test_nonfinite_valid_sample_is_replaced_by_invalid():
    dev, be = make()
    be.pos[0] = math.nan
    s = dev.tick()
    assert not s.valid and np.isnan(s.joint_vel).all()


def test_close_zeroes_and_is_idempotent():
    dev, be = make()
    dev.enable()
    dev.command(fx(1.0))
    dev.tick()
    dev.close()
    dev.close()
    assert not be.opened and not be.powered and dev.state is DeviceState.DISCONNECTED


def test_limits_validation_names_the_value():
    with pytest.raises(ValueError, match="command_ttl_s"):
        SafetyLimits(command_ttl_s=-1.0)
    with pytest.raises(ValueError, match="velocity_limit"):
        SafetyLimits(velocity_limit=[1.0, 2.0])
    with pytest.raises(ValueError, match="stale_fault_after_s"):
        SafetyLimits(stale_decay_s=0.1, stale_fault_after_s=0.01)
    with pytest.raises(ValueError, match="workspace_lo"):
        DeviceSpec(name="x", driver="x", workspace_lo=[1.0] * 6, workspace_hi=[0.0] * 6)


def test_quaternion_of_sample_is_unit_and_identity_at_home():
    s = Sample(0, 0.0, 0.0, True, np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6))
    assert np.allclose(s.quat_wxyz_base_handle, [1, 0, 0, 0])
    s = Sample(0, 0.0, 0.0, True, np.array([0, 0, 0, 0.3, -0.2, 0.9]), np.zeros(6), np.zeros(6), np.zeros(6))
    assert np.linalg.norm(s.quat_wxyz_base_handle) == pytest.approx(1.0)


op = st.one_of(
    st.tuples(st.just("cmd"), st.lists(st.one_of(st.floats(-200, 200), st.just(math.nan), st.just(math.inf)),
                                       min_size=6, max_size=6)),
    st.tuples(st.just("tick"), st.integers(1, 30)),
    st.tuples(st.just("estop"), st.none()),
    st.tuples(st.just("clear_enable"), st.none()),
    st.tuples(st.just("disable"), st.none()),
    st.tuples(st.just("push"), st.floats(-3.0, 3.0)),  # the operator shoves the handle
)


@given(st.lists(op, min_size=1, max_size=40))
@settings(max_examples=120, deadline=None)
def test_any_sequence_of_operations_stays_safe(ops):
    """Whatever the application does, what reaches the backend is finite, within limits and rate,
    and exactly zero whenever the device is not ENABLED."""
    lim = SafetyLimits(ramp_in_s=0.004)
    dev, be = make(lim)
    dev.enable()
    prev = np.zeros(6)
    for name, arg in ops:
        if name == "cmd":
            dev.command(arg)
        elif name == "estop":
            dev.estop()
        elif name == "clear_enable":
            if dev.clear_fault():
                dev.enable()
        elif name == "disable":
            dev.disable()
            prev = np.zeros(6)
        elif name == "push":
            be.vel[0] = arg
        else:
            for _ in range(arg):
                dev.tick()
                w = be.writes[-1]
                assert np.isfinite(w).all()
                assert np.linalg.norm(w[:3]) <= 10.0 + 1e-9 and np.linalg.norm(w[3:]) <= 1.0 + 1e-9
                if dev.state is not DeviceState.ENABLED:
                    assert np.all(w == 0.0)
                elif np.any(prev != 0.0) or np.any(w != 0.0):
                    # slew applies to the unramped output; the ramp only scales it down
                    assert np.linalg.norm(w[:3] - prev[:3]) <= lim.max_force_rate_n_per_s * DT + 10.0 * DT / 0.004 + 1e-9
                prev = w.copy()
