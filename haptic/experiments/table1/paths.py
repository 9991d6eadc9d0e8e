"""The hand's path of ``haptic table1``: the spiral and its variants (``HandPathSpec``,
``spiral_trajectory``, ``fastest_admitted_frequency_hz``)."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from haptic.design import DEFAULT_ENVELOPE
from haptic.operator import FreehandSpiral, SpiralPath, Trajectory, WristPath
from haptic.params import CONTROL_PERIOD_S


# ------------------------------------------------------------------------------ the hand's path
_SPIRAL = SpiralPath()


@dataclass(frozen=True, slots=True, kw_only=True)
class HandPathSpec:
    """The operator's intended path of a run: the spiral (or a freehand one), wrist rotations on top.

    Defaults: the Table 1 spiral (50 -> 200 mm over 4 turns at 1.2 Hz about (1, 1, 1), advancing
    250 mm), no added wrist motion. ``wrist_only``: the hand holds the handle at home and only turns
    the grip for ``wrist_duration_s``. The speed ramps are 0.5 s, or half the spiral if it is shorter.
    """

    # the spiral's defaults are SpiralPath's (one place for the Table 1 helix)
    frequency_hz: float = _SPIRAL.frequency_hz
    radius_start_m: float = _SPIRAL.radius_start_m
    radius_end_m: float = _SPIRAL.radius_end_m
    turns: float = _SPIRAL.turns
    axis: tuple[float, float, float] = _SPIRAL.axis
    advance_m: float = _SPIRAL.advance_m
    freehand_seed: int | None = None
    wrist_deg: float = 0.0
    wrist_freq_hz: float = 0.5
    wrist_only: bool = False
    wrist_duration_s: float = 4.0

    def spiral(self) -> SpiralPath:
        """The base spiral."""
        ramp = min(0.5, 0.5 * self.turns / self.frequency_hz)
        return SpiralPath(radius_start_m=self.radius_start_m, radius_end_m=self.radius_end_m, turns=self.turns,
                          frequency_hz=self.frequency_hz, advance_m=self.advance_m,
                          axis=tuple(float(v) for v in self.axis), ramp_s=ramp)

    def trajectory(self) -> Trajectory:
        """Sampled on the control grid; ``ValueError`` for an unreachable path (cached)."""
        return _trajectory(self)

    @property
    def rotates(self) -> bool:
        """Whether the grip turns (wrist motion, or the freehand path's small wrist rotations)."""
        return self.wrist_deg > 0 or (self.freehand_seed is not None and not self.wrist_only)

    def limit_cycle_point(self) -> dict:
        """What ``haptic.metrics.limit_cycle_metrics`` needs: the path frequency and its turns."""
        if self.wrist_only:
            return {"path_frequency_hz": self.wrist_freq_hz, "turns": self.wrist_freq_hz * self.wrist_duration_s}
        return {"path_frequency_hz": self.frequency_hz, "turns": self.turns}

    def label(self) -> str:
        """Short description, e.g. ``spiral 1.2 Hz, 50-200 mm, 4 turns, axis (1, 1, 1)``."""
        wrist = f"wrist +-{self.wrist_deg:g} deg at {self.wrist_freq_hz:g} Hz"
        if self.wrist_only:
            return f"{wrist} alone ({self.wrist_duration_s:g} s)"
        ax = ", ".join(f"{v:g}" for v in self.axis)
        s = (f"{'freehand (seed %d) ' % self.freehand_seed if self.freehand_seed is not None else ''}spiral "
             f"{self.frequency_hz:g} Hz, {self.radius_start_m * 1e3:g}-{self.radius_end_m * 1e3:g} mm, "
             f"{self.turns:g} turns, axis ({ax})")
        return s + (f" + {wrist}" if self.wrist_deg > 0 else "")

    def as_dict(self) -> dict:
        """JSON-ready fields."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}


@functools.lru_cache(maxsize=32)
def _trajectory(spec: HandPathSpec) -> Trajectory:
    if spec.wrist_only:
        return WristPath(base=None, amplitude_deg=spec.wrist_deg, frequency_hz=spec.wrist_freq_hz,
                         duration_s=spec.wrist_duration_s).sample(CONTROL_PERIOD_S)
    base = spec.spiral()
    path = base if spec.freehand_seed is None else FreehandSpiral(base=base, seed=spec.freehand_seed)
    if spec.wrist_deg > 0:
        return WristPath(base=path, amplitude_deg=spec.wrist_deg, frequency_hz=spec.wrist_freq_hz).sample(
            CONTROL_PERIOD_S)
    return path.sample(CONTROL_PERIOD_S)


def spiral_trajectory(speed_scale: float = 1.0, *, freehand_seed: int | None = None) -> Trajectory:
    """The Table 1 spiral (docs/models.md) at ``speed_scale`` x 1.2 Hz; optionally freehand."""
    if not (speed_scale > 0 and math.isfinite(speed_scale)):
        raise ValueError(f"spiral speed scale must be > 0 and finite, got {speed_scale!r}")
    return HandPathSpec(frequency_hz=1.2 * speed_scale, freehand_seed=freehand_seed).trajectory()


def fastest_admitted_frequency_hz(radius_end_m: float, *, step_hz: float = 0.1) -> float:
    """The fastest spiral frequency (0.6-1.6 Hz, ``step_hz`` steps) whose path at ``radius_end_m`` keeps
    every translation within the envelope's acceleration cap (``DEFAULT_ENVELOPE.translation``)."""
    cap = DEFAULT_ENVELOPE.translation.max_acceleration_m_per_s2
    f = 1.6
    while f >= 0.6 - 1e-9:
        tr = HandPathSpec(frequency_hz=round(f, 3), radius_end_m=radius_end_m).trajectory()
        if np.abs(tr.acc[:, :3]).max() <= cap:
            return round(f, 3)
        f -= step_hz
    raise ValueError(f"no spiral frequency in 0.6-1.6 Hz keeps |a| <= {cap:g} m/s^2 at radius {radius_end_m} m")
