"""The part of the device contract that the control spine needs: a device's lifecycle state and
its errors. They live below both the spine (``haptic.loop.DeviceMaster`` checks the state and raises
the error) and the drivers (``haptic.drivers.types`` re-exports them with the rest of the contract:
the same classes, so ``except haptic.drivers.DeviceError`` catches what the loop raises).
"""

from __future__ import annotations

import enum

__all__ = ["DeviceState", "DeviceError", "DeviceConnectionError"]


class DeviceState(enum.Enum):
    """Lifecycle state (CRTK names). FAULT is entered only by the system and latches."""

    DISCONNECTED = "disconnected"
    DISABLED = "disabled"
    ENABLED = "enabled"
    FAULT = "fault"


class DeviceError(RuntimeError):
    """A device could not do what was asked (typed, loud)."""


class DeviceConnectionError(DeviceError):
    """The device could not be opened or reached (names the address and what was tried)."""
