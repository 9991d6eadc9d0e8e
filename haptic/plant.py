"""The paper's 1-DOF model of one master axis (Eqs. 25, 27, 42, Fig. A1), integrated in plain floats.

``m dv/dt = F_sys + F_off - nu v - F_f(v)``, ``dx/dt = v``.

The controller runs at ``dt_s`` (ZOH on F_sys); the plant is integrated with ``substep_s``:

* ``smooth`` friction (Eq. A1): Heun (RK2) steps. The smooth sign is a stiff damper near v = 0
  (842 N s/m on X, an eigenvalue of ~950 1/s), so ``substep_s`` must stay <= 40 us; 10 us is the
  default, where the result has converged (notes, section 9).
* ``stiction`` (Karnopp): exact stick/slip switching. At rest the axis stays stuck while
  ``|F_sys + F_off| <= F_C + F_S`` (Eq. 43 with the offset); in motion the sliding friction
  ``sign(v) (F_C + F_S/(1+(v/v_s)^2))`` acts, and a zero crossing of v within a substep sticks.
* ``none``: viscous only (exact exponential step).

Implements the ``PulsePlant`` protocol of docs/architecture.md.
"""

from __future__ import annotations

import math

from haptic.friction import check_law
from haptic.params import CONTROL_PERIOD_S, X_AXIS_IDENTIFIED, AxisPlantParams, check_positive

__all__ = ["OneDofPlant"]


