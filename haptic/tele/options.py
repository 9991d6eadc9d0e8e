"""The tele link's command-line options (``haptic contact``, ``haptic tele-study``, ``haptic slave``):
the architecture and the channel (round-trip delay split evenly, loss, jitter, delay variation,
duplication, seed), each refused in one line naming it."""

from __future__ import annotations

import argparse

__all__ = ["fraction", "add_channel_arguments", "channel_from_args"]


def fraction(text: str) -> float:
    """argparse type: a number from 0 to 1."""
    from haptic.cliutil import finite_float

    v = finite_float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction from 0 to 1, got {text!r}")
    return v


def _channel(delay_ms: float, loss: float, *, jitter_ms: float = 0.0, variation_ms: float = 0.0,
             duplicate: float = 0.0, seed: int = 0):
    from haptic.tele.channel import round_trip

    return round_trip(delay_ms, loss, jitter_ms=jitter_ms, variation_ms=variation_ms, duplicate=duplicate, seed=seed)


def add_channel_arguments(p: argparse.ArgumentParser) -> None:
    """``--architecture``, ``--delay-ms``, ``--loss``, ``--jitter-ms``, ``--delay-variation-ms``,
    ``--duplicate``, ``--channel-seed`` (``haptic contact``)."""
    from controllers.teleop import ARCHITECTURES, DEFAULT_ARCHITECTURE
    from haptic.cliutil import nonnegative_float, nonnegative_int

    g = p.add_argument_group("tele link (the slave on its own scene behind a channel; docs/teleoperation.md)")
    g.add_argument("--architecture", choices=tuple(ARCHITECTURES), default=None,
                   help=f"bilateral architecture across the channel (default with any channel option: "
                        f"{DEFAULT_ARCHITECTURE}, passive at any delay; none of these options: the slave in the "
                        "master's scene, as the paper's loop)")
    g.add_argument("--delay-ms", type=nonnegative_float, default=None,
                   help="round-trip delay [ms], split evenly between the two directions")
    g.add_argument("--loss", type=fraction, default=None, help="probability that a message is lost, 0 to 1 (each direction)")
    g.add_argument("--jitter-ms", type=nonnegative_float, default=None,
                   help="uniform random extra delay, round trip [ms] (reorders beyond a period)")
    g.add_argument("--delay-variation-ms", type=nonnegative_float, default=None,
                   help="amplitude of a 0.5 Hz sinusoidal variation of the round-trip delay [ms] (<= --delay-ms)")
    g.add_argument("--duplicate", type=fraction, default=None, help="probability that a message arrives twice, 0 to 1")
    g.add_argument("--channel-seed", type=nonnegative_int, default=None, help="seed of the channel's random draws")


_CHANNEL_OPTIONS = ("delay_ms", "loss", "jitter_ms", "delay_variation_ms", "duplicate", "channel_seed")


def channel_from_args(args) -> tuple[str | None, tuple | None, float]:
    """(architecture, (down, up) channel, round-trip delay [ms]) from contact's options; (None, None, 0)
    when none is given (the same-scene loop). Raises ValueError naming the option."""
    from controllers.teleop import DEFAULT_ARCHITECTURE

    given = [o for o in _CHANNEL_OPTIONS if getattr(args, o, None) is not None]
    arch = getattr(args, "architecture", None)
    if arch is None and not given:
        return None, None, 0.0
    d = args.delay_ms or 0.0
    var = args.delay_variation_ms or 0.0
    if var > d:
        raise ValueError(f"--delay-variation-ms {var:g} exceeds --delay-ms {d:g} (the delay would go negative)")
    ch = _channel(d, args.loss or 0.0, jitter_ms=args.jitter_ms or 0.0, variation_ms=var,
                  duplicate=args.duplicate or 0.0, seed=args.channel_seed or 0)
    return arch or DEFAULT_ARCHITECTURE, ch, d


