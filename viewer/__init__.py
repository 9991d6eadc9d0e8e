"""Browser viewer (viser, ``haptic serve``) and rerun recordings of haptic runs.

``viewer`` may import ``haptic`` and ``controllers``; neither imports ``viewer`` (docs/architecture.md,
"Layers"): the rerun file writers the commands use are ``haptic.recording``'s, re-exported here.

The recording names load eagerly (numpy only; rerun is imported when a file is written). The
server and session names load on first use, so importing ``viewer`` for a recording never imports
viser.
"""

from viewer.recording import PERCEPTION_THRESHOLD_N, Recorder, paper_blueprint, record_signals, save_run
from viewer.ring import SignalRing, minmax_decimate

__all__ = [
    "DeviceConfig",
    "DeviceSession",
    "DeviceSessionProcess",
    "DeviceViewerServer",
    "PERCEPTION_THRESHOLD_N",
    "Recorder",
    "Session",
    "SessionConfig",
    "SessionProcess",
    "SignalRing",
    "ViewerServer",
    "make_server",
    "minmax_decimate",
    "paper_blueprint",
    "record_signals",
    "save_run",
]

_LAZY = {
    "DeviceConfig": "viewer.device_session",
    "DeviceSession": "viewer.device_session",
    "DeviceSessionProcess": "viewer.device_session",
    "DeviceViewerServer": "viewer.device_server",
    "Session": "viewer.session",
    "SessionConfig": "viewer.session",
    "SessionProcess": "viewer.process",
    "ViewerServer": "viewer.server",
    "make_server": "viewer.cli",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'viewer' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)
