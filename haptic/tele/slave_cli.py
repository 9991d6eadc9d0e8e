"""``haptic slave``: the command line of ``haptic.tele.server.SlaveServer``."""

from __future__ import annotations

import json
import math
import sys

from haptic.tele import protocol as tp
from haptic.tele.server import DEFAULT_PORT, SlaveServer

__all__ = ["DESCRIPTION", "register"]

DESCRIPTION = """Serve the slave micromanipulator over UDP (docs/slave-protocol.md).

The slave's MuJoCo scene (scene_slave.xml), servo, force sensor and contact environment behind the
tele protocol: the master (haptic contact --slave udp://HOST:PORT, haptic bilateral --slave ...)
chooses the architecture, its parameters, the scalings and the environment in its handshake.
Binds 127.0.0.1 unless --host says otherwise (beyond loopback it needs --key-file). --lockstep
steps one period per master message (deterministic: the in-process figures bit for bit);
without it the slave runs on its own clock at 2.5 kHz. --delay-ms, --loss, --jitter-ms,
--duplicate and --seed inject the in-process channel model (haptic.tele.channel) at the slave,
one channel per direction. The first line on standard output names the bound URL (--port 0 picks
a free port).

Example:  haptic slave --port 0 --lockstep --delay-ms 10   then   haptic contact --slave udp://127.0.0.1:PORT
"""


def _fraction(text: str) -> float:
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise argparse.ArgumentTypeError(f"must be a fraction from 0 to 1, got {text!r}")
    return v


def _bounded_ms(hi: float):
    import argparse

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and 0.0 <= v <= hi):
            raise argparse.ArgumentTypeError(f"must be a number of ms from 0 to {hi:g}, got {text!r}")
        return v

    return parse


def _seed(text: str) -> int:
    import argparse

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 0 <= v <= 0x7FFFFFFF:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..2147483647, got {text!r}")
    return v


def _cmd(args) -> int:
    from haptic.drivers.emulator import is_loopback

    if args.duration_s is not None and not (math.isfinite(args.duration_s) and args.duration_s > 0):
        raise ValueError(f"--duration-s must be finite and > 0, got {args.duration_s!r}")
    key = None
    if args.key_file:
        try:
            key = tp.load_key(args.key_file)
        except (OSError, ValueError) as exc:
            print(f"haptic slave: error: --key-file: {exc}", file=sys.stderr)
            return 2
    if not is_loopback(args.host):
        if key is None:
            print(f"haptic slave: error: refusing to serve on {args.host} (beyond loopback) without --key-file: "
                  "every datagram must carry an HMAC with a shared key", file=sys.stderr)
            return 2
        print(f"haptic slave: serving on {args.host}, reachable from other hosts; every datagram is authenticated "
              "with the shared key", file=sys.stderr)
    srv = SlaveServer(host=args.host, port=args.port, lockstep=args.lockstep, key=key, delay_ms=args.delay_ms,
                      loss=args.loss, jitter_ms=args.jitter_ms, duplicate=args.duplicate, seed=args.seed)
    try:
        port = srv.bind()
    except OSError as exc:
        print(f"haptic slave: error: cannot bind udp://{args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    import signal

    signal.signal(signal.SIGTERM, lambda signum, frame: srv.request_stop())
    srv.on_event = lambda text: print(f"haptic slave: {text}", flush=True)
    mode = "lockstep: one period per master message" if args.lockstep else f"real time: {srv.rate_hz:g} Hz on its own clock"
    print(f"haptic slave: serving the slave micromanipulator on udp://{srv.host}:{port} ({mode}); Ctrl-C stops",
          flush=True)
    f = srv.faults
    if f["delay_ms"] or f["loss"] or f["jitter_ms"] or f["duplicate"]:
        print(f"  injecting (haptic.tele.channel, one channel per direction): round trip {f['delay_ms']:g} ms, "
              f"loss {f['loss']:g}, jitter {f['jitter_ms']:g} ms, duplicate {f['duplicate']:g}, seed {f['seed']}",
              flush=True)
    srv.serve(args.duration_s)
    srv.stop()
    print("slave statistics:", json.dumps(srv.stats()), flush=True)
    return 0


def register(sub) -> None:
    """Add ``haptic slave``."""
    from haptic.cliutil import ArgumentDefaultsRawFormatter, port, positive_float

    p = sub.add_parser("slave", help="serve the slave micromanipulator over UDP (real time or lockstep)",
                       description=DESCRIPTION, formatter_class=ArgumentDefaultsRawFormatter)
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (anything but loopback exposes the slave to the network: needs --key-file)")
    p.add_argument("--port", type=port, default=DEFAULT_PORT, help="UDP port, 0..65535 (0 picks a free one)")
    p.add_argument("--lockstep", action="store_true",
                   help="step one slave period per master message (deterministic) instead of the slave's own clock")
    p.add_argument("--key-file", default=None, metavar="PATH",
                   help="shared key (>= 16 bytes): HMAC on every datagram; required beyond loopback (masters open "
                        "udp://HOST:PORT?key_file=PATH)")
    p.add_argument("--delay-ms", type=_bounded_ms(10_000.0), default=0.0,
                   help="injected round-trip delay [ms], split evenly between the two directions")
    p.add_argument("--loss", type=_fraction, default=0.0, help="injected loss per message and direction, 0 to 1")
    p.add_argument("--jitter-ms", type=_bounded_ms(1_000.0), default=0.0,
                   help="injected round-trip jitter [ms] (uniform extra delay, half per direction; reorders)")
    p.add_argument("--duplicate", type=_fraction, default=0.0, help="injected duplication per message, 0 to 1")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the injected channel's draws")
    p.add_argument("--duration-s", type=positive_float, default=None, help="stop after this long (default: Ctrl-C)")
    p.set_defaults(func=_cmd)