class OneDofPlant:
    """One axis of the master as the paper's Simulink model (Fig. A1).

    Args:
        params: axis parameters (default: the identified X axis, Appendix A).
        friction: ``"smooth"`` (Eq. A1, the paper's simulation), ``"stiction"`` or ``"none"``.
        dt_s: control period (ZOH on the input force) [s].
        substep_s: integration step [s]; must divide ``dt_s``.
        encoder_resolution_m: position quantisation of the returned measurement (0 = exact).
    """

    __slots__ = (
        "params", "friction", "dt_s", "substep_s", "n_sub", "encoder_resolution_m", "name",
        "_m_inv", "_nu", "_fc", "_fs", "_vs2_inv", "_f_off", "_brk", "_law", "x", "v", "time_s", "x_meas", "_f_cmd",
    )

    def __init__(
        self,
        params: AxisPlantParams = X_AXIS_IDENTIFIED,
        *,
        friction: str = "smooth",
        dt_s: float = CONTROL_PERIOD_S,
        substep_s: float = 1.0e-5,
        encoder_resolution_m: float = 0.0,
    ) -> None:
        self.friction = check_law(friction)
        check_positive("dt_s", dt_s)
        check_positive("substep_s", substep_s)
        n = dt_s / substep_s
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"substep_s={substep_s!r} must divide dt_s={dt_s!r} into whole steps")
        if friction == "smooth" and substep_s > 4.0e-5:
            raise ValueError(
                f"substep_s={substep_s!r} is too coarse for the smooth friction law (stiff near v = 0); use <= 4e-5 s"
            )
        check_positive("encoder_resolution_m", encoder_resolution_m, allow_zero=True)
        self.params = params
        self.dt_s = dt_s
        self.substep_s = substep_s
        self.n_sub = int(round(n))
        self.encoder_resolution_m = encoder_resolution_m
        self.name = f"1dof-{params.name}"
        self._m_inv = 1.0 / params.mass_kg
        self._nu = params.damping_n_s_per_m
        self._fc = params.coulomb_n
        self._fs = params.stribeck_n
        self._vs2_inv = 1.0 / params.stribeck_velocity_m_per_s**2
        self._f_off = params.offset_n
        self._brk = params.coulomb_n + params.stribeck_n
        self._law = {"smooth": 0, "stiction": 1, "none": 2}[friction]
        self.reset()

    def reset(self) -> None:
        """Rest at x = 0."""
        self.x = 0.0
        self.v = 0.0
        self.time_s = 0.0
        self.x_meas = 0.0
        self._f_cmd = 0.0

    # ------------------------------------------------------------------ haptic.loop.MasterSide
    simulated = True
    """In-process plant (``haptic.loop.MasterSide``); it has no grip sensor and no hand."""

    @property
    def pos_l(self) -> list:
        """Measured position (encoder-quantised) on axis x, zeros elsewhere [m]."""
        return [self.x_meas, 0.0, 0.0, 0.0, 0.0, 0.0]

    @property
    def vel_l(self) -> list:
        """True velocity on axis x, zeros elsewhere [m/s]."""
        return [self.v, 0.0, 0.0, 0.0, 0.0, 0.0]

    wrench_l = [0.0] * 6
    """No grip sensor: the measured operator force is zero."""

    def sense(self) -> bool:
        """Nothing to read: the state after the last step is current."""
        return True

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        """Hold ``effort[0]`` (F_sys on x) over the next period; other axes and hands do not exist."""
        self._f_cmd = effort[0]

    def advance(self) -> None:
        """One control period with the held force."""
        self.step(self._f_cmd)

    def applied(self) -> list:
        """Force on the mechanism over the last period, F_sys + F_off [N] (x only)."""
        return [self._f_cmd + self._f_off, 0.0, 0.0, 0.0, 0.0, 0.0]

    @property
    def velocity_m_per_s(self) -> float:
        """True velocity after the last step [m/s]."""
        return self.v

    def close(self) -> None:
        """Nothing to release (protocol compatibility)."""

    def _accel_smooth(self, v: float, f: float) -> float:
        level = self._fc + self._fs / (1.0 + v * v * self._vs2_inv)
        arg = 500.0 * v  # tanh(500 v) = 2/(1 + exp(-1000 v)) - 1, Eq. A1
        sg = math.tanh(arg) if -20.0 < arg < 20.0 else (1.0 if arg > 0 else -1.0)
        return (f - self._nu * v - sg * level) * self._m_inv

    def step(self, force_n: float) -> float:
        """Apply F_sys = ``force_n`` [N] for one control period; return the measured position [m]."""
        if not math.isfinite(force_n):
            raise ValueError(f"force_n must be finite, got {force_n!r}")
        f = force_n + self._f_off
        h = self.substep_s
        x, v = self.x, self.v
        law = self._law
        if law == 0:
            acc = self._accel_smooth
            for _ in range(self.n_sub):
                a1 = acc(v, f)
                v1 = v + h * a1
                a2 = acc(v1, f)
                v_new = v + 0.5 * h * (a1 + a2)
                x += 0.5 * h * (v + v_new)
                v = v_new
        elif law == 1:
            m_inv, nu, fc, fs, vs2, brk = self._m_inv, self._nu, self._fc, self._fs, self._vs2_inv, self._brk
            for _ in range(self.n_sub):
                drive = f - nu * v
                if v == 0.0:
                    if -brk <= drive <= brk:
                        continue  # stuck: static friction balances the drive
                    v_new = v + h * (drive - (brk if drive > 0.0 else -brk)) * m_inv
                else:
                    level = fc + fs / (1.0 + v * v * vs2)
                    v_new = v + h * (drive - (level if v > 0.0 else -level)) * m_inv
                    if v_new * v < 0.0:
                        v_new = 0.0  # velocity reversal inside the step: stick
                x += 0.5 * h * (v + v_new)
                v = v_new
        else:
            # Exact ZOH step of m dv/dt = f - nu v.
            t = self.dt_s
            if self._nu > 0.0:
                k = self._nu * self._m_inv
                e = math.exp(-k * t)
                v_inf = f / self._nu
                x += v_inf * t + (v - v_inf) * (1.0 - e) / k
                v = v_inf + (v - v_inf) * e
            else:
                x += v * t + 0.5 * f * self._m_inv * t * t
                v += f * self._m_inv * t
        self.x, self.v = x, v
        self.time_s += self.dt_s
        r = self.encoder_resolution_m
        self.x_meas = round(x / r) * r if r > 0.0 else x
        return self.x_meas
