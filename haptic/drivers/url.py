"""Device URLs and the pulse-plant adapter used by ``haptic pulses --device URL``.

URLs:

* ``sim://`` -- the in-process MuJoCo master (lockstep). Query options: ``friction=stiction|smooth|none``,
  ``realtime=1`` (wall-clock pacing), ``period_s=4e-4``, ``batch=4`` (the device steps 4 periods
  back to back with the newest command and answers them in a row, as the free-running emulator
  does, deterministically).
* ``udp://host:port`` -- a device speaking ``docs/protocol.md`` (e.g. ``haptic device-emulator``).
  Options: ``ttl_ms=50``, ``loss=0.1`` (injected on outgoing datagrams), ``delay_ms=20``,
  ``link_timeout_ms=100``, ``key_file=PATH`` (shared key of a device served beyond loopback:
  every datagram then carries an HMAC; required there), ``max_lag_ms`` (round trip above which
  the device's STATEs lag: FAULT(LATE_STATE); default 10 free-running, 25 lockstep),
  ``state_age_ms=10`` (a COMMAND is powered only while the newest STATE is younger).
* ``replay://PATH.npz`` -- a recorded session (``haptic run --record``).
"""

from __future__ import annotations

import math
from urllib.parse import parse_qs, urlsplit

import numpy as np

from haptic.drivers.faults import LinkFaults
from haptic.drivers.safety import SafeDevice, SafetyLimits
from haptic.drivers.types import DeviceBackend, N_AXES

__all__ = ["backend_from_url", "open_device", "DevicePulsePlant", "pulse_plant_from_url"]


def _query(url: str) -> dict[str, str]:
    q = urlsplit(url).query
    return {k: v[-1] for k, v in parse_qs(q, keep_blank_values=True).items()}


def _float(q: dict, key: str, default: float) -> float:
    if key not in q:
        return default
    try:
        v = float(q[key])
    except ValueError as exc:
        raise ValueError(f"URL option {key}={q[key]!r} is not a number") from exc
    if not math.isfinite(v):
        raise ValueError(f"URL option {key}={q[key]!r} must be finite")
    return v


def backend_from_url(url: str, *, faults: LinkFaults | None = None) -> DeviceBackend:
    """Build (not open) the backend a URL names.

    Args:
        url: ``sim://...``, ``udp://host:port...`` or ``replay://path``.
        faults: link fault injection for ``udp://`` (overrides ``loss=`` / ``delay_ms=``).

    Raises:
        ValueError: unknown scheme or bad option.
    """
    scheme = url.split("://", 1)[0] if "://" in url else ""
    q = _query(url)
    if scheme == "sim":
        from haptic.drivers.sim import SimBackend
        from haptic.params import CONTROL_PERIOD_S

        batch = _float(q, "batch", 1.0)
        if batch != int(batch):
            raise ValueError(f"URL option batch={q['batch']!r} must be a whole number of periods")
        return SimBackend(friction=q.get("friction", "stiction"), realtime=q.get("realtime", "0") in ("1", "true"),
                          control_period_s=_float(q, "period_s", CONTROL_PERIOD_S), batch=int(batch))
    if scheme == "udp":
        from haptic.drivers.udp import UdpBackend, parse_udp_url

        host, port = parse_udp_url(url)
        if faults is None and ("loss" in q or "delay_ms" in q):
            faults = LinkFaults(loss=_float(q, "loss", 0.0), delay_s=_float(q, "delay_ms", 0.0) * 1e-3)
        key = None
        if "key_file" in q:
            from haptic.drivers.protocol import load_key

            key = load_key(q["key_file"])
        return UdpBackend(host, port, ttl_s=_float(q, "ttl_ms", 50.0) * 1e-3,
                          link_timeout_s=_float(q, "link_timeout_ms", 100.0) * 1e-3, faults=faults, key=key,
                          max_lag_s=_float(q, "max_lag_ms", 10.0) * 1e-3,
                          lockstep_max_lag_s=_float(q, "max_lag_ms", 25.0) * 1e-3,
                          max_state_age_s=_float(q, "state_age_ms", 10.0) * 1e-3)
    if scheme == "replay":
        from haptic.drivers.replay import ReplayBackend

        path = url[len("replay://"):].split("?", 1)[0]
        return ReplayBackend(path, loop=q.get("loop", "0") in ("1", "true"))
    raise ValueError(f"unknown device URL {url!r}; use sim://, udp://host:port or replay://file.npz")


def open_device(url: str, limits: SafetyLimits | None = None, *, faults: LinkFaults | None = None) -> SafeDevice:
    """Open the device a URL names under the safety layer (state DISABLED, zero effort).

    Over a network the default command TTL is the backend's (50 ms) unless ``limits`` says otherwise.
    """
    backend = backend_from_url(url, faults=faults)
    if limits is None:
        ttl = getattr(backend, "ttl_s", None)
        limits = SafetyLimits(command_ttl_s=ttl) if ttl else SafetyLimits()
    return SafeDevice(backend, limits).open()


class DevicePulsePlant:
    """A ``PulsePlant`` (docs/architecture.md) backed by a driver: one axis, the others at zero.

    Every ``step`` commands the effort through the safety layer and runs one servo tick, so the
    force the mechanism gets is exactly what the safety layer lets through. ``reset()`` sends the
    device home, enables it and runs the ramp-in with zero command (the handle stays at rest), so
    the experiment starts at full authority.

    Args:
        device: an open ``SafeDevice``.
        axis: index into ``AXIS_NAMES``.
        name: label (the URL).
    """

    def __init__(self, device: SafeDevice, axis: int = 0, name: str = "device") -> None:
        if not 0 <= axis < N_AXES:
            raise ValueError(f"axis must be in 0..{N_AXES - 1}, got {axis!r}")
        self.device = device
        self.axis = axis
        self.name = name
        self.dt_s = device.spec.period_s
        self._effort = np.zeros(N_AXES)
        self._vel = 0.0

    def reset(self) -> None:
        dev = self.device
        dev.disable()
        dev.backend.reset()
        dev.clear_fault()
        dev.enable()
        ramp_ticks = int(math.ceil(dev.limits.ramp_in_s / self.dt_s)) + 1
        zero = self._effort * 0.0
        for _ in range(ramp_ticks):
            dev.command(zero)
            dev.tick()
        # back to the home pose with the ramp complete: the offset force may have crept the handle
        s = dev.sample
        self._vel = float(s.joint_vel[self.axis]) if s.valid else math.nan

    def step(self, force_n: float) -> float:
        e = self._effort
        e[self.axis] = force_n
        dev = self.device
        dev.command(e)
        s = dev.tick()
        self._vel = float(s.joint_vel[self.axis])
        return float(s.joint_pos[self.axis])

    @property
    def velocity_m_per_s(self) -> float:
        return self._vel

    def stats(self) -> dict:
        """Safety-layer and driver (link) statistics."""
        return self.device.stats()

    def close(self) -> None:
        self.device.close()


def pulse_plant_from_url(url: str, axis: int = 0) -> DevicePulsePlant:
    """A ``PulsePlant`` on ``axis`` of the device at ``url`` (``sim://``, ``udp://host:port``).

    Raises:
        DeviceConnectionError: the device did not answer.
        ValueError: bad URL.
    """
    dev = open_device(url)
    if hasattr(dev.backend, "wait_for_new"):
        # The pulse loop is not paced by a clock: against a free-running network device it steps
        # once per new device sample (read() waits for it), so one step is one device period.
        dev.backend.wait_for_new = True
    try:
        return DevicePulsePlant(dev, axis=axis, name=url)
    except Exception:
        dev.close()
        raise

