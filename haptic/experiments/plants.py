"""Pulse plants backed by the MuJoCo master (the ``PulsePlant`` protocol of docs/architecture.md)."""

from __future__ import annotations

from haptic.params import AXIS_NAMES, CONTROL_PERIOD_S

__all__ = ["MasterAxisPlant"]


class MasterAxisPlant:
    """One axis of :class:`haptic.master.MasterSim` driven alone; the other axes get zero command
    (held by their own friction and gravity compensation).

    Args:
        axis: index into ``AXIS_NAMES`` (0 = x).
        friction: MasterSim friction law.
        control_period_s: control period [s].
        physics_timestep_s: MuJoCo timestep (None: MasterSim's default for the law).
        axes: per-axis parameters (default ``MASTER_AXES``).
    """

    def __init__(self, axis: int = 0, *, friction: str = "stiction", control_period_s: float = CONTROL_PERIOD_S,
                 physics_timestep_s: float | None = None, axes=None) -> None:
        from haptic.master import MasterSim
        from haptic.params import MASTER_AXES

        if not 0 <= axis < len(AXIS_NAMES):
            raise ValueError(f"axis must be in 0..{len(AXIS_NAMES) - 1}, got {axis!r}")
        self.sim = MasterSim(friction=friction, control_period_s=control_period_s,
                             physics_timestep_s=physics_timestep_s, axes=axes or MASTER_AXES)
        self.axis = axis
        self.dt_s = self.sim.control_period_s
        self.name = f"mujoco-{AXIS_NAMES[axis]}"
        self._step_axis = self.sim.step_axis

    def reset(self) -> None:
        self.sim.reset()

    def step(self, force_n: float) -> float:
        """Apply ``force_n`` to the axis' motor for one period; return its position [m]."""
        return self._step_axis(self.axis, force_n)

    @property
    def velocity_m_per_s(self) -> float:
        return self.sim.axis_velocity(self.axis)

    def close(self) -> None:
        """Nothing to release."""
