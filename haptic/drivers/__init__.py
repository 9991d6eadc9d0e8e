"""Device drivers: the contract, the safety layer, simulated / UDP / replay devices, servo loops.

Layers (docs/writing-a-driver.md):

* ``DeviceBackend`` -- the small per-device contract a driver implements (open / close / enable /
  disable / read / write, a ``DeviceSpec``).
* ``SafeDevice`` -- the one public device: any backend under the fixed safety chain
  (``haptic.drivers.safety``), with faults that latch with their cause.
* Backends: ``SimBackend`` (MuJoCo master, lockstep or real time), ``UdpBackend`` (``udp://``, see
  docs/protocol.md; ``DeviceEmulator`` serves the simulator that way), ``ReplayBackend``.
* ``RealtimeLoop`` / ``run_lockstep`` -- servo pacing with statistics.
* ``open_device(url)`` / ``pulse_plant_from_url(url)`` -- ``sim://``, ``udp://host:port``, ``replay://``.
"""

from haptic.drivers.emulator import DEFAULT_PORT, DeviceEmulator
from haptic.drivers.faults import FaultyLink, LinkFaults
from haptic.drivers.loop import LoopStats, RealtimeLoop, run_lockstep
from haptic.drivers.replay import RECORDING_FORMAT, ReplayBackend, SessionRecorder
from haptic.drivers.safety import Flag, SafeDevice, SafetyLimits, clamp_keep_direction
from haptic.drivers.sim import SimBackend
from haptic.drivers.types import (
    AXIS_NAMES,
    N_AXES,
    AxisKind,
    CommandAck,
    DeviceBackend,
    DeviceConnectionError,
    DeviceError,
    DeviceSpec,
    DeviceState,
    DeviceStatus,
    FaultCause,
    LinkState,
    Pacing,
    Sample,
    describe_cause,
    invalid_sample,
)
from haptic.drivers.udp import UdpBackend, parse_udp_url
from haptic.drivers.url import DevicePulsePlant, backend_from_url, open_device, pulse_plant_from_url

__all__ = [
    "AXIS_NAMES",
    "AxisKind",
    "CommandAck",
    "DEFAULT_PORT",
    "DeviceBackend",
    "DeviceConnectionError",
    "DeviceEmulator",
    "DeviceError",
    "DevicePulsePlant",
    "DeviceSpec",
    "DeviceState",
    "DeviceStatus",
    "FaultCause",
    "FaultyLink",
    "Flag",
    "LinkFaults",
    "LinkState",
    "LoopStats",
    "N_AXES",
    "Pacing",
    "RECORDING_FORMAT",
    "RealtimeLoop",
    "ReplayBackend",
    "SafeDevice",
    "SafetyLimits",
    "Sample",
    "SessionRecorder",
    "SimBackend",
    "UdpBackend",
    "describe_cause",
    "backend_from_url",
    "clamp_keep_direction",
    "invalid_sample",
    "open_device",
    "parse_udp_url",
    "pulse_plant_from_url",
    "run_lockstep",
]
