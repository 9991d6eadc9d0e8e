"""Input signals of the control spine: the square pulses of Figs. 10-23 and the live hand of the page.

``SquareWave``
    ``F_ext`` = +A during the first half of each period, -A during the second, on one axis: the
    operator force the paper's pulse experiments replaced by software (Sect. 6). It is the one
    square wave of the project (``haptic pulses``, ``haptic run``, both viewer pages).
``LiveHand``
    A hand whose target pose comes from outside at a low rate (the page's gizmo, ~20 Hz), low-passed
    (``tau_s``, 20 ms) and coupled to the grip by the hand's grip spring-damper, so the operator
    force is computed, never teleported (docs/models.md, "The hand")::

        F_o = k_g (p_hand - p_grip) + b_g (dp_hand/dt - v_grip)

    A released hand (no target) applies exactly zero; grabbing starts where the handle is (no
    force step). The grip law is the one of ``haptic.operator.Operator`` (whose hand follows a
    planned path through its muscles instead of a commanded target).
"""

from __future__ import annotations

import math

import numpy as np

from controllers._checks import check_positive
from haptic.operator import HandParams

__all__ = ["SquareWave", "square_wave", "LiveHand", "wxyz_to_rpy"]


def square_wave(t_s: float, amplitude_n: float, period_s: float) -> float:
    """+A during the first half of each period, -A during the second."""
    return amplitude_n if (t_s % period_s) < 0.5 * period_s else -amplitude_n


class SquareWave:
    """Square pulses of ``amplitude_n`` on ``axis`` (``haptic.loop.InputForce``).

    Tick ``k`` is at ``t = (k - k0) dt_s``; :meth:`restart` moves ``k0`` (the page's *pulses*
    button starts from the positive half). ``amplitude_n`` may be changed between ticks.

    Args:
        amplitude_n: pulse amplitude A [N or N m] (finite, >= 0).
        period_s: period [s] (> 0).
        dt_s: control period [s] (> 0).
        axis: AXIS_NAMES index the pulses act on.
    """

    __slots__ = ("amplitude_n", "period_s", "dt_s", "axis", "_k0", "_out", "active")

    def __init__(self, amplitude_n: float, period_s: float, dt_s: float, *, axis: int = 0) -> None:
        check_positive("amplitude_n", amplitude_n, allow_zero=True)
        check_positive("period_s", period_s)
        check_positive("dt_s", dt_s)
        if axis not in range(6):
            raise ValueError(f"axis must be an AXIS_NAMES index 0..5, got {axis!r}")
        self.amplitude_n = float(amplitude_n)
        self.period_s = float(period_s)
        self.dt_s = float(dt_s)
        self.axis = int(axis)
        self._k0 = 0
        self._out = [0.0] * 6
        self.active = True
        """False: the wave outputs zero (a stopped script)."""

    def reset(self) -> None:
        """Start from tick 0 (the positive half)."""
        self._k0 = 0

    def restart(self, k: int) -> None:
        """Make tick ``k`` the start of a period (positive half)."""
        self._k0 = int(k)

    def value_l(self, k: int) -> list:
        """F_ext of tick ``k``: six floats, the pulse on ``axis``."""
        out = self._out
        if not self.active:
            out[self.axis] = 0.0
            return out
        a = self.amplitude_n
        out[self.axis] = a if ((k - self._k0) * self.dt_s) % self.period_s < 0.5 * self.period_s else -a
        return out


