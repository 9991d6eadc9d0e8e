"""Operator model: a hand impedance following an intended path (paper Sect. 6, Table 1, Fig. 24).

The hand is a mass per axis driven by "muscles" (a PD toward the intended pose plus a feed-forward
of the intended acceleration) and coupled to the handle through the compliant grip (skin and
soft tissue, a spring-damper). The grip force is the interaction force at the handle: it is
applied to the master's grip body and it is what the operator feels (docs/models.md, "The hand")::

    F_grip   = k_g (x_h - x_m) + b_g (v_h - v_m)                        force on the handle
    m_h a_h  = K_m (x_d - x_h) + B_m (v_d - v_h) + m_h a_d - F_grip     hand dynamics

integrated once per control period (semi-implicit Euler). A heavy or sticky handle makes the
hand lag its intent and the grip force grow: the force "felt" is what moving the device costs.
Parameter ranges [A]: stiffness 100-1000 N/m, damping 5-30 N s/m, mass 0.3-2 kg.

Paths are sampled once on the control grid into a ``Trajectory`` (position, velocity and
acceleration per step, ``AXIS_NAMES`` order), so the hot loop only indexes arrays:

``SpiralPath``
    the Table 1 spiral, a conical helix about a configurable axis with configurable start/end
    radius, turns, frequency and advance, entered and left with C2 raised-cosine speed ramps;
``FreehandSpiral``
    the same spiral with freehand-like variations (Fig. 24): slowly varying radius and speed, a
    small 3-D wobble and wrist rotations, reproducible from a seed;
``WristPath``
    wrist roll / pitch / yaw (default +-30 deg at 0.5 Hz), alone or added to either path above.

``Trajectory.check_reachable`` rejects paths outside the 800 mm workspace or the +-60 deg gimbal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers._checks import check_finite, check_positive

__all__ = [
    "BatchOperator",
    "HandParams",
    "Trajectory",
    "SpiralPath",
    "FreehandSpiral",
    "WristPath",
    "Operator",
    "WORKSPACE_HALF_WIDTH_M",
    "TILT_LIMIT_RAD",
    "hold_still",
    "OPERATOR_KINDS",
    "rig_operator",
]

#: Half width of the master's 800 mm workspace cube [m] (paper Sect. 2; master.xml joint range).
WORKSPACE_HALF_WIDTH_M: float = 0.4
#: Gimbal limit +-60 deg [rad] (master.xml joint range).
TILT_LIMIT_RAD: float = math.pi / 3.0


@dataclass(frozen=True, slots=True, kw_only=True)
class HandParams:
    """Hand impedance per axis: translations (N, m, kg) and rotations (N m, rad, kg m^2).

    Translational defaults from docs/models.md, "The hand" (a relaxed grasp); rotational ones [A] a wrist
    holding a joystick knob.
    """

    mass_kg: float = 0.5
    """Hand mass m_h [kg]."""
    muscle_stiffness_n_per_m: float = 400.0
    """Muscle PD stiffness K_m toward the intended position [N/m]."""
    muscle_damping_n_s_per_m: float = 40.0
    """Muscle PD damping B_m toward the intended velocity [N s/m]."""
    grip_stiffness_n_per_m: float = 500.0
    """Grip (skin/tissue) stiffness k_g between hand and handle [N/m]."""
    grip_damping_n_s_per_m: float = 10.0
    """Grip damping b_g [N s/m]."""
    inertia_kg_m2: float = 5.0e-4
    """Hand/wrist inertia about the grip [kg m^2]."""
    muscle_stiffness_n_m_per_rad: float = 2.0
    """Wrist muscle stiffness [N m/rad]."""
    muscle_damping_n_m_s_per_rad: float = 0.1
    """Wrist muscle damping [N m s/rad]."""
    grip_stiffness_n_m_per_rad: float = 1.0
    """Rotational grip stiffness [N m/rad]."""
    grip_damping_n_m_s_per_rad: float = 0.02
    """Rotational grip damping [N m s/rad]."""

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            check_positive(f"HandParams.{name}", getattr(self, name))

    def per_axis(self) -> tuple[np.ndarray, ...]:
        """(mass, K_m, B_m, k_g, b_g), each (6,) in ``AXIS_NAMES`` order."""

        def six(t: float, r: float) -> np.ndarray:
            return np.array([t, t, t, r, r, r], dtype=np.float64)

        return (
            six(self.mass_kg, self.inertia_kg_m2),
            six(self.muscle_stiffness_n_per_m, self.muscle_stiffness_n_m_per_rad),
            six(self.muscle_damping_n_s_per_m, self.muscle_damping_n_m_s_per_rad),
            six(self.grip_stiffness_n_per_m, self.grip_stiffness_n_m_per_rad),
            six(self.grip_damping_n_s_per_m, self.grip_damping_n_m_s_per_rad),
        )


@dataclass(frozen=True, slots=True)
class Trajectory:
    """An intended path sampled every ``dt_s``: arrays of shape (n_steps, 6), ``AXIS_NAMES`` order."""

    dt_s: float
    """Sampling period [s]."""
    pos: np.ndarray
    """Intended pose [m, rad], relative to the master's home pose."""
    vel: np.ndarray
    """Intended velocity [m/s, rad/s]."""
    acc: np.ndarray
    """Intended acceleration [m/s^2, rad/s^2]."""

    @property
    def n_steps(self) -> int:
        """Number of samples."""
        return int(self.pos.shape[0])

    @property
    def duration_s(self) -> float:
        """Length of the path in time [s]."""
        return self.n_steps * self.dt_s

    def check_reachable(
        self, half_width_m: float = WORKSPACE_HALF_WIDTH_M, tilt_limit_rad: float = TILT_LIMIT_RAD
    ) -> "Trajectory":
        """Raise ``ValueError`` unless every sample is finite and inside the workspace; return self.

        Args:
            half_width_m: translational limit per axis [m] (0.4 m: the 800 mm cube).
            tilt_limit_rad: rotational limit per axis [rad] (pi/3: +-60 deg).
        """
        if not (np.isfinite(self.pos).all() and np.isfinite(self.vel).all() and np.isfinite(self.acc).all()):
            raise ValueError("trajectory contains NaN or infinite samples")
        t_max = np.abs(self.pos[:, :3]).max(axis=0)
        r_max = np.abs(self.pos[:, 3:]).max(axis=0)
        if (t_max > half_width_m).any():
            raise ValueError(
                "path leaves the 800 mm workspace: max |x|, |y|, |z| = "
                f"{', '.join(f'{v * 1e3:.0f}' for v in t_max)} mm > {half_width_m * 1e3:.0f} mm from home"
            )
        if (r_max > tilt_limit_rad).any():
            raise ValueError(
                "path exceeds the gimbal limit: max |roll|, |pitch|, |yaw| = "
                f"{', '.join(f'{math.degrees(v):.1f}' for v in r_max)} deg > {math.degrees(tilt_limit_rad):.0f} deg"
            )
        return self

    @staticmethod
    def from_positions(pos: np.ndarray, dt_s: float) -> "Trajectory":
        """Differentiate a sampled pose (n, 6) into velocity and acceleration (second-order accurate)."""
        check_positive("dt_s", dt_s)
        pos = np.ascontiguousarray(pos, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 6 or pos.shape[0] < 3:
            raise ValueError(f"pose samples must have shape (n >= 3, 6), got {pos.shape}")
        vel = np.gradient(pos, dt_s, axis=0, edge_order=2)
        acc = np.gradient(vel, dt_s, axis=0, edge_order=2)
        return Trajectory(dt_s, pos, vel, acc)


def _unit(v: tuple[float, float, float]) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"spiral axis must be a finite non-zero vector, got {v!r}")
    return a / n


