"""The safety layer's settings and vector limiters: ``SafetyLimits``, the ``Flag`` bits of the
limiters that acted on a tick, ``clamp_keep_direction`` and its float twins (steps 5 and 6 of a tick
in ``haptic.drivers.safety``'s docstring). ``haptic.drivers.safety`` re-exports every name."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from haptic.drivers.types import N_AXES

__all__ = ["SafetyLimits", "Flag", "clamp_keep_direction"]


class Flag(enum.IntFlag):
    """Which limiter acted on a tick (``DeviceStatus.governor_flags``)."""

    NONE = 0
    STALE = 1 << 0
    """The command was past its time-to-live (decaying or zero)."""
    WALL = 1 << 1
    """A soft workspace wall pushed back."""
    CLAMP = 1 << 2
    """The effort was scaled down to the limits."""
    SLEW = 1 << 3
    """The rate-of-change limit acted."""
    RAMP = 1 << 4
    """The enable ramp-in scaled the output."""
    GATED = 1 << 5
    """Not ENABLED: output forced to zero."""


def _vec6(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).copy()
    if arr.ndim == 0:
        arr = np.full(N_AXES, float(arr))
    if arr.shape != (N_AXES,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{name} must be 6 finite values >= 0, got {value!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, kw_only=True)
class SafetyLimits:
    """Limits the safety layer enforces; ``None`` fields are taken from the ``DeviceSpec``.

    Arrays are ``(6,)`` in ``AXIS_NAMES`` order (translations then rotations).
    """

    effort_limit: np.ndarray | None = None
    """Per-axis effort cap [N, N m]; None: the device's ``effort_limit``."""
    max_force_n: float | None = None
    """Force norm cap [N]; None: the device's ``max_force_n``."""
    max_torque_n_m: float | None = None
    """Torque norm cap [N m]; None: the device's ``max_torque_n_m``."""
    max_force_rate_n_per_s: float = 1.0e4
    """Largest change of the force vector per second [N/s]: 4 N per 0.4 ms tick. That is above the
    1 N relay step (2 Gamma) of the paper's pulse compensator, but below the 18 N step of the Table 1
    PD + SM compensator on Y (Gamma = 9.07 N): over a device that loop is slew-limited on ~27 % of
    the ticks and the felt force on Y rises from 0.12 to 0.18 N (``haptic bilateral --device sim://
    --mode pd_sm`` vs ``--max-force-rate-n-per-s 1e7``). Kept as a safety default; raise it
    knowingly."""
    max_torque_rate_n_m_per_s: float = 250.0
    """Largest change of the torque vector per second [N m/s] (0.1 N m per tick)."""
    ramp_in_s: float = 0.5
    """Ramp-in time after ``enable()`` [s] (OpenHaptics' force ramping)."""
    wall_margin: np.ndarray = field(default_factory=lambda: np.array([0.03] * 3 + [math.radians(5.0)] * 3))
    """Width of the soft wall inside each joint limit [m, rad]."""
    wall_stiffness: np.ndarray = field(default_factory=lambda: np.array([500.0] * 3 + [2.0] * 3))
    """Soft wall stiffness [N/m, N m/rad]."""
    wall_damping: np.ndarray = field(default_factory=lambda: np.array([20.0] * 3 + [0.02] * 3))
    """Soft wall damping, outward motion only [N s/m, N m s/rad]."""
    velocity_limit: np.ndarray = field(default_factory=lambda: np.array([2.0] * 3 + [20.0] * 3))
    """Velocity trip per axis [m/s, rad/s] (Force Dimension's velocity brake)."""
    command_ttl_s: float = 0.010
    """Default command time-to-live [s] (25 ticks at 2.5 kHz; use RTT + jitter over a network)."""
    stale_decay_s: float = 0.005
    """After the TTL the command decays linearly to exactly zero over this time [s]."""
    stale_fault_after_s: float = 0.050
    """FAULT(COMMAND_TIMEOUT) this long after the TTL expired [s] (force already zero)."""
    nan_fault_after: int = 3
    """Consecutive non-finite commands that latch FAULT(NAN_INPUT)."""
    invalid_sample_fault_after: int = 25
    """Consecutive invalid samples that latch FAULT(INVALID_SAMPLE)."""
    host_effort_limit: np.ndarray = field(default_factory=lambda: np.array([60.0] * 3 + [1.0] * 3))
    """The host's own per-axis effort ceiling [N, N m], applied whatever the device declares (a
    device claiming 1e9 N gets at most this)."""
    host_max_force_n: float = 60.0
    """The host's own force norm ceiling [N]."""
    host_max_torque_n_m: float = 1.0
    """The host's own torque norm ceiling [N m]."""
    host_workspace_lo: np.ndarray = field(default_factory=lambda: np.array([-0.5] * 3 + [-math.pi / 2] * 3))
    """The host's own lower joint limits [m, rad]: the soft walls use the tighter of these and the
    device's, and a sample beyond them by ``position_tolerance`` is FAULT(IMPLAUSIBLE)."""
    host_workspace_hi: np.ndarray = field(default_factory=lambda: np.array([0.5] * 3 + [math.pi / 2] * 3))
    """The host's own upper joint limits [m, rad]."""
    position_tolerance: np.ndarray = field(default_factory=lambda: np.array([0.05] * 3 + [0.2] * 3))
    """How far beyond the workspace a reported position may be before it is implausible [m, rad]."""
    jump_tolerance: np.ndarray = field(default_factory=lambda: np.array([0.002] * 3 + [0.02] * 3))
    """Allowed position change between two samples beyond what the reported velocities explain
    (``1.5 * max(|v_prev|, |v|) * dt``) [m, rad]."""
    plausibility_checks: bool = True
    """Check every sample for position, jump and device-time plausibility (FAULT(IMPLAUSIBLE))."""

    def __post_init__(self) -> None:
        if self.effort_limit is not None:
            object.__setattr__(self, "effort_limit", _vec6("effort_limit", self.effort_limit))
        for name in ("host_effort_limit", "position_tolerance", "jump_tolerance"):
            object.__setattr__(self, name, _vec6(name, getattr(self, name)))
        for name in ("host_workspace_lo", "host_workspace_hi"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).copy()
            if arr.shape != (N_AXES,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be 6 finite values, got {getattr(self, name)!r}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if np.any(self.host_workspace_lo >= self.host_workspace_hi):
            raise ValueError(f"host_workspace_lo must be below host_workspace_hi, got "
                             f"{self.host_workspace_lo.tolist()} / {self.host_workspace_hi.tolist()}")
        if np.any(self.host_effort_limit <= 0):
            raise ValueError(f"host_effort_limit must be > 0, got {self.host_effort_limit.tolist()}")
        for name in ("host_max_force_n", "host_max_torque_n_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("wall_margin", "wall_stiffness", "wall_damping", "velocity_limit"):
            object.__setattr__(self, name, _vec6(name, getattr(self, name)))
        for name in ("max_force_n", "max_torque_n_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name in ("max_force_rate_n_per_s", "max_torque_rate_n_m_per_s", "command_ttl_s",
                     "stale_decay_s", "stale_fault_after_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.ramp_in_s) and self.ramp_in_s >= 0):
            raise ValueError(f"ramp_in_s must be finite and >= 0, got {self.ramp_in_s!r}")
        if self.stale_fault_after_s < self.stale_decay_s:
            raise ValueError(
                f"stale_fault_after_s ({self.stale_fault_after_s}) must be >= stale_decay_s ({self.stale_decay_s})"
            )
        for name in ("nan_fault_after", "invalid_sample_fault_after"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")

    def replace(self, **changes) -> "SafetyLimits":
        """Return a copy with ``changes`` applied (validated)."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__}
        values.update(changes)
        return SafetyLimits(**values)


def clamp_keep_direction(vec: np.ndarray, axis_limit: np.ndarray, norm_limit: float) -> tuple[np.ndarray, bool]:
    """Scale ``vec`` by one factor so every ``|vec[i]| <= axis_limit[i]`` and ``|vec| <= norm_limit``.

    Args:
        vec: (n,) finite effort [N or N m].
        axis_limit: (n,) per-axis limit, > 0.
        norm_limit: Euclidean norm limit, > 0.

    Returns:
        The scaled vector (same direction, cosine similarity 1 unless zero) and whether it was scaled.
    """
    peak = float(np.max(np.abs(vec))) if len(vec) else 0.0
    if peak == 0.0:
        return vec, False
    # |vec / peak| lies in [1, sqrt(n)] and cannot overflow, so an effort of 1e154 N or more is
    # scaled down to the limits (keeping its direction), never to 0 through an infinite norm
    unit = vec / peak
    k = norm_limit / math.sqrt(float(np.dot(unit, unit)))
    k = min(k, float(np.min(axis_limit / np.maximum(np.abs(unit), 1e-300))))
    if peak > k:
        return unit * k, True
    return vec, False


def _clamp3(x: float, y: float, z: float, lim: tuple[float, float, float], norm_limit: float):
    """``clamp_keep_direction`` for one 3-vector in plain floats -> ([x, y, z], scaled)."""
    peak = max(abs(x), abs(y), abs(z))
    if peak == 0.0:
        return [x, y, z], False
    ux, uy, uz = x / peak, y / peak, z / peak  # no overflow in the norm below (see clamp_keep_direction)
    # largest k with |k u| <= norm_limit and |k u_i| <= lim_i; scale only if the effort is beyond it
    k = norm_limit / math.sqrt(ux * ux + uy * uy + uz * uz)
    if ux != 0.0:
        k = min(k, lim[0] / abs(ux))
    if uy != 0.0:
        k = min(k, lim[1] / abs(uy))
    if uz != 0.0:
        k = min(k, lim[2] / abs(uz))
    if peak > k:
        return [ux * k, uy * k, uz * k], True
    return [x, y, z], False


def _slew3(px: float, py: float, pz: float, t: list, max_step: float):
    """Limit the change from (px, py, pz) to ``t`` to ``max_step`` keeping its direction."""
    dx, dy, dz = t[0] - px, t[1] - py, t[2] - pz
    d2 = dx * dx + dy * dy + dz * dz
    if d2 > max_step * max_step:
        k = max_step / math.sqrt(d2)
        return [px + dx * k, py + dy * k, pz + dz * k], True
    return t, False
