"""The driver contract: device specification, samples, status, fault causes, the backend ABC.

Units and frames (used by every driver, converted inside the backend if the hardware differs):

* SI throughout: m, rad, s, N, N m. Degrees and millimetres only at the CLI edge.
* Axis order ``AXIS_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")`` (haptic.params).
* **Base frame**: fixed to the device base and equal to the world frame of the MuJoCo scene at the
  home pose; the handle frame coincides with it at home. A +x wrench command pushes the handle
  toward +x (CHAI3D's convention: a positive command accelerates the handle along that axis).
* **Wrenches are generalized axis efforts**: ``(6,)`` [N, N, N, N m, N m, N m] along the six joint
  axes in ``AXIS_NAMES`` order. On this Cartesian-stage master the first three are the force on
  the handle in the base frame; the last three are the gimbal joint torques.
* **Measured wrench** is the force/torque the operator applies to the handle (grip sensor), base
  frame; NaN when the device has no sensor -- never the commanded echo.
* An **invalid sample** has ``valid = False`` and every numeric field NaN, never zero (a zero
  position would render forces toward the origin, CHAI3D's failure mode).
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from haptic.device_contract import DeviceConnectionError, DeviceError, DeviceState
from haptic.params import AXIS_NAMES

__all__ = [
    "AXIS_NAMES",
    "N_AXES",
    "AxisKind",
    "Pacing",
    "DeviceState",
    "FaultCause",
    "LinkState",
    "DeviceSpec",
    "Sample",
    "DeviceStatus",
    "CommandAck",
    "DeviceBackend",
    "DeviceError",
    "DeviceConnectionError",
    "invalid_sample",
    "describe_cause",
]

#: Degrees of freedom of every device in this project (translations then rotations).
N_AXES: int = len(AXIS_NAMES)


class AxisKind(enum.Enum):
    """What one axis moves."""

    LINEAR = "linear"
    """Position in m, velocity in m/s, effort in N."""
    ANGULAR = "angular"
    """Position in rad, velocity in rad/s, effort in N m."""


class Pacing(enum.Enum):
    """Who decides when a servo tick happens."""

    LOCKSTEP = "lockstep"
    """The caller steps the device; time is ``ticks * period`` (deterministic, simulation only)."""
    HOST_PACED = "host_paced"
    """The host loop paces the ticks against the wall clock (simulation in real time, serial/UDP)."""
    DEVICE_PACED = "device_paced"
    """``read()`` blocks until the device publishes its next sample (USB sync, lockstep emulator)."""


class FaultCause(enum.IntFlag):
    """Why the force is off (a flag set generalising Force Dimension's FORCEOFFCAUSE)."""

    NONE = 0
    ESTOP = 1 << 0
    """``estop()`` was called (software e-stop) or the hardware e-stop is pressed."""
    VELOCITY = 1 << 1
    """An axis exceeded its velocity trip limit."""
    COMMAND_TIMEOUT = 1 << 2
    """No fresh command for ``ttl + stale_fault_after_s``."""
    NAN_INPUT = 1 << 3
    """Too many consecutive non-finite commands."""
    INVALID_SAMPLE = 1 << 4
    """Too many consecutive invalid (NaN) samples from the backend."""
    LINK_DOWN = 1 << 5
    """The network link to the device is down."""
    DISCONNECT = 1 << 6
    """The backend reported that the device went away."""
    HW_FAULT = 1 << 7
    """The device reported a hardware fault (amplifier, encoder, thermal)."""
    DEVICE_WATCHDOG = 1 << 8
    """The device's own watchdog zeroed the force (no command reached it in time)."""
    IMPLAUSIBLE = 1 << 9
    """The device's samples are physically implausible: a position outside the host's workspace, a
    jump the reported velocity cannot explain, or device time running backwards."""
    PROTOCOL = 1 << 10
    """The device broke the protocol: an epoch change the host did not ask for, a refusal of the
    session, an exhausted sequence space."""
    LATE_STATE = 1 << 11
    """The device's STATEs lag: the round trip of a COMMAND to the STATE answering it stayed above
    the host's bound (``UdpBackend.max_lag_s`` / ``lockstep_max_lag_s``) on several answers in a row."""


_CAUSE_WORDS: dict[int, str] = {
    FaultCause.ESTOP: "the emergency stop was pressed or estop() was called",
    FaultCause.VELOCITY: "an axis moved faster than its velocity trip limit",
    FaultCause.COMMAND_TIMEOUT: "no fresh force command arrived in time",
    FaultCause.NAN_INPUT: "the controller sent non-finite or malformed commands",
    FaultCause.INVALID_SAMPLE: "the device sent no usable samples",
    FaultCause.LINK_DOWN: "the network link to the device is down",
    FaultCause.DISCONNECT: "the device went away or refused the session",
    FaultCause.HW_FAULT: "the device reported a hardware fault",
    FaultCause.DEVICE_WATCHDOG: "the device's own watchdog cut the force (a command expired)",
    FaultCause.IMPLAUSIBLE: "the device reported physically implausible motion",
    FaultCause.PROTOCOL: "the device broke the protocol",
    FaultCause.LATE_STATE: "the device's samples arrive too late to drive force",
}


def describe_cause(cause: FaultCause) -> str:
    """Name the latched fault causes in words, e.g. ``"LINK_DOWN: the network link to the device is down"``.

    Args:
        cause: one cause or several (a flag set); ``NONE`` gives ``"NONE: no fault"``.

    Returns:
        One ``NAME: words`` clause per cause, joined with ``"; "``, in bit order; unknown bits are
        named by their value.
    """
    value = int(cause)
    if value == 0:
        return "NONE: no fault"
    parts = []
    for bit in range(value.bit_length()):
        flag = 1 << bit
        if value & flag:
            if flag in _CAUSE_WORDS:
                parts.append(f"{FaultCause(flag).name}: {_CAUSE_WORDS[flag]}")
            else:
                parts.append(f"0x{flag:x}: unknown fault bit")
    return "; ".join(parts)


class LinkState(enum.Enum):
    """Health of a network link (UDP backend); in-process backends are always UP."""

    UP = "up"
    DEGRADED = "degraded"
    DOWN = "down"


def _axes_array(name: str, value, *, allow_inf: bool = False) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).copy()
    if arr.ndim == 0:
        arr = np.full(N_AXES, float(arr))
    if arr.shape != (N_AXES,):
        raise ValueError(f"{name} must have shape ({N_AXES},), got {arr.shape}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"{name} must be finite, got {arr.tolist()!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, kw_only=True)
class DeviceSpec:
    """What a device is and what it can do (a capability struct, CHAI3D ``cHapticDeviceInfo`` style).

    Arrays are ``(6,)`` in ``AXIS_NAMES`` order; translations in m / N, rotations in rad / N m.
    """

    name: str
    """Model name, e.g. ``"mujoco-master"``."""
    driver: str
    """Driver that produced this spec, e.g. ``"sim"``, ``"udp"``, ``"replay"``."""
    axis_kinds: tuple[AxisKind, ...] = (AxisKind.LINEAR,) * 3 + (AxisKind.ANGULAR,) * 3
    """Kind of each axis."""
    workspace_lo: np.ndarray = field(default_factory=lambda: np.array([-0.4] * 3 + [-math.pi / 3] * 3))
    """Lower joint limit per axis [m or rad] (paper: 800 mm cube, +-60 deg)."""
    workspace_hi: np.ndarray = field(default_factory=lambda: np.array([0.4] * 3 + [math.pi / 3] * 3))
    """Upper joint limit per axis [m or rad]."""
    effort_limit: np.ndarray = field(default_factory=lambda: np.array([60.0] * 3 + [1.0] * 3))
    """Peak actuator effort per axis [N or N m] (the device clips beyond it)."""
    max_force_n: float = 60.0
    """Peak force norm on the handle [N]."""
    max_torque_n_m: float = 1.0
    """Peak torque norm on the handle [N m]."""
    nominal_rate_hz: float = 2500.0
    """Servo rate the device is designed for [Hz] (paper: Ts = 0.4 ms)."""
    max_rate_hz: float = 2500.0
    """Highest servo rate the device supports [Hz]."""
    pacing: Pacing = Pacing.LOCKSTEP
    """Who paces the ticks."""
    base_frame: str = "base = world at home pose; x, y, z as the MuJoCo scene; +command accelerates +axis"
    """Documented base frame."""
    has_force_sensor: bool = True
    """Whether ``Sample.wrench_measured`` is a real measurement (else NaN)."""
    velocity_latency_s: float = 0.0
    """Declared latency of ``Sample.joint_vel`` [s] (0 for simulator ground truth)."""

    def __post_init__(self) -> None:
        if len(self.axis_kinds) != N_AXES:
            raise ValueError(f"axis_kinds must have {N_AXES} entries, got {len(self.axis_kinds)}")
        for name in ("workspace_lo", "workspace_hi", "effort_limit"):
            object.__setattr__(self, name, _axes_array(name, getattr(self, name)))
        if np.any(self.workspace_lo >= self.workspace_hi):
            raise ValueError(f"workspace_lo must be below workspace_hi, got {self.workspace_lo} / {self.workspace_hi}")
        if np.any(self.effort_limit <= 0):
            raise ValueError(f"effort_limit must be > 0, got {self.effort_limit.tolist()}")
        for name in ("max_force_n", "max_torque_n_m", "nominal_rate_hz", "max_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")

    @property
    def period_s(self) -> float:
        """Nominal servo period 1 / nominal_rate_hz [s]."""
        return 1.0 / self.nominal_rate_hz


@dataclass(frozen=True, slots=True)
class Sample:
    """One servo tick of device state, immutable once published.

    If ``valid`` is False every float field is NaN (never zero) and ``seq`` is -1 unless known.
    """

    seq: int
    """Device sequence number (monotonic per session; -1 if unknown)."""
    t_device_s: float
    """Device timestamp [s] (device clock; simulation time for the simulator)."""
    t_host_s: float
    """Host timestamp when the sample was received [s] (``time.monotonic`` or lockstep clock)."""
    valid: bool
    """False when the backend could not produce a trustworthy sample."""
    joint_pos: np.ndarray
    """(6,) joint position [m, rad], AXIS_NAMES order."""
    joint_vel: np.ndarray
    """(6,) joint velocity [m/s, rad/s]."""
    wrench_measured: np.ndarray
    """(6,) operator wrench on the handle, base frame [N, N m]; NaN without a sensor."""
    wrench_applied: np.ndarray
    """(6,) generalized effort the actuators applied this tick, after device clipping [N, N m]; NaN
    when the device cannot report it."""

    @property
    def pos_m_in_base(self) -> np.ndarray:
        """(3,) handle position in the base frame [m] (the stage joints of this Cartesian master)."""
        return self.joint_pos[:3]

    @property
    def quat_wxyz_base_handle(self) -> np.ndarray:
        """(4,) handle orientation in the base frame, wxyz, from the gimbal (yaw -> pitch -> roll)."""
        r, p, y = (0.5 * float(a) for a in self.joint_pos[3:6])
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        # q = q_z(yaw) * q_y(pitch) * q_x(roll): the gimbal tree order yaw -> pitch -> roll.
        return np.array([
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ])

    @property
    def vel_m_per_s_in_base(self) -> np.ndarray:
        """(3,) handle linear velocity in the base frame [m/s]."""
        return self.joint_vel[:3]


_NAN6 = np.full(N_AXES, np.nan)
_NAN6.setflags(write=False)


def invalid_sample(t_host_s: float, seq: int = -1) -> Sample:
    """A sample that says "no data": NaN everywhere, ``valid=False``."""
    return Sample(seq, math.nan, t_host_s, False, _NAN6, _NAN6, _NAN6, _NAN6)


@dataclass(frozen=True, slots=True, kw_only=True)
class DeviceStatus:
    """State of a device as seen by the safety layer."""

    state: DeviceState
    """Lifecycle state."""
    cause: FaultCause
    """Latched fault causes (NONE unless state is FAULT)."""
    link: LinkState = LinkState.UP
    """Link health (network backends)."""
    message: str = ""
    """Human-readable detail of the first fault, e.g. ``"axis x at 2.31 m/s > 2.0 m/s"``."""
    ramp: float = 0.0
    """Enable ramp-in factor in [0, 1]."""
    governor_flags: int = 0
    """Which limiters acted on the last tick (``haptic.drivers.safety.Flag`` bits)."""


@dataclass(frozen=True, slots=True)
class CommandAck:
    """Answer to ``SafeDevice.command``: a rejection is never silently turned into zero."""

    accepted: bool
    """Whether the command entered the mailbox."""
    reason: str = ""
    """Why it was rejected (empty when accepted)."""


class DeviceBackend(ABC):
    """The per-device contract: what a driver author implements (HAPI-sized).

    The backend never runs safety logic on the host side; ``haptic.drivers.SafeDevice`` wraps it and
    is the only public way to command forces. ``write`` receives an effort already governed
    (finite, clamped, rate-limited, ramped); ``read`` returns the sample after it.

    Call order per servo tick (``SafeDevice.tick``): ``write(effort)`` then ``read()``. For a
    lockstep simulator ``write`` is where one control period elapses.
    """

    spec: DeviceSpec

    @abstractmethod
    def open(self) -> None:
        """Connect, program hardware safety, leave the actuators unpowered with zero effort.

        Raises:
            DeviceConnectionError: the device is absent or did not answer.
        """

    @abstractmethod
    def close(self) -> None:
        """Zero the effort, power off and release the device (idempotent, never raises)."""

    @abstractmethod
    def enable(self) -> None:
        """Power the actuators (effort still zero until commanded)."""

    @abstractmethod
    def disable(self) -> None:
        """Zero the effort and power the actuators off (idempotent)."""

    @abstractmethod
    def read(self) -> Sample:
        """Return the newest sample (blocks for ``DEVICE_PACED`` backends). Never raises on bad data:
        return ``invalid_sample(...)`` instead."""

    @abstractmethod
    def write(self, effort: np.ndarray) -> None:
        """Apply a governed ``(6,)`` generalized effort [N, N m] until the next write."""

    def estop(self) -> None:
        """Forward an emergency stop to the device (brake, latch its own e-stop). Called by the safety
        layer on the tick that sees ``SafeDevice.estop()``, after it has written zero. Default: no-op."""

    def clear(self) -> None:
        """Clear device-side latched faults (called by ``SafeDevice.clear_fault()``). Default: no-op."""

    def fault(self) -> tuple[FaultCause, str]:
        """Device- or link-side fault right now, with a message (default: none)."""
        return FaultCause.NONE, ""

    def link_state(self) -> LinkState:
        """Link health (default: UP for in-process devices)."""
        return LinkState.UP

    def reset(self) -> None:
        """Return a simulated device to its home pose (real devices: not supported)."""
        raise DeviceError(f"{type(self).__name__} cannot be reset")

    def stats(self) -> dict:
        """Driver counters (link statistics for network devices)."""
        return {}