def _ramped_progress(t: np.ndarray, flat_s: float, ramp_s: float) -> np.ndarray:
    """Integral of a speed profile rising 0 -> 1 in ``ramp_s`` (raised cosine), flat, falling back.

    Returns the progress in "seconds at full speed" (0 at t = 0, flat_s + ramp_s at the end). The
    speed profile is C1, so the position is C2 (finite jerk at the ends of the ramps).
    """
    total = flat_s + 2.0 * ramp_s
    if ramp_s == 0.0:
        return np.clip(t, 0.0, flat_s)
    w = math.pi / ramp_s
    tc = np.clip(t, 0.0, total)
    up = 0.5 * (tc - np.sin(w * tc) / w)
    t1 = tc - ramp_s
    flat = 0.5 * ramp_s + t1
    t2 = tc - ramp_s - flat_s
    down = 0.5 * ramp_s + flat_s + 0.5 * (t2 + np.sin(w * t2) / w)
    return np.where(tc < ramp_s, up, np.where(tc < ramp_s + flat_s, flat, down))


@dataclass(frozen=True, slots=True, kw_only=True)
class SpiralPath:
    """Conical helix (the Table 1 spiral, docs/models.md), starting at the master's home pose.

    The radius grows linearly from ``radius_start_m`` to ``radius_end_m`` over ``turns`` turns at
    ``frequency_hz`` while the centre advances ``advance_m`` along ``axis``; the motion starts and
    ends at rest with raised-cosine speed ramps of ``ramp_s``. The whole curve is shifted so that its
    first point is the home pose (no start-up jump). Default: 50 -> 200 mm over 4 turns at 1.2 Hz
    about (1, 1, 1)/sqrt(3), advancing 0.25 m: per-axis range ~0.3 m, |a|max ~9 m/s^2.
    """

    radius_start_m: float = 0.05
    """Radius at the start [m]."""
    radius_end_m: float = 0.20
    """Radius at the end [m]."""
    turns: float = 4.0
    """Number of turns."""
    frequency_hz: float = 1.2
    """Turn rate at full speed [Hz]."""
    advance_m: float = 0.25
    """Travel of the centre along the axis over the whole spiral [m]."""
    axis: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Helix axis (normalised), world frame."""
    ramp_s: float = 0.5
    """Duration of each speed ramp [s]."""
    settle_s: float = 0.1
    """Rest at the end [s] (the hand holds the last point)."""

    def __post_init__(self) -> None:
        check_positive("radius_start_m", self.radius_start_m, allow_zero=True)
        check_positive("radius_end_m", self.radius_end_m, allow_zero=True)
        check_positive("turns", self.turns)
        check_positive("frequency_hz", self.frequency_hz)
        check_finite("advance_m", self.advance_m)
        check_positive("ramp_s", self.ramp_s, allow_zero=True)
        check_positive("settle_s", self.settle_s, allow_zero=True)
        _unit(self.axis)

    @property
    def duration_s(self) -> float:
        """Total duration including ramps and settling [s]."""
        flat = self.turns / self.frequency_hz - self.ramp_s
        if flat < 0.0:
            raise ValueError(f"ramp_s {self.ramp_s} s is longer than the spiral ({self.turns} turns at {self.frequency_hz} Hz)")
        return flat + 2.0 * self.ramp_s + self.settle_s

    def positions(self, t_s: np.ndarray, *, centre_line: bool = False) -> np.ndarray:
        """Pose (n, 6) at times ``t_s`` (n,) [s]; rotations are zero.

        With ``centre_line`` the points of the helix axis at the same times (same shift) are
        returned instead.
        """
        n = _unit(self.axis)
        helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(n, helper)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        run_s = self.turns / self.frequency_hz
        prog = _ramped_progress(np.asarray(t_s, dtype=np.float64), run_s - self.ramp_s, self.ramp_s)
        q = prog / run_s  # 0 -> 1
        phi = 2.0 * math.pi * self.frequency_hz * prog
        r = self.radius_start_m + (self.radius_end_m - self.radius_start_m) * q
        c = np.outer(self.advance_m * (q - 0.5), n)
        p = c + (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
        shift = p[0].copy() if p.shape[0] else 0.0
        p = (c if centre_line else p) - shift
        out = np.zeros((p.shape[0], 6))
        out[:, :3] = p
        return out

    def sample(self, dt_s: float, *, check: bool = True) -> Trajectory:
        """Sample on the control grid; ``check`` raises ``ValueError`` for an unreachable path."""
        n_steps = int(round(self.duration_s / dt_s)) + 1
        traj = Trajectory.from_positions(self.positions(np.arange(n_steps) * dt_s), dt_s)
        return traj.check_reachable() if check else traj


@dataclass(frozen=True, slots=True, kw_only=True)
class FreehandSpiral:
    """A spiral as a person draws it (Fig. 24): the base path with slow, random variations.

    Radius and speed are modulated by sums of three low-frequency sinusoids (0.2-1.5 Hz, random
    phases); a 3-D wobble of ``wobble_m`` and wrist rotations of ``wrist_deg`` are added, all
    faded in and out with the speed ramps so the path still starts and ends at rest at home.
    """

    base: SpiralPath = SpiralPath()
    """The underlying spiral."""
    seed: int = 0
    """Random seed (the same seed gives the same path)."""
    radius_variation: float = 0.1
    """Relative radius modulation amplitude (0.1 = +-10 %)."""
    speed_variation: float = 0.1
    """Relative speed modulation amplitude."""
    wobble_m: float = 0.01
    """Amplitude of the additive 3-D wobble [m]."""
    wrist_deg: float = 5.0
    """Amplitude of the wrist rotations [deg]."""

    def __post_init__(self) -> None:
        for name in ("radius_variation", "speed_variation"):
            v = getattr(self, name)
            check_positive(name, v, allow_zero=True)
            if v >= 0.5:
                raise ValueError(f"{name} must be < 0.5 (the path would reverse), got {v!r}")
        check_positive("wobble_m", self.wobble_m, allow_zero=True)
        check_positive("wrist_deg", self.wrist_deg, allow_zero=True)

    @property
    def duration_s(self) -> float:
        """Total duration [s] (that of the base spiral)."""
        return self.base.duration_s

    def sample(self, dt_s: float, *, check: bool = True) -> Trajectory:
        """Sample on the control grid; ``check`` raises ``ValueError`` for an unreachable path."""
        rng = np.random.default_rng(self.seed)
        n_steps = int(round(self.duration_s / dt_s)) + 1
        t = np.arange(n_steps) * dt_s
        T = self.duration_s

        def slow(amplitude: float, channels: int = 1) -> np.ndarray:
            """(channels, n) signals, each a sum of three sinusoids of 0.2-1.5 Hz, peak <= amplitude."""
            f = rng.uniform(0.2, 1.5, size=(channels, 3))
            ph = rng.uniform(0.0, 2.0 * math.pi, size=(channels, 3))
            a = rng.uniform(0.5, 1.0, size=(channels, 3))
            a /= a.sum(axis=1, keepdims=True)
            waves = np.sin(2.0 * math.pi * f[..., None] * t + ph[..., None])
            return amplitude * (a[..., None] * waves).sum(axis=1)

        # Speed variation: warp time (its derivative stays within 1 +- speed_variation).
        warp_rate = 1.0 + slow(self.speed_variation)[0]
        t_warp = np.concatenate(([0.0], np.cumsum(0.5 * (warp_rate[1:] + warp_rate[:-1]) * dt_s)))
        t_warp *= T / t_warp[-1] if t_warp[-1] > 0 else 1.0
        p = self.base.positions(t_warp)
        # Fade the radial/rotational variations with the base speed ramps (rest at both ends).
        fade = np.clip(np.minimum(t, T - self.base.settle_s - t) / max(self.base.ramp_s, dt_s), 0.0, 1.0)
        fade = 0.5 - 0.5 * np.cos(math.pi * fade)
        radial = 1.0 + self.radius_variation * slow(1.0)[0] * fade
        centre = self.base.positions(t_warp, centre_line=True)[:, :3]
        p[:, :3] = centre + (p[:, :3] - centre) * radial[:, None]
        p[:, :3] += self.wobble_m * slow(1.0, 3).T * fade[:, None]
        p[:, 3:] = math.radians(self.wrist_deg) * slow(1.0, 3).T * fade[:, None]
        p -= p[0]
        traj = Trajectory.from_positions(p, dt_s)
        return traj.check_reachable() if check else traj


@dataclass(frozen=True, slots=True, kw_only=True)
class WristPath:
    """Wrist rotations of the grip (roll, pitch, yaw), alone or on top of a translational path.

    Each selected rotation is ``amplitude_deg sin(2 pi frequency_hz t + phase)``, faded in and out
    with raised-cosine ramps of ``ramp_s`` so the path starts and ends at rest at home; the
    translations (and any rotations) of ``base`` are kept and the wrist angles are added. The default
    is the issue's case: +-30 deg at 0.5 Hz on all three axes, phases 0 / 120 / 240 deg so the three
    never peak together (a coning motion of the knob).
    """

    base: "SpiralPath | FreehandSpiral | None" = None
    """Translational path to combine with (None: the handle is held at home, wrist motion only)."""
    amplitude_deg: float = 30.0
    """Peak angle of each rotation [deg] (<= the 60 deg gimbal limit)."""
    frequency_hz: float = 0.5
    """Rotation frequency [Hz]."""
    axes: tuple[bool, bool, bool] = (True, True, True)
    """Which of roll, pitch, yaw rotate."""
    phase_deg: tuple[float, float, float] = (0.0, 120.0, 240.0)
    """Phase of roll, pitch, yaw [deg]."""
    duration_s: float = 4.0
    """Length of the path when ``base`` is None [s] (otherwise the base's duration)."""
    ramp_s: float = 0.5
    """Fade-in and fade-out time of the rotations [s]."""

    def __post_init__(self) -> None:
        check_positive("amplitude_deg", self.amplitude_deg, allow_zero=True)
        if self.amplitude_deg > math.degrees(TILT_LIMIT_RAD):
            raise ValueError(f"amplitude_deg must be <= {math.degrees(TILT_LIMIT_RAD):.0f} (gimbal limit), "
                             f"got {self.amplitude_deg!r}")
        check_positive("frequency_hz", self.frequency_hz)
        check_positive("duration_s", self.duration_s)
        check_positive("ramp_s", self.ramp_s, allow_zero=True)
        if len(self.axes) != 3 or len(self.phase_deg) != 3:
            raise ValueError(f"axes and phase_deg need three entries (roll, pitch, yaw), got {self.axes!r}, {self.phase_deg!r}")
        for ph in self.phase_deg:
            check_finite("phase_deg", ph)

    @property
    def total_duration_s(self) -> float:
        """Length of the path [s]."""
        return self.base.duration_s if self.base is not None else self.duration_s

    def sample(self, dt_s: float, *, check: bool = True) -> Trajectory:
        """Sample on the control grid; ``check`` raises ``ValueError`` for an unreachable path."""
        check_positive("dt_s", dt_s)
        if self.base is not None:
            pos = self.base.sample(dt_s, check=False).pos.copy()
        else:
            pos = np.zeros((int(round(self.duration_s / dt_s)) + 1, 6))
        n = pos.shape[0]
        t = np.arange(n) * dt_s
        end = (n - 1) * dt_s
        if self.base is not None:  # the base rests for settle_s at its end: finish the wrist before it
            end -= getattr(getattr(self.base, "base", self.base), "settle_s", 0.0)
        r = self.ramp_s
        fade = np.ones(n) if r == 0.0 else np.clip(np.minimum(t, end - t) / r, 0.0, 1.0)
        fade = 0.5 - 0.5 * np.cos(math.pi * fade)
        w = 2.0 * math.pi * self.frequency_hz
        amp = math.radians(self.amplitude_deg)
        for i, (on, ph) in enumerate(zip(self.axes, self.phase_deg)):
            if on:
                pos[:, 3 + i] += amp * np.sin(w * t + math.radians(ph)) * fade
        pos[:, 3:] -= pos[0, 3:]
        traj = Trajectory.from_positions(pos, dt_s)
        return traj.check_reachable() if check else traj


def hold_still(duration_s: float, dt_s: float) -> Trajectory:
    """A trajectory that stays at home (free-space or contact tests)."""
    n = int(round(duration_s / dt_s)) + 1
    z = np.zeros((max(n, 3), 6))
    return Trajectory(dt_s, z, z.copy(), z.copy())


def hand_rows(kg, bg, nkm, nbm, dtm, dt, drive, xh, vh, pos, vel, f):
    """The hand's one definition: one period of ``n`` hands, one per row (numba subset;
    :data:`hand_rows_compiled` is it compiled, what :class:`Operator` and :class:`BatchOperator` run).

    Per axis: the grip ``f = k_g (x_h - x_m) + (v_h - v_m) b_g`` acts on the handle; its reaction and
    the muscles ``-K_m x_h - B_m v_h + drive`` (drive = ``K_m x_d + B_m v_d + m_h a_d``, the intent)
    move the hand, integrated semi-implicitly: ``v_h += (...) Ts / m_h``, then ``x_h += v_h Ts``.

    Args:
        kg, bg, nkm, nbm, dtm: (n, 6) grip stiffness and damping, ``-K_m``, ``-B_m``, ``Ts / m_h``.
        dt: (n,) periods [s]. drive: (n, 6) the intent of this sample.
        xh, vh: (n, 6) hand pose and velocity, advanced in place.
        pos, vel: (n, 6) the handle's pose and velocity. f: (n, 6) out: the grip force on the handle.
    """
    for i in range(xh.shape[0]):
        for j in range(6):
            fi = kg[i, j] * (xh[i, j] - pos[i, j]) + (vh[i, j] - vel[i, j]) * bg[i, j]
            f[i, j] = fi
            vhi = vh[i, j] + (nkm[i, j] * xh[i, j] + nbm[i, j] * vh[i, j] + drive[i, j] - fi) * dtm[i, j]
            vh[i, j] = vhi
            xh[i, j] = xh[i, j] + vhi * dt[i]


from haptic.kernels import first_call as _first_call  # noqa: E402 - below the definition it compiles
from haptic.kernels import jit as _jit  # noqa: E402

hand_rows_compiled = _jit(hand_rows)
""":func:`hand_rows` compiled (``haptic.kernels.jit``), loaded or compiled here at import."""
_z = np.zeros((1, 6))
_first_call("hand_rows", hand_rows_compiled, _z, _z, _z, _z, _z, np.zeros(1), _z, _z.copy(), _z.copy(), _z, _z, _z.copy())
del _z


class Operator:
    """Hand impedance following a ``Trajectory``; ``step`` returns the grip force on the handle.
    The maths is :func:`hand_rows` (compiled) on a one-row state.

    Args:
        trajectory: the intended path (pose relative to ``home``).
        hand: hand impedance.
        home: (6,) master pose the path is relative to (default zeros) [m, rad].
    """

    __slots__ = ("traj", "hand", "home", "dt_s", "m", "km", "bm", "kg", "bg", "_xh", "_vh",
                 "force", "_k", "_drive", "_n", "_intended", "_pv", "_f2", "_coef")

    def __init__(self, trajectory: Trajectory, hand: HandParams = HandParams(), home: np.ndarray | None = None) -> None:
        self.traj = trajectory
        self.hand = hand
        self.home = np.zeros(6) if home is None else np.asarray(home, dtype=np.float64).copy()
        self.dt_s = trajectory.dt_s
        self.m, self.km, self.bm, self.kg, self.bg = hand.per_axis()
        self._xh = np.zeros((1, 6))
        self._vh = np.zeros((1, 6))
        self.force = np.zeros(6)
        """(6,) the last grip force/torque on the handle [N, N m], world frame: the felt force."""
        # Intent-dependent part of the muscle force, precomputed for the whole path (one (1, 6) block
        # per sample): K_m x_d + B_m v_d + m_h a_d.
        tr = trajectory
        drive = self.km * (tr.pos + self.home) + self.bm * tr.vel + self.m * tr.acc
        self._drive = np.ascontiguousarray(drive[:, None, :])
        self._n = tr.n_steps
        self._intended = (tr.pos + self.home).tolist()
        self._coef = (self.kg[None].copy(), self.bg[None].copy(), -self.km[None], -self.bm[None],
                      (self.dt_s / self.m)[None], np.array([self.dt_s]))
        self._pv = np.zeros((2, 1, 6))  # the handle's pose and velocity, as the kernel's rows
        self._f2 = self.force.reshape(1, 6)  # the same memory as ``force``
        self.reset()

    def reset(self) -> None:
        """Hand at the path's first point, at rest."""
        self._xh[0] = self.traj.pos[0] + self.home
        self._vh[0] = self.traj.vel[0]
        self.force[:] = 0.0
        self._k = 0

    @property
    def x_h(self) -> np.ndarray:
        """(6,) hand pose [m, rad] (a copy; :meth:`set_hand` sets it)."""
        return self._xh[0].copy()

    @property
    def x_h_l(self) -> list:
        """The hand pose as six floats (a new list)."""
        return self._xh[0].tolist()

    @property
    def v_h(self) -> np.ndarray:
        """(6,) hand velocity [m/s, rad/s] (a copy)."""
        return self._vh[0].copy()

    def set_hand(self, pos, vel=None) -> None:
        """Put the hand at ``pos`` (6,) [m, rad] with velocity ``vel`` (default at rest)."""
        p = np.asarray(pos, dtype=np.float64)
        v = np.zeros(6) if vel is None else np.asarray(vel, dtype=np.float64)
        if p.shape != (6,) or v.shape != (6,) or not (np.isfinite(p).all() and np.isfinite(v).all()):
            raise ValueError(f"hand pose and velocity must be six finite values, got {pos!r}, {vel!r}")
        self._xh[0] = p
        self._vh[0] = v

    @property
    def step_index(self) -> int:
        """Index of the next trajectory sample."""
        return self._k

    def intended_pose(self) -> np.ndarray:
        """(6,) intended pose of the current sample (absolute) [m, rad]."""
        return self.traj.pos[min(self._k, self.traj.n_steps - 1)] + self.home

    def intended_l(self) -> list:
        """``intended_pose()`` as six floats (a shared list: do not modify)."""
        return self._intended[self._k if self._k < self._n else self._n - 1]

    def step_l(self, pos: list, vel: list) -> list:
        """Advance one period: handle pose ``pos`` and velocity ``vel`` (six floats each) -> grip force.

        The returned force (a new list of six floats; ``force`` holds it as an array) acts on the
        handle (apply it as the operator wrench); its reaction acts on the hand, which is then
        integrated to the next sample (semi-implicit Euler, :func:`hand_rows`).
        """
        k = self._k if self._k < self._n else self._n - 1
        pv = self._pv
        pv[:, 0] = (pos, vel)
        kg, bg, nkm, nbm, dtm, dt = self._coef
        hand_rows_compiled(kg, bg, nkm, nbm, dtm, dt, self._drive[k], self._xh, self._vh, pv[0], pv[1], self._f2)
        self._k += 1
        return self.force.tolist()

    def step(self, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """``step_l`` for (6,) arrays; returns ``self.force`` (updated in place)."""
        self.step_l(np.asarray(pos, dtype=np.float64).tolist(), np.asarray(vel, dtype=np.float64).tolist())
        return self.force


class BatchOperator:
    """N ``Operator``s stepped together on (N, 6) arrays: the same :func:`hand_rows`, one row per
    hand (``haptic.batch``). Paths of different lengths hold their last sample, as ``Operator`` does.

    Args:
        operators: the N hands (their paths, impedances and homes; their own state is not used).
    """

    def __init__(self, operators) -> None:
        hands = list(operators)
        n = len(hands)
        self.n = n
        self.n_ticks = np.array([h.traj.n_steps for h in hands])
        """(N,) samples of each path."""
        nmax = int(self.n_ticks.max())
        # tick-major (n_ticks, N, 6): a tick reads one contiguous block
        self._drive = np.empty((nmax, n, 6))
        self._intended = np.empty((nmax, n, 6))
        for i, h in enumerate(hands):
            tr, k = h.traj, h.traj.n_steps
            self._drive[:k, i] = h._drive[:, 0]
            self._intended[:k, i] = tr.pos + h.home
            self._drive[k:, i] = self._drive[k - 1, i]
            self._intended[k:, i] = self._intended[k - 1, i]
        self._x0 = np.array([h.traj.pos[0] + h.home for h in hands])
        self._v0 = np.array([h.traj.vel[0] for h in hands])
        self._coef = tuple(np.ascontiguousarray(np.concatenate([h._coef[j] for h in hands])) for j in range(6))
        self._f = np.zeros((n, 6))
        self.reset()

    def reset(self) -> None:
        """Every hand at its path's first point, at rest."""
        self._xh = self._x0.copy()
        self._vh = self._v0.copy()

    def step(self, k: int, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Sample ``k``: handle poses and velocities (N, 6) -> grip forces (N, 6) on the handles (a
        new array each sample)."""
        f = np.empty((self.n, 6))
        kg, bg, nkm, nbm, dtm, dt = self._coef
        hand_rows_compiled(kg, bg, nkm, nbm, dtm, dt, self._drive[min(k, self._drive.shape[0] - 1)], self._xh,
                           self._vh, np.ascontiguousarray(pos), np.ascontiguousarray(vel), f)
        return f

    def intended(self, k: int) -> np.ndarray:
        """(N, 6) intended poses of sample ``k`` (``Operator.intended_l`` after ``k`` steps)."""
        return self._intended[min(k, self._intended.shape[0] - 1)]


#: Operators a simulated device can carry on its grip (``haptic device-emulator --operator``).
OPERATOR_KINDS: tuple[str, ...] = ("none", "spiral", "freehand")


def rig_operator(
    kind: str,
    *,
    spiral_freq_hz: float = 1.2,
    start_delay_s: float = 1.0,
    seed: int = 0,
    hand: HandParams = HandParams(),
    dt_s: float = 4.0e-4,
) -> "Operator | None":
    """The hand of a test rig: an ``Operator`` that holds the grip at home, then draws a spiral.

    The hold (``start_delay_s``) lets a host connect, enable and ramp its force in before the hand
    moves; the path is the Table 1 ``SpiralPath`` at ``spiral_freq_hz`` (``"spiral"``) or its
    ``FreehandSpiral`` with ``seed`` (``"freehand"``). After the path the hand stays where it ended.

    Args:
        kind: ``"none"`` (no hand: returns None), ``"spiral"`` or ``"freehand"``.
        spiral_freq_hz: spiral frequency [Hz] (Table 1: 1.2).
        start_delay_s: time at rest at home before the path starts [s] (>= 0).
        seed: freehand seed.
        hand: hand impedance.
        dt_s: control period the hand is stepped at [s].

    Raises:
        ValueError: unknown kind, or a non-finite / out-of-range number.
    """
    if kind not in OPERATOR_KINDS:
        raise ValueError(f"unknown operator {kind!r}; choose one of {', '.join(OPERATOR_KINDS)}")
    if not (math.isfinite(spiral_freq_hz) and spiral_freq_hz > 0):
        raise ValueError(f"spiral_freq_hz must be finite and > 0, got {spiral_freq_hz!r}")
    if not (math.isfinite(start_delay_s) and start_delay_s >= 0):
        raise ValueError(f"start_delay_s must be finite and >= 0, got {start_delay_s!r}")
    if kind == "none":
        return None
    base = SpiralPath(frequency_hz=spiral_freq_hz)
    path = base if kind == "spiral" else FreehandSpiral(base=base, seed=seed)
    tr = path.sample(dt_s)
    n_hold = int(round(start_delay_s / dt_s))
    if n_hold:
        hold = np.zeros((n_hold, 6))
        tr = Trajectory(dt_s, np.concatenate((hold + tr.pos[0], tr.pos)), np.concatenate((hold, tr.vel)),
                        np.concatenate((hold, tr.acc)))
    return Operator(tr, hand)
