"""The tele link: the slave station, the links that reach it, and the master's view of them.

::

    master tick k                                   slave station (its own scene and clock)
    ------------------------------------------      ------------------------------------------
    force_to_master: ups = link.receive(k)          sense(k):   F = slave.force_to_master()
                     F_rm = master_port.force()                 up = slave_port.message(k, F, ...)
    command(dx):     down = master_port.message(k)  actuate(k, downs): slave_port.receive(each)
                     link.send(k, down)                         slave.command(slave_port.command())
    advance:         link.step(k)  ------------->               slave.advance()  (one period)

* :class:`SlaveStation` is the slave side: ``haptic.bilateral.Slave`` on its own scene
  (``scene_slave.xml``) plus the architecture's slave port. It is what ``haptic slave`` serves
  over UDP, and what :class:`InProcessLink` steps in the master's process.
* A *link* (:class:`Link`) carries messages: ``reset()``, ``send(k, down)``, ``step(k)`` (the
  slave's period: in process, deliver the due downs, actuate, sense, send the up), ``receive(k)``
  (the ups due by tick ``k``), ``close()``. :class:`InProcessLink` puts a
  ``haptic.tele.channel.Channel`` in each direction.
* :class:`TeleSlave` is the master's ``haptic.loop.SlaveSide``: the master port plus a link. With
  an ideal channel and position-force it reproduces ``BilateralLoop``'s same-scene slave (the
  slave's physics is stepped on its own scene instead of inside the master's).

What the master's record shows as the slave (``x_s``, ``x_s_ref``, ``F_r``) is what the newest up
message said, i.e. the slave as the master knows it, one uplink delay old.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from controllers.teleop import (
    UP_FLAG_FORCE_CLAMP,
    UP_FLAG_POSITION_CLAMP,
    architecture,
    block,
    new_up,
)
from haptic.tele.channel import Channel, ChannelParams

__all__ = ["SlaveStation", "Link", "InProcessLink", "TeleSlave", "LinkDown"]


class LinkDown(RuntimeError):
    """The slave link is gone (a dead peer, a timeout, a fault): the master must go to zero force."""


class SlaveStation:
    """The slave side of the link (module docstring): a ``Slave`` on its own scene and a slave port.

    Args:
        params: ``haptic.bilateral.BilateralParams`` (scaling, limits, sensor).
        arch: architecture name (``controllers.teleop.ARCHITECTURES``).
        dt_s: control period [s].
        environment: ``haptic.bilateral.SlaveEnvironment`` (default: the scene's, enabled).
        slave: an existing ``Slave`` with its own physics (default: ``Slave.local``).
        arch_params: keyword arguments of the architecture's ports (JSON-able: a UDP master sends
            them in its handshake), e.g. a wave impedance.
    """

    def __init__(self, params, arch: str, dt_s: float, *, environment=None, slave=None,
                 arch_params: dict | None = None) -> None:
        from haptic.bilateral import Slave

        self.slave = slave if slave is not None else Slave.local(params, dt_s, environment=environment)
        if not self.slave.own_physics:
            raise ValueError("a slave station needs a slave with its own physics (Slave.local)")
        self.arch = architecture(arch)
        self.arch_params = dict(arch_params or {})
        self.port = self.arch.SlavePort(dt_s, **self.arch_params)
        self.dt_s = dt_s
        self._pos_inverse = params.scaling.position.inverse
        self.reset()

    def reset(self) -> None:
        """Slave at home, sensor and limiters at rest, port empty."""
        self.slave.reset()
        self.port.reset()
        self._f = np.zeros(6)
        self._xref = [0.0] * 6

    def _x_s_master(self) -> np.ndarray:
        return np.asarray(self._pos_inverse(np.asarray(self.slave.pos_l, dtype=float)), dtype=float)

    def sense(self, k: int) -> np.ndarray:
        """Environment, sensor, scaling, limiter -> this tick's up message."""
        s = self.slave
        self._f = np.array(s.force_to_master(), dtype=float)
        up = new_up(k)
        up[1] = (UP_FLAG_POSITION_CLAMP if s.clamped_position else 0) + (UP_FLAG_FORCE_CLAMP if s.clamped_force else 0)
        up[2] = s.clamps
        up[3] = s.force_clamps
        block(up, "x_s")[:] = s.pos_l
        block(up, "x_s_ref")[:] = self._xref
        block(up, "f_r")[:] = s.f_r_l
        return self.port.message(k, self._f, self._x_s_master(), up)

    def actuate(self, k: int, downs) -> None:
        """Take the arrived down messages, command the servo, advance one period."""
        for d in downs:
            self.port.receive(d)
        dx = self.port.command(self._f, self._x_s_master())
        self._xref = self.slave.command([float(v) for v in dx])
        self.slave.advance()


