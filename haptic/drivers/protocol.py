"""UDP wire protocol between a host driver and a device (see ``docs/protocol.md``).

Every datagram is ``header (20 bytes) | payload | crc32 (4 bytes)``, little-endian:

==========  ======  ==============================================================
field       type    meaning
==========  ======  ==============================================================
magic       u16     ``0x4850`` ("HP")
version     u8      ``PROTOCOL_VERSION`` (1); other versions are dropped
type        u8      ``MsgType``
length      u16     payload length in bytes (must equal the type's fixed size)
flags       u16     reserved, 0
seq         u32     sender's sequence number, +1 per datagram of this type
t_send_us   u64     sender's monotonic clock when sent [us]
payload     ...     per type, below
crc32       u32     ``zlib.crc32`` of header + payload
==========  ======  ==============================================================

``decode`` never raises: a datagram that is too short, too long, of an unknown type or version,
with a wrong length, a bad CRC or any non-finite float is rejected with a reason string. Values
are float64 SI (m, rad, s, N, N m) in ``AXIS_NAMES`` order.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PROTOCOL_VERSION",
    "MAGIC",
    "MsgType",
    "ControlOp",
    "HEADER",
    "CRC",
    "PAYLOAD_SIZES",
    "Hello",
    "Info",
    "Command",
    "State",
    "Control",
    "encode_hello",
    "encode_info",
    "encode_command",
    "encode_state",
    "encode_control",
    "decode",
    "packet_size",
]

PROTOCOL_VERSION: int = 1
MAGIC: int = 0x4850

HEADER = struct.Struct("<HBBHHIQ")
"""magic, version, type, payload length, flags, seq, t_send_us (20 bytes)."""
CRC = struct.Struct("<I")
"""CRC32 trailer (4 bytes)."""


class MsgType(enum.IntEnum):
    """Datagram types."""

    HELLO = 1
    """host -> device: open a session; the device answers INFO and starts streaming STATE to the sender."""
    INFO = 2
    """device -> host: the device specification."""
    COMMAND = 3
    """host -> device: effort command with its time-to-live."""
    STATE = 4
    """device -> host: one servo tick of state."""
    CONTROL = 5
    """host -> device: reset / e-stop / clear / bye."""


class ControlOp(enum.IntEnum):
    """Operations carried by CONTROL datagrams."""

    RESET = 1
    """Simulated devices only: back to the home pose (STATE.epoch increments)."""
    ESTOP = 2
    """Latch the device-side e-stop (zero effort until CLEAR)."""
    CLEAR = 3
    """Clear device-side faults."""
    BYE = 4
    """End the session; the device zeroes its effort and stops streaming."""


_INFO = struct.Struct("<dB3x6d6d6d2d32s")
_COMMAND = struct.Struct("<IB3x6d")
_STATE = struct.Struct("<QQIIII24d")
_CONTROL = struct.Struct("<B3xI")

PAYLOAD_SIZES: dict[MsgType, int] = {
    MsgType.HELLO: 0,
    MsgType.INFO: _INFO.size,
    MsgType.COMMAND: _COMMAND.size,
    MsgType.STATE: _STATE.size,
    MsgType.CONTROL: _CONTROL.size,
}
"""Fixed payload size of each type [bytes]."""

#: ``COMMAND.flags`` bit: actuators powered (0: the device must output zero effort).
COMMAND_POWER: int = 1
#: ``STATE.status`` bits (device-side fault causes, ``haptic.drivers.FaultCause`` values).
_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF


def packet_size(msg_type: MsgType) -> int:
    """Total datagram size of ``msg_type`` [bytes]: header + payload + CRC."""
    return HEADER.size + PAYLOAD_SIZES[msg_type] + CRC.size


@dataclass(frozen=True, slots=True)
class Hello:
    """HELLO datagram."""

    seq: int
    t_send_us: int


@dataclass(frozen=True, slots=True)
class Info:
    """INFO datagram: the device specification."""

    seq: int
    t_send_us: int
    rate_hz: float
    """Nominal servo rate [Hz]."""
    lockstep: bool
    """True: the device steps once per COMMAND and answers it with one STATE."""
    effort_limit: tuple[float, ...]
    """(6,) peak effort [N, N m]."""
    workspace_lo: tuple[float, ...]
    """(6,) lower joint limits [m, rad]."""
    workspace_hi: tuple[float, ...]
    """(6,) upper joint limits [m, rad]."""
    max_force_n: float
    max_torque_n_m: float
    name: str


@dataclass(frozen=True, slots=True)
class Command:
    """COMMAND datagram."""

    seq: int
    t_send_us: int
    ttl_us: int
    """Time-to-live from arrival at the device [us]."""
    powered: bool
    """Actuators powered; False means zero effort whatever ``effort`` says."""
    effort: tuple[float, ...]
    """(6,) generalized effort [N, N m]."""


@dataclass(frozen=True, slots=True)
class State:
    """STATE datagram."""

    seq: int
    t_send_us: int
    t_device_us: int
    """Device clock of the sample [us] (simulation time for the emulator)."""
    t_echo_us: int
    """``t_send_us`` of the newest COMMAND the device received (0: none yet) -- for the RTT."""
    echo_hold_us: int
    """Time between that COMMAND's arrival and this STATE's send [us]."""
    status: int
    """Device-side fault bits (``FaultCause`` values: DEVICE_WATCHDOG, ESTOP, ...)."""
    epoch: int
    """Number of RESETs the device executed."""
    cmd_seq: int
    """seq of the newest COMMAND the device applied."""
    values: tuple[float, ...]
    """24 floats: joint_pos (6), joint_vel (6), wrench_measured (6), wrench_applied (6)."""


@dataclass(frozen=True, slots=True)
class Control:
    """CONTROL datagram."""

    seq: int
    t_send_us: int
    op: ControlOp
    nonce: int


def _frame(msg_type: MsgType, seq: int, t_send_us: int, payload: bytes) -> bytes:
    head = HEADER.pack(MAGIC, PROTOCOL_VERSION, int(msg_type), len(payload), 0, seq & _U32, t_send_us & _U64)
    body = head + payload
    return body + CRC.pack(zlib.crc32(body))


def encode_hello(seq: int, t_send_us: int) -> bytes:
    """HELLO datagram (24 bytes)."""
    return _frame(MsgType.HELLO, seq, t_send_us, b"")


def encode_info(seq: int, t_send_us: int, *, rate_hz: float, lockstep: bool, effort_limit, workspace_lo,
                workspace_hi, max_force_n: float, max_torque_n_m: float, name: str) -> bytes:
    """INFO datagram."""
    payload = _INFO.pack(rate_hz, 1 if lockstep else 0, *effort_limit, *workspace_lo, *workspace_hi,
                         max_force_n, max_torque_n_m, name.encode("utf-8")[:32])
    return _frame(MsgType.INFO, seq, t_send_us, payload)


def encode_command(seq: int, t_send_us: int, effort, *, ttl_us: int, powered: bool) -> bytes:
    """COMMAND datagram (80 bytes); ``effort`` is (6,) [N, N m]."""
    payload = _COMMAND.pack(min(max(int(ttl_us), 0), _U32), COMMAND_POWER if powered else 0, *effort)
    return _frame(MsgType.COMMAND, seq, t_send_us, payload)


def encode_state(seq: int, t_send_us: int, *, t_device_us: int, t_echo_us: int, echo_hold_us: int, status: int,
                 epoch: int, cmd_seq: int, values) -> bytes:
    """STATE datagram (248 bytes); ``values`` is 24 floats (see ``State.values``)."""
    payload = _STATE.pack(t_device_us & _U64, t_echo_us & _U64, min(max(echo_hold_us, 0), _U32), status & _U32,
                          epoch & _U32, cmd_seq & _U32, *values)
    return _frame(MsgType.STATE, seq, t_send_us, payload)


def encode_control(seq: int, t_send_us: int, op: ControlOp, nonce: int = 0) -> bytes:
    """CONTROL datagram (32 bytes)."""
    return _frame(MsgType.CONTROL, seq, t_send_us, _CONTROL.pack(int(op), nonce & _U32))


def _finite(values) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


def decode(data: bytes):
    """Parse one datagram.

    Args:
        data: the datagram bytes (any content).

    Returns:
        ``(packet, "")`` with a ``Hello``/``Info``/``Command``/``State``/``Control``, or
        ``(None, reason)`` for anything malformed. Never raises.
    """
    try:
        n = len(data)
        if n < HEADER.size + CRC.size:
            return None, "short"
        magic, version, mtype, length, _flags, seq, t_send = HEADER.unpack_from(data, 0)
        if magic != MAGIC:
            return None, "magic"
        if version != PROTOCOL_VERSION:
            return None, "version"
        try:
            kind = MsgType(mtype)
        except ValueError:
            return None, "type"
        if length != PAYLOAD_SIZES[kind] or n != HEADER.size + length + CRC.size:
            return None, "length"
        (crc,) = CRC.unpack_from(data, n - CRC.size)
        if crc != zlib.crc32(memoryview(data)[: n - CRC.size]):
            return None, "crc"
        off = HEADER.size
        if kind is MsgType.STATE:
            f = _STATE.unpack_from(data, off)
            vals = f[6:]
            if not _finite(vals):
                return None, "nan"
            return State(seq, t_send, f[0], f[1], f[2], f[3], f[4], f[5], vals), ""
        if kind is MsgType.COMMAND:
            f = _COMMAND.unpack_from(data, off)
            effort = f[2:]
            if not _finite(effort):
                return None, "nan"
            return Command(seq, t_send, f[0], bool(f[1] & COMMAND_POWER), effort), ""
        if kind is MsgType.HELLO:
            return Hello(seq, t_send), ""
        if kind is MsgType.CONTROL:
            op, nonce = _CONTROL.unpack_from(data, off)
            try:
                return Control(seq, t_send, ControlOp(op), nonce), ""
            except ValueError:
                return None, "op"
        f = _INFO.unpack_from(data, off)
        nums = f[2:22]
        if not (_finite(nums) and _finite(f[:1])):
            return None, "nan"
        name = f[22].split(b"\0", 1)[0].decode("utf-8", errors="replace")
        return Info(seq, t_send, f[0], bool(f[1]), f[2:8], f[8:14], f[14:20], f[20], f[21], name), ""
    except Exception:  # noqa: BLE001 -- a parser for untrusted bytes must never raise
        return None, "error"


def state_arrays(state: State) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split ``State.values`` into joint_pos, joint_vel, wrench_measured, wrench_applied (each (6,))."""
    v = np.asarray(state.values, dtype=np.float64)
    return v[0:6], v[6:12], v[12:18], v[18:24]
