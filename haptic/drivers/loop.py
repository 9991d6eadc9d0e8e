"""Servo pacing for the drivers: re-exported from ``haptic.pacing``, the project's one real-time loop."""

from haptic.pacing import LiveStats, LoopStats, RealtimeLoop, run_lockstep

__all__ = ["LiveStats", "LoopStats", "RealtimeLoop", "run_lockstep"]