class Link(Protocol):
    """What carries messages between the master port and a slave station (module docstring)."""

    def reset(self) -> None: ...

    def send(self, k: int, down: np.ndarray) -> None: ...

    def step(self, k: int) -> None: ...

    def receive(self, k: int) -> list: ...

    def close(self) -> None: ...


class InProcessLink:
    """A slave station in this process behind a channel in each direction."""

    def __init__(self, station: SlaveStation, down: ChannelParams | None = None, up: ChannelParams | None = None) -> None:
        self.station = station
        self.down = Channel(down or ChannelParams(), station.dt_s)
        self.up = Channel(up or ChannelParams(), station.dt_s)
        self.reset()

    def reset(self) -> None:
        self.station.reset()
        self.down.reset()
        self.up.reset()
        self.up.send(0, self.station.sense(0))

    def send(self, k: int, down: np.ndarray) -> None:
        self.down.send(k, down)

    def step(self, k: int) -> None:
        st = self.station
        st.actuate(k, self.down.receive(k))
        self.up.send(k + 1, st.sense(k + 1))

    def receive(self, k: int) -> list:
        return self.up.receive(k)

    def close(self) -> None:
        pass

    def stats(self) -> dict:
        return {"down": self.down.stats(), "up": self.up.stats()}


class TeleSlave:
    """The master's ``SlaveSide`` across a link (module docstring).

    Args:
        arch: architecture name.
        link: an :class:`InProcessLink` or a UDP link to ``haptic slave``.
        dt_s: control period [s].
        arch_params: keyword arguments of the architecture's ports (the same as the station's).
    """

    def __init__(self, arch: str, link, dt_s: float, *, arch_params: dict | None = None) -> None:
        self.arch = architecture(arch)
        self.arch_params = dict(arch_params or {})
        self.port = self.arch.MasterPort(dt_s, **self.arch_params)
        self.link = link
        self.dt_s = dt_s
        self.on_advance = None
        """Optional ``f(k)`` called after each tick's link step (an in-process run's metrics read the
        station's own state there, on the slave's time base)."""
        self.reset()

    def reset(self) -> None:
        self.link.reset()
        self.port.reset()
        self.k = 0
        self.pos_l = [0.0] * 6
        self.f_r_l = [0.0] * 6
        self._xref = [0.0] * 6
        self.clamped_position = False
        self.clamped_force = False
        self.clamps = 0
        self.force_clamps = 0

    def force_to_master(self) -> list:
        newest = None
        for up in self.link.receive(self.k):
            if self.port.receive(up):
                newest = up
        if newest is not None:
            flags = int(newest[1])
            self.clamped_position = bool(flags & UP_FLAG_POSITION_CLAMP)
            self.clamped_force = bool(flags & UP_FLAG_FORCE_CLAMP)
            self.clamps, self.force_clamps = int(newest[2]), int(newest[3])
            self.pos_l = block(newest, "x_s").tolist()
            self.f_r_l = block(newest, "f_r").tolist()
            self._xref = block(newest, "x_s_ref").tolist()
        else:
            self.clamped_position = self.clamped_force = False
        return self.port.force().tolist()

    def command(self, dx_m: list) -> list:
        self.link.send(self.k, self.port.message(self.k, dx_m))
        return self._xref

    def advance(self) -> None:
        self.link.step(self.k)
        if self.on_advance is not None:
            self.on_advance(self.k)
        self.k += 1

    def close(self) -> None:
        self.link.close()
