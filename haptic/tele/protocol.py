"""UDP wire protocol of the tele link, version 1: the master (``haptic.tele.udp.UdpLink``) and the
slave station (``haptic slave``, ``haptic.tele.server``). Byte tables: ``docs/slave-protocol.md``.

Every datagram is ``header (24 bytes) | payload | trailer``, little-endian, framed as the device
protocol's (``haptic.drivers.protocol``: the same header layout, CRC32 or truncated HMAC-SHA256
trailer, ``load_key``) with a magic of its own, so a device datagram is never read as a slave one:

==========  ======  ================================================================================
field       type    meaning
==========  ======  ================================================================================
magic       u16     ``MAGIC`` = 0x4C53; on the wire the bytes ``53 4C`` ("SL")
version     u8      ``PROTOCOL_VERSION`` (1)
type        u8      ``MsgType``
length      u16     payload length (fixed per type; UP: 16 + count x 8 x UP_LEN)
flags       u16     bit 0 ``FLAG_AUTH``: the trailer is an HMAC; other bits reserved (0)
seq         u32     per type and sender, rules in docs/slave-protocol.md
t_send_us   u64     sender's monotonic clock [us]
session     u32     session token granted in INFO (0 in HELLO and REFUSE)
==========  ======  ================================================================================

The payload of DOWN and UP is the architecture's message (``controllers.teleop``: float64
vectors of ``DOWN_LEN`` / ``UP_LEN``), so a lockstep run across UDP is bit for bit the in-process one.

``decode`` never raises: anything too short or long, of another magic, version or type, with
reserved bits or pad bytes set, a bad CRC / MAC, a missing MAC where a key is configured, a
non-finite number, or a message value beyond +-``MAX_ABS`` (1e9) is ``(None, reason)``.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import json
import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from controllers.teleop import DOWN_LEN, UP_LEN
from haptic.drivers.protocol import CRC, FLAG_AUTH, HEADER, MAC_SIZE, load_key

__all__ = [
    "PROTOCOL_VERSION", "MAGIC", "MsgType", "ControlOp", "RefuseCode", "ENVIRONMENTS", "ACK_RESET",
    "UP_PER_DATAGRAM", "MAX_PARTS", "ARCH_PARAMS_MAX", "STATUS_HOLD", "STATUS_REST", "DOWN_HAS_MSG",
    "Hello", "Info", "Down", "Up", "Control", "Refuse", "encode_hello", "encode_info", "encode_down",
    "encode_up", "encode_control", "encode_refuse", "decode", "packet_size", "load_key", "parse_arch_params",
    "HEADER", "MAC_SIZE", "CRC", "FLAG_AUTH", "MAX_TTL_US", "MIN_TTL_US",
]

PROTOCOL_VERSION: int = 1
MAGIC: int = 0x4C53
"""u16 magic; little-endian on the wire: the first two bytes of every datagram are 0x53 0x4C ("SL")."""

#: environment codes of HELLO (the slave's contact environment, scene_slave.xml's parameters)
ENVIRONMENTS: tuple[str, ...] = ("free", "wall", "sample", "scene")
"""0 free space (no contact), 1 the stiff wall only, 2 the soft sample only, 3 both (the scene's)."""

ACK_RESET: int = 0xFFFFFFFF
"""UP.ack of the answer to a RESET (and, in real time, of UPs before the epoch's first DOWN)."""
UP_PER_DATAGRAM: int = 3
"""Most up messages in one UP datagram (3 x 368 bytes: every datagram fits a 1500-byte MTU)."""
MAX_PARTS: int = 255
"""Most UP datagrams one answer may take (u8)."""
ARCH_PARAMS_MAX: int = 448
"""Bytes of HELLO's arch_params field (UTF-8 JSON object, NUL padded)."""
MIN_TTL_US: int = 1_000
MAX_TTL_US: int = 2_000_000
"""HELLO.ttl_us range [us]: 1 ms to 2 s."""

STATUS_HOLD: int = 0x01
"""UP.status: the master was silent beyond its TTL; the servo holds its last reference."""
STATUS_REST: int = 0x02
"""UP.status: silent beyond twice the TTL; the servo went back to rest and the epoch is over."""
DOWN_HAS_MSG: int = 0x01
"""DOWN.flags: the datagram carries a down message (0: a step without one, e.g. an invalid master sample)."""


class MsgType(enum.IntEnum):
    HELLO = 1
    """master -> slave: ask for a session with a configuration; answered by INFO or REFUSE."""
    INFO = 2
    """slave -> master: session granted (token in the header), the slave's mode and fault injection."""
    DOWN = 3
    """master -> slave: one master period's message."""
    UP = 4
    """slave -> master: the up messages due (through the slave's channel model), one part of an answer."""
    CONTROL = 5
    """master -> slave: RESET (new epoch) or BYE."""
    REFUSE = 6
    """slave -> master: why a datagram was not accepted, in words."""


class ControlOp(enum.IntEnum):
    RESET = 1
    """Station and channels at rest, epoch + 1; answered by UP(ack = ACK_RESET)."""
    BYE = 2
    """End the session; the station goes to rest."""


class RefuseCode(enum.IntEnum):
    VERSION = 1
    BUSY = 2
    NO_SESSION = 3
    BAD_CONFIG = 4
    AUTH = 5
    BAD_FIELD = 6


_HELLO = struct.Struct(f"<IHHB3sId4d32sH2s{ARCH_PARAMS_MAX}s")
_INFO = struct.Struct("<IB3sdIIdddI32s")
_DOWN_HEAD = struct.Struct("<IB3s")
_DOWN_VALUES = struct.Struct(f"<{DOWN_LEN}d")
_UP_HEAD = struct.Struct("<IIIBBBB")
_UP_ONE = 8 * UP_LEN
_CONTROL = struct.Struct("<B3sII")
_REFUSE = struct.Struct("<HHI120s")
_PAD2, _PAD3 = b"\0\0", b"\0\0\0"
_U32 = 0xFFFFFFFF
_U64 = 0xFFFFFFFFFFFFFFFF

PAYLOAD_SIZES = {
    MsgType.HELLO: _HELLO.size, MsgType.INFO: _INFO.size, MsgType.DOWN: _DOWN_HEAD.size + _DOWN_VALUES.size,
    MsgType.CONTROL: _CONTROL.size, MsgType.REFUSE: _REFUSE.size,
}
"""Fixed payload sizes [bytes]; UP's is ``16 + count * 8 * UP_LEN`` (count 0..3)."""


def packet_size(msg_type: MsgType, *, auth: bool = False, count: int = 0) -> int:
    """Datagram size [bytes] of ``msg_type`` (UP: with ``count`` up messages)."""
    n = _UP_HEAD.size + count * _UP_ONE if msg_type is MsgType.UP else PAYLOAD_SIZES[msg_type]
    return HEADER.size + n + (MAC_SIZE if auth else CRC.size)


# ------------------------------------------------------------------------------------------ messages
@dataclass(frozen=True, slots=True)
class Hello:
    seq: int
    t_send_us: int
    nonce: int
    """Master-chosen random value, echoed in INFO."""
    down_len: int
    up_len: int
    """The message layout the master uses (``controllers.teleop.DOWN_LEN`` / ``UP_LEN``)."""
    environment: int
    """Index into ``ENVIRONMENTS``."""
    ttl_us: int
    """The master's time-to-live [us]: silence beyond it is link down at both ends."""
    dt_s: float
    """Control period [s]; must be the slave's."""
    alpha_p: float
    alpha_p_rot: float
    alpha_f: float
    alpha_f_rot: float
    """Position scaling master -> slave (translation, rotation) and force scaling slave -> master."""
    architecture: str
    arch_params: str
    """JSON object (text) of the ports' keyword arguments."""
    session: int = 0


@dataclass(frozen=True, slots=True)
class Info:
    seq: int
    t_send_us: int
    hello_nonce: int
    lockstep: bool
    rate_hz: float
    ttl_us: int
    session_timeout_us: int
    delay_ms: float
    loss: float
    jitter_ms: float
    seed: int
    name: str
    session: int = 0


@dataclass(frozen=True, slots=True)
class Down:
    seq: int
    """The master's tick (equals ``values[0]`` when ``has_msg``)."""
    t_send_us: int
    epoch: int
    has_msg: bool
    values: tuple
    """``DOWN_LEN`` floats (zeros without a message)."""
    session: int = 0


@dataclass(frozen=True, slots=True)
class Up:
    seq: int
    t_send_us: int
    epoch: int
    ack: int
    """Lockstep: the DOWN seq this answers (``ACK_RESET``: the RESET); real time: the newest DOWN seq."""
    slave_tick: int
    part: int
    parts: int
    status: int
    ups: tuple
    """``count`` tuples of ``UP_LEN`` floats."""
    session: int = 0


@dataclass(frozen=True, slots=True)
class Control:
    seq: int
    t_send_us: int
    op: ControlOp
    nonce: int
    epoch: int
    session: int = 0


@dataclass(frozen=True, slots=True)
class Refuse:
    seq: int
    t_send_us: int
    code: RefuseCode
    detail: int
    text: str
    session: int = 0


# ------------------------------------------------------------------------------------------ encode
def _frame(msg_type: MsgType, seq: int, t_send_us: int, payload: bytes, session: int, key: bytes | None) -> bytes:
    flags = FLAG_AUTH if key else 0
    head = HEADER.pack(MAGIC, PROTOCOL_VERSION, int(msg_type), len(payload), flags, seq & _U32, t_send_us & _U64,
                       session & _U32)
    body = head + payload
    if key:
        return body + hmac.new(key, body, hashlib.sha256).digest()[:MAC_SIZE]
    return body + CRC.pack(zlib.crc32(body))


def _text(s: str, n: int) -> bytes:
    b = s.encode("utf-8")[:n]
    return b.ljust(n, b"\0")


def encode_hello(seq: int, t_send_us: int, *, nonce: int, environment: int, ttl_us: int, dt_s: float,
                 alpha_p: float, alpha_p_rot: float, alpha_f: float, alpha_f_rot: float, architecture: str,
                 arch_params: str = "{}", down_len: int = DOWN_LEN, up_len: int = UP_LEN,
                 key: bytes | None = None) -> bytes:
    """HELLO (568 bytes, 580 authenticated). ``arch_params`` is JSON text of at most ``ARCH_PARAMS_MAX`` bytes."""
    ap = arch_params.encode("utf-8")
    if len(ap) > ARCH_PARAMS_MAX:
        raise ValueError(f"arch_params is {len(ap)} bytes of JSON; the handshake carries at most {ARCH_PARAMS_MAX}")
    arch = architecture.encode("ascii")
    if len(arch) > 32:
        raise ValueError(f"architecture name {architecture!r} is longer than 32 bytes")
    payload = _HELLO.pack(nonce & _U32, down_len, up_len, environment & 0xFF, _PAD3, ttl_us & _U32, dt_s, alpha_p,
                          alpha_p_rot, alpha_f, alpha_f_rot, arch.ljust(32, b"\0"), len(ap), _PAD2,
                          ap.ljust(ARCH_PARAMS_MAX, b"\0"))
    return _frame(MsgType.HELLO, seq, t_send_us, payload, 0, key)


def encode_info(seq: int, t_send_us: int, *, hello_nonce: int, lockstep: bool, rate_hz: float, ttl_us: int,
                session_timeout_us: int, delay_ms: float = 0.0, loss: float = 0.0, jitter_ms: float = 0.0,
                seed: int = 0, name: str = "haptic-slave", session: int = 0, key: bytes | None = None) -> bytes:
    """INFO (112 bytes, 124 authenticated)."""
    payload = _INFO.pack(hello_nonce & _U32, 1 if lockstep else 0, _PAD3, rate_hz, ttl_us & _U32,
                         session_timeout_us & _U32, delay_ms, loss, jitter_ms, seed & _U32, _text(name, 32))
    return _frame(MsgType.INFO, seq, t_send_us, payload, session, key)


def encode_down(seq: int, t_send_us: int, *, epoch: int, values=None, session: int = 0,
                key: bytes | None = None) -> bytes:
    """DOWN (308 bytes, 320 authenticated); ``values`` is a down message (None: a step without one)."""
    if values is None:
        vals = (0.0,) * DOWN_LEN
        flags = 0
    else:
        vals = tuple(float(v) for v in values)
        flags = DOWN_HAS_MSG
    payload = _DOWN_HEAD.pack(epoch & _U32, flags, _PAD3) + _DOWN_VALUES.pack(*vals)
    return _frame(MsgType.DOWN, seq, t_send_us, payload, session, key)


def encode_up(seq: int, t_send_us: int, *, epoch: int, ack: int, slave_tick: int, part: int = 0, parts: int = 1,
              status: int = 0, ups=(), session: int = 0, key: bytes | None = None) -> bytes:
    """UP with 0..3 up messages (44 + 368 per message bytes; 12 more authenticated)."""
    ups = list(ups)
    if len(ups) > UP_PER_DATAGRAM:
        raise ValueError(f"an UP datagram carries at most {UP_PER_DATAGRAM} up messages, got {len(ups)}")
    body = b"".join(struct.pack(f"<{UP_LEN}d", *(float(v) for v in u)) for u in ups)
    payload = _UP_HEAD.pack(epoch & _U32, ack & _U32, slave_tick & _U32, part & 0xFF, parts & 0xFF, len(ups),
                            status & 0xFF) + body
    return _frame(MsgType.UP, seq, t_send_us, payload, session, key)


def encode_control(seq: int, t_send_us: int, op: ControlOp, *, nonce: int, epoch: int, session: int = 0,
                   key: bytes | None = None) -> bytes:
    """CONTROL (40 bytes, 52 authenticated)."""
    return _frame(MsgType.CONTROL, seq, t_send_us, _CONTROL.pack(int(op), _PAD3, nonce & _U32, epoch & _U32),
                  session, key)


def encode_refuse(seq: int, t_send_us: int, code: RefuseCode, text: str, detail: int = 0, *,
                  key: bytes | None = None) -> bytes:
    """REFUSE (156 bytes, 168 authenticated); the header's session is always 0."""
    return _frame(MsgType.REFUSE, seq, t_send_us, _REFUSE.pack(int(code), 0, detail & _U32, _text(text, 120)), 0, key)


# ------------------------------------------------------------------------------------------ decode
def _finite(vals) -> bool:
    for v in vals:
        if not math.isfinite(v):
            return False
    return True


MAX_ABS: float = 1.0e9
"""Largest magnitude of any value of a down or up message: anything beyond is a broken or hostile peer."""


def _bounded(vals) -> bool:
    for v in vals:
        if not -MAX_ABS <= v <= MAX_ABS:  # NaN fails too
            return False
    return True


def _nul_padded(raw: bytes) -> str | None:
    """The text before the first NUL, or None when anything but NULs follows it / it is not UTF-8."""
    head, _, tail = raw.partition(b"\0")
    if tail.strip(b"\0"):
        return None
    try:
        return head.decode("utf-8")
    except UnicodeDecodeError:
        return None


def decode(data: bytes, key: bytes | None = None):
    """Parse one datagram: ``(message, "")`` or ``(None, reason)``; never raises."""
    try:
        n = len(data)
        if n < HEADER.size + CRC.size:
            return None, "short"
        magic, version, mtype, length, flags, seq, t_send, session = HEADER.unpack_from(data, 0)
        if magic != MAGIC:
            return None, "magic"
        if version != PROTOCOL_VERSION:
            return None, "version"
        try:
            kind = MsgType(mtype)
        except ValueError:
            return None, "type"
        if flags & ~FLAG_AUTH:
            return None, "header_flags"
        auth = bool(flags & FLAG_AUTH)
        if auth != bool(key):
            return None, "auth"
        trailer = MAC_SIZE if auth else CRC.size
        if kind is MsgType.UP:
            if length < _UP_HEAD.size or (length - _UP_HEAD.size) % _UP_ONE:
                return None, "length"
        elif length != PAYLOAD_SIZES[kind]:
            return None, "length"
        if n != HEADER.size + length + trailer:
            return None, "length"
        body = memoryview(data)[: n - trailer]
        if auth:
            mac = hmac.new(key, body, hashlib.sha256).digest()[:MAC_SIZE]
            if not hmac.compare_digest(mac, bytes(data[n - trailer:])):
                return None, "mac"
        else:
            (crc,) = CRC.unpack_from(data, n - trailer)
            if crc != zlib.crc32(body):
                return None, "crc"
        off = HEADER.size
        if kind is MsgType.DOWN:
            epoch, fl, pad = _DOWN_HEAD.unpack_from(data, off)
            if fl & ~DOWN_HAS_MSG or pad != _PAD3:
                return None, "flags"
            vals = _DOWN_VALUES.unpack_from(data, off + _DOWN_HEAD.size)
            if not _finite(vals):
                return None, "nan"
            if not _bounded(vals):
                return None, "range"
            has = bool(fl & DOWN_HAS_MSG)
            if has and vals[0] != seq:
                return None, "seq_mismatch"  # the message's own tick is the datagram's seq
            if not has and any(vals):
                return None, "flags"
            return Down(seq, t_send, epoch, has, vals, session), ""
        if kind is MsgType.UP:
            epoch, ack, tick, part, parts, count, status = _UP_HEAD.unpack_from(data, off)
            if count != (length - _UP_HEAD.size) // _UP_ONE or count > UP_PER_DATAGRAM:
                return None, "length"
            if not (parts >= 1 and part < parts) or status & ~(STATUS_HOLD | STATUS_REST):
                return None, "flags"
            ups = tuple(struct.unpack_from(f"<{UP_LEN}d", data, off + _UP_HEAD.size + i * _UP_ONE) for i in range(count))
            for u in ups:
                if not _finite(u):
                    return None, "nan"
                if not _bounded(u):
                    return None, "range"
            return Up(seq, t_send, epoch, ack, tick, part, parts, status, ups, session), ""
        if kind is MsgType.HELLO:
            f = _HELLO.unpack_from(data, off)
            (nonce, dl, ul, env, pad, ttl, dt, ap, apr, af, afr, arch_raw, ap_len, pad2, ap_raw) = f
            if pad != _PAD3 or pad2 != _PAD2:
                return None, "flags"
            if not _finite((dt, ap, apr, af, afr)):
                return None, "nan"
            arch = _nul_padded(arch_raw)
            if arch is None or not arch.isascii():
                return None, "text"
            if ap_len > ARCH_PARAMS_MAX or ap_raw[ap_len:].strip(b"\0"):
                return None, "text"
            try:
                params = ap_raw[:ap_len].decode("utf-8")
            except UnicodeDecodeError:
                return None, "text"
            return Hello(seq, t_send, nonce, dl, ul, env, ttl, dt, ap, apr, af, afr, arch, params, session), ""
        if kind is MsgType.INFO:
            f = _INFO.unpack_from(data, off)
            nonce, lock, pad, rate, ttl, sto, dly, loss, jit, seed, name_raw = f
            if lock & ~1 or pad != _PAD3:
                return None, "flags"
            if not _finite((rate, dly, loss, jit)):
                return None, "nan"
            name = _nul_padded(name_raw)
            if name is None:
                return None, "text"
            return Info(seq, t_send, nonce, bool(lock), rate, ttl, sto, dly, loss, jit, seed, name, session), ""
        if kind is MsgType.CONTROL:
            op, pad, nonce, epoch = _CONTROL.unpack_from(data, off)
            if pad != _PAD3:
                return None, "flags"
            try:
                return Control(seq, t_send, ControlOp(op), nonce, epoch, session), ""
            except ValueError:
                return None, "op"
        code, pad, detail, text_raw = _REFUSE.unpack_from(data, off)
        if pad:
            return None, "flags"
        try:
            rc = RefuseCode(code)
        except ValueError:
            return None, "code"
        return Refuse(seq, t_send, rc, detail, text_raw.split(b"\0", 1)[0].decode("utf-8", errors="replace"),
                      session), ""
    except Exception:  # noqa: BLE001 -- a parser of untrusted bytes never raises
        return None, "error"


# ------------------------------------------------------------------------------------------ arch_params
def _check_json_value(v, where: str, depth: int) -> None:
    if isinstance(v, bool) or v is None:
        return
    if isinstance(v, (int, float)):
        if not math.isfinite(v) or abs(v) > 1e12:
            raise ValueError(f"{where} = {v!r} is not a finite number within +-1e12")
        return
    if isinstance(v, str):
        if len(v) > 64:
            raise ValueError(f"{where} is a string of {len(v)} characters (at most 64)")
        return
    if isinstance(v, list):
        if depth >= 1 or len(v) > 16:
            raise ValueError(f"{where}: lists must be flat and hold at most 16 values")
        for i, x in enumerate(v):
            _check_json_value(x, f"{where}[{i}]", depth + 1)
        return
    raise ValueError(f"{where} has a value of type {type(v).__name__}; allowed: numbers, booleans, short strings, "
                     "flat lists")


def parse_arch_params(text: str) -> dict:
    """The ports' keyword arguments from HELLO's JSON, bounded: an object of at most 16 keys (identifiers
    of at most 32 characters) whose values are finite numbers, booleans, null, strings of at most 64
    characters or flat lists of at most 16 of those. Raises ValueError naming the bad value."""
    def no_constants(c):
        raise ValueError(f"arch_params holds {c}: not a finite number")

    try:
        obj = json.loads(text or "{}", parse_constant=no_constants)
    except json.JSONDecodeError as exc:
        raise ValueError(f"arch_params is not JSON ({exc.msg} at character {exc.pos})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"arch_params must be a JSON object, got {type(obj).__name__}")
    if len(obj) > 16:
        raise ValueError(f"arch_params has {len(obj)} keys (at most 16)")
    for k, v in obj.items():
        if not (k.isidentifier() and len(k) <= 32):
            raise ValueError(f"arch_params key {k[:40]!r} is not an identifier of at most 32 characters")
        _check_json_value(v, f"arch_params.{k}", 0)
    return obj


def up_array(values) -> np.ndarray:
    """An up message as a float64 array."""
    return np.asarray(values, dtype=np.float64)


# ------------------------------------------------------------------------------------------ docs
def doc_messages(key: bytes = b"0123456789abcdef") -> list[tuple[str, bytes]]:
    """The datagrams of docs/slave-protocol.md's hex dumps (session 0x5EEDC0DE), as the encoders make them."""
    from controllers.teleop import new_down, new_up

    tok = 0x5EEDC0DE
    down = new_down(41)
    down[4] = 0.012  # x_m: 12 mm along x
    up = new_up(42)
    up[4] = 1.5  # f_rm: 1.5 N along x
    return [
        ("HELLO", encode_hello(0, 1_000_000, nonce=0x1A2B3C4D, environment=1, ttl_us=250_000, dt_s=4e-4, alpha_p=1e-4,
                               alpha_p_rot=4e-3, alpha_f=1e3, alpha_f_rot=1e3, architecture="position-force",
                               arch_params="{}")),
        ("INFO", encode_info(0, 2_000_000, hello_nonce=0x1A2B3C4D, lockstep=True, rate_hz=2500.0, ttl_us=250_000,
                             session_timeout_us=1_000_000, delay_ms=10.0, session=tok)),
        ("CONTROL RESET", encode_control(1, 3_000_000, ControlOp.RESET, nonce=0x0BADF00D, epoch=1, session=tok)),
        ("DOWN", encode_down(41, 4_000_000, epoch=1, values=down, session=tok)),
        ("UP", encode_up(42, 4_000_100, epoch=1, ack=41, slave_tick=42, ups=[up], session=tok)),
        ("UP, no message due", encode_up(43, 4_000_500, epoch=1, ack=42, slave_tick=43, ups=[], session=tok)),
        ("REFUSE", encode_refuse(0, 5_000_000, RefuseCode.BAD_CONFIG, "alpha_f 1e+09 outside (0, 1e+07]")),
        (f"DOWN authenticated with key {key!r}", encode_down(41, 4_000_000, epoch=1, values=down, session=tok, key=key)),
    ]


def hexdump(data: bytes) -> str:
    """``0000  53 4c ...``: 16 bytes a line, offsets in hex (the docs' format)."""
    return "\n".join(f"{i:04x}  " + " ".join(f"{b:02x}" for b in data[i:i + 16]) for i in range(0, len(data), 16))


def doc_dumps() -> str:
    """The hex-dump section of docs/slave-protocol.md (``python -m haptic.tele.protocol`` prints it)."""
    return "\n".join(f"**{t} ({len(d)} bytes)**:\n```\n{hexdump(d)}\n```" for t, d in doc_messages())


if __name__ == "__main__":  # pragma: no cover
    print(doc_dumps())

