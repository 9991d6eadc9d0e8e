"""Browser viewer (viser, ``haptic serve``) and rerun recordings of haptic runs.

``viewer`` may import ``haptic`` and ``controllers``; neither imports ``viewer`` (the command
functions of ``haptic`` import ``viewer.recording`` lazily, see docs/architecture.md).
"""

from viewer.recording import PERCEPTION_THRESHOLD_N, Recorder, paper_blueprint, runlog_signals, save_run
from viewer.ring import SignalRing, minmax_decimate

__all__ = [
    "PERCEPTION_THRESHOLD_N",
    "Recorder",
    "SignalRing",
    "minmax_decimate",
    "paper_blueprint",
    "runlog_signals",
    "save_run",
]
