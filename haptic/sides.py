"""What the spine drives, as protocols (``MasterSide``, ``SlaveSide``, ``Hand``, ``InputForce``),
and a device behind the safety layer as its master (``DeviceMaster``). ``haptic.loop`` re-exports
every name."""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from haptic.device_contract import DeviceError, DeviceState
from haptic.signals import _NAN6

__all__ = ["MasterSide", "SlaveSide", "Hand", "InputForce", "DeviceMaster"]


class MasterSide(Protocol):
    """What the loop needs of a master: a simulated one (``MasterSim``, ``OneDofPlant``) or a device
    (:class:`DeviceMaster` over ``SafeDevice``). Lists hold six floats in AXIS_NAMES order."""

    dt_s: float
    """Control period [s]."""
    simulated: bool
    """True when the loop's own hand model pushes the grip (in-process); False for a device, whose
    hand is on the device's side."""
    pos_l: list
    """Pose from the last ``sense()`` [m, rad]."""
    vel_l: list
    """Velocity from the last ``sense()`` [m/s, rad/s]."""
    wrench_l: list
    """Operator wrench measured at the grip by the last ``sense()`` [N, N m] (zeros without a sensor)."""

    def reset(self) -> None:
        """Home pose, at rest, zero effort."""

    def sense(self) -> bool:
        """Refresh ``pos_l``, ``vel_l``, ``wrench_l``; False when the sample is not trustworthy."""

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        """Hold motor ``effort`` (and the simulated hand's wrench, if any) over the next period."""

    def advance(self) -> None:
        """Let one control period elapse (physics, or one device tick)."""

    def applied(self) -> list:
        """Effort the actuators applied over the last period [N, N m]."""


class SlaveSide(Protocol):
    """The slave of the bilateral loop (``haptic.bilateral.SceneSlave`` / ``LocalSlave``)."""

    def reset(self) -> None: ...

    def force_to_master(self) -> list:
        """Environment, force sensor, force scaling and limiter -> ``F_rm`` (six floats)."""

    def command(self, dx_m: list) -> list:
        """Master displacement from its start -> slave reference after the limiter (six floats)."""

    def advance(self) -> None:
        """One period of slave physics (nothing when it shares the master's scene)."""

    pos_l: list
    f_r_l: list
    clamped_position: bool
    clamped_force: bool
    clamps: int
    force_clamps: int


class Hand(Protocol):
    """A simulated operator's hand on the grip (``haptic.operator.Operator``, ``haptic.inputs.LiveHand``)."""

    def reset(self) -> None: ...

    def step_l(self, pos: list, vel: list) -> list:
        """Advance one period with the handle's pose and velocity; return the grip wrench (six floats)."""

    def intended_l(self) -> list:
        """The intended pose of the current sample (six floats)."""


class InputForce(Protocol):
    """The experiment's input force F_ext (``haptic.inputs.SquareWave``)."""

    def reset(self) -> None: ...

    def value_l(self, k: int) -> list:
        """F_ext of tick ``k`` (six floats)."""


class DeviceMaster:
    """A ``haptic.drivers.SafeDevice`` as the loop's master (the hand is the device's).

    ``sense`` reads the device's latest sample (``SafeDevice.sample``, read at the end of the
    previous tick); ``actuate`` commands the effort through the safety layer (only while the
    device is ENABLED: otherwise nothing new is commanded and the layer's TTL zeroes the force);
    ``advance`` runs one ``SafeDevice.tick()``.

    Args:
        device: an open ``SafeDevice``.
        ttl_s: time-to-live of each command [s] (None: the safety limits' default).
        use_sensor: take ``F_o`` from the device's F/T sensor (a NaN reading counts as zero).
    """

    simulated = False

    def __init__(self, device, *, ttl_s: float | None = None, use_sensor: bool = True,
                 ramp_in_on_reset: bool = False, name: str = "device") -> None:
        self.device = device
        self.name = name
        self.ramp_in_on_reset = ramp_in_on_reset
        self.dt_s = device.spec.period_s
        self.ttl_s = ttl_s
        self.use_sensor = use_sensor
        self._enabled_state = DeviceState.ENABLED
        self._fault_state = DeviceState.FAULT
        self.pos_l = list(_NAN6)
        self.vel_l = list(_NAN6)
        self.wrench_l = [0.0] * 6
        self._effort = np.zeros(6)
        self.sensor_seen = False
        """Whether a finite measured wrench has arrived."""
        self.sensor_valid = False
        """Whether the last sample's measured wrench was used (finite and ``use_sensor``); else F_o = 0."""
        self.commands_sent = 0

    def reset(self) -> None:
        """Home a simulated device (a real one refuses and stays where it is), enable, ramp in at zero."""
        dev = self.device
        dev.disable()
        try:
            dev.backend.reset()
        except (DeviceError, NotImplementedError, AttributeError):
            pass  # a real device cannot be sent home: start from where it is
        dev.clear_fault()
        dev.tick()  # a fresh sample, zero effort
        if not dev.sample.valid:
            raise DeviceError(f"no valid sample from the device at start ({dev.status().message or 'invalid'})")
        dev.enable()
        if self.ramp_in_on_reset:
            self.ramp_in()

    def ramp_in(self) -> None:
        """Tick with zero command until the safety layer's enable ramp is complete."""
        dev = self.device
        zero = np.zeros(6)
        for _ in range(int(math.ceil(dev.limits.ramp_in_s / self.dt_s)) + 1):
            dev.command(zero, self.ttl_s)
            dev.tick()

    def sense(self) -> bool:
        s = self.device.sample
        if not s.valid:
            return False
        self.pos_l = s.joint_pos.tolist()
        self.vel_l = s.joint_vel.tolist()
        w = s.wrench_measured.tolist()
        if self.use_sensor and w[0] == w[0] and all(v == v for v in w):
            self.sensor_seen = self.sensor_valid = True
            self.wrench_l = w
        else:
            self.sensor_valid = False
            self.wrench_l = [0.0] * 6
        return True

    def actuate(self, effort: list, hand_wrench: list | None) -> None:
        dev = self.device
        if dev.state is self._enabled_state:
            self._effort[:] = effort
            dev.command(self._effort, self.ttl_s)
            self.commands_sent += 1

    def advance(self) -> None:
        self.device.tick()

    def applied(self) -> list:
        return self.device.last_written.tolist()

    @property
    def faulted(self) -> bool:
        """A fault is latched: the device writes zero until it is cleared."""
        return self.device.state is self._fault_state

    def fault_text(self) -> str:
        """The latched fault in words ("" when none)."""
        dev = self.device
        summary = getattr(dev, "fault_summary", None)
        if callable(summary):
            return summary()
        st = dev.status()
        if not st.cause:
            return ""
        names = "|".join(c.name for c in type(st.cause) if c and c in st.cause)
        return f"{names}: {st.message}"