class LiveHand:
    """A hand driven by a target pose set from another thread (``haptic.loop.Hand``).

    Args:
        hand: grip stiffness and damping (translations; rotations are not driven).
        dt_s: control period [s].
        tau_s: low-pass time constant on the target [s] (the page sends ~20 updates per second).
        home_m: (3,) grip position at the master's home pose, world frame [m]; targets are world
            positions and the hand works relative to this point (the master's joint coordinates).
    """

    def __init__(self, hand: HandParams, dt_s: float, *, tau_s: float = 0.02, home_m=(0.0, 0.0, 0.0)) -> None:
        check_positive("dt_s", dt_s)
        check_positive("tau_s", tau_s)
        self.k_g = hand.grip_stiffness_n_per_m
        self.b_g = hand.grip_damping_n_s_per_m
        self.k_r = hand.grip_stiffness_n_m_per_rad
        self.b_r = hand.grip_damping_n_m_s_per_rad
        self.k_m_r = hand.muscle_stiffness_n_m_per_rad
        self.b_m_r = hand.muscle_damping_n_m_s_per_rad
        self.j_h = hand.inertia_kg_m2
        self.wrist_tau_s = 0.15
        """Time constant of each of the two lags on the wrist target [s]."""
        self._alpha_r = 1.0 - math.exp(-dt_s / self.wrist_tau_s)
        self._wh = [0.0, 0.0, 0.0]
        self._r1 = [0.0, 0.0, 0.0]
        self._r2 = [0.0, 0.0, 0.0]
        self.dt_s = dt_s
        self.alpha = 1.0 - math.exp(-dt_s / tau_s)
        self.home_m = [float(v) for v in home_m]
        self.target_m: np.ndarray | None = None
        """World-frame target of the hand (None: released), written by the GUI thread: (3,) [m], or
        (6,) with the wrist's roll, pitch, yaw [rad] (``wxyz_to_rpy`` of the page's gizmo), which
        then turn the grip through the rotational grip spring-damper."""
        self._f = [0.0] * 6
        self._p = [0.0] * 6
        self._p_prev = [0.0] * 6
        self.active = False
        """The hand holds the grip this tick."""
        self._intended = [math.nan] * 6

    def reset(self) -> None:
        """Released, at rest."""
        self.target_m = None
        self.active = False
        self._f = [0.0] * 6

    @property
    def position_l(self) -> list:
        """The hand's (filtered) position in joint coordinates (three floats) [m]."""
        return list(self._p)

    def step_l(self, pos: list, vel: list) -> list:
        """Grip wrench (six floats) from the handle's pose and velocity (module docstring)."""
        f = self._f
        target = self.target_m
        if target is None:
            self.active = False
            f[0] = f[1] = f[2] = 0.0
            self._intended = [math.nan] * 6
            return f
        t = target.tolist() if isinstance(target, np.ndarray) else list(target)
        h = self.home_m
        p, pp = self._p, self._p_prev
        if not self.active:  # grab where the handle is: no force step
            p[:] = pos
            pp[:] = pos
            self._wh = [0.0, 0.0, 0.0]
            self._r1 = list(pos[3:6])
            self._r2 = list(pos[3:6])
            self.active = True
        a, dt = self.alpha, self.dt_s
        kg, bg = self.k_g, self.b_g
        for i in range(3):
            pp[i] = p[i]
            p[i] += a * ((t[i] - h[i]) - p[i])
            f[i] = kg * (p[i] - pos[i]) + bg * ((p[i] - pp[i]) / dt - vel[i])
        if len(t) == 6:
            # The wrist is a hand of its own (``haptic.operator.Operator``'s model): an inertia
            # driven by the muscles toward the target and coupled to the grip by the rotational
            # grip spring-damper. A rigid target on that spring would leave the light rendered
            # inertia m_hat/(1 + K_p) undamped against the motor's torque limit.
            # The page's target turns in steps; a wrist moves smoothly: the target goes through two
            # first-order lags of ``wrist_tau_s`` (a 0.3 rad step then peaks at ~0.7 rad/s and
            # ~13 rad/s^2, inside the design envelope's +-30 deg at 1 Hz).
            kr, br, km, bm, jh = self.k_r, self.b_r, self.k_m_r, self.b_m_r, self.j_h
            wh, r1, r2, ar = self._wh, self._r1, self._r2, self._alpha_r
            for i in range(3, 6):
                j = i - 3
                r1[j] += ar * (t[i] - r1[j])
                r2[j] += ar * (r1[j] - r2[j])
                fi = kr * (p[i] - pos[i]) + br * (wh[j] - vel[i])
                f[i] = fi
                wh[j] += (km * (r2[j] - p[i]) - bm * wh[j] - fi) * dt / jh
                p[i] += wh[j] * dt
        else:
            f[3] = f[4] = f[5] = 0.0
        self._intended = list(p) if len(t) == 6 else [p[0], p[1], p[2], 0.0, 0.0, 0.0]
        return f

    def intended_l(self) -> list:
        """The hand's position this tick (NaN when released), six floats."""
        return self._intended


def wxyz_to_rpy(wxyz, limit_rad: float = math.pi / 3.0) -> tuple[float, float, float]:
    """The gimbal's (roll, pitch, yaw) [rad] of an orientation ``wxyz`` (``q = q_z(yaw) q_y(pitch) q_x(roll)``,
    the order of the master's gimbal, ``haptic.drivers.Sample.quat_wxyz_base_handle``), each clipped
    to +-``limit_rad`` (the +-60 deg gimbal).

    Raises:
        ValueError: not four finite numbers of non-zero norm.
    """
    q = np.asarray(wxyz, dtype=np.float64)
    n = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
    if q.shape != (4,) or not math.isfinite(n) or n == 0.0:
        raise ValueError(f"orientation must be a non-zero wxyz quaternion, got {wxyz!r}")
    w, x, y, z = (q / n).tolist()
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c = max(0.0, float(limit_rad))
    return tuple(max(-c, min(c, v)) for v in (roll, pitch, yaw))
