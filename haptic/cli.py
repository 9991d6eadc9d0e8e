"""The ``haptic`` command line (``python -m haptic``).

Each sub-command lives in its own module, which exposes ``register(subparsers)``; this file only
lists them. A module's ``register`` adds its parser and sets ``func`` (``args -> int`` exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["main", "build_parser"]

#: Modules that contribute sub-commands, in help order.
COMMAND_MODULES: tuple[str, ...] = (
    "haptic.experiments.pulses",  # haptic pulses
    "haptic.analysis",  # haptic analyze
    "haptic.bench",  # haptic bench
    "haptic.experiments.table1",  # haptic table1
    "haptic.experiments.calibrate",  # haptic calibrate
    "haptic.experiments.contact",  # haptic contact
    "haptic.experiments.tele",  # haptic tele-study
    "haptic.experiments.bilateral_device",  # haptic bilateral --device URL
    "haptic.sweep",  # haptic sweep
    "haptic.drivers.cli",  # haptic device-emulator, haptic run
    "haptic.drivers.flood",  # haptic flood-check
    "haptic.tele.slave_cli",  # haptic slave
    "viewer.cli",  # haptic serve
)


class CliError(Exception):
    """A user error: printed as ``haptic: error: ...`` with exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    from haptic.cliutil import OneLineErrorParser

    parser = OneLineErrorParser(
        prog="haptic",
        description="Simulated 6-DOF haptic master with sliding-mode friction compensation.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineErrorParser)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # A command module that is not part of this checkout (yet); anything else is a bug.
            if exc.name is not None and name.startswith(exc.name):
                continue
            raise
        module.register(sub)
    parser.subcommands = sub.choices  # name -> sub-parser (``--config`` re-parses with a record's defaults)
    return parser


def main(argv: list[str] | None = None) -> int:
    from haptic import cliutil
    from haptic.design import calibrated_mass_offsets

    try:
        # Read once before any command module is imported (some build their defaults from it): a
        # bad $HAPTIC_CALIBRATION or user calibration file is one line, not an import traceback.
        calibrated_mass_offsets()
    except ValueError as exc:
        print(f"haptic: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse's usage error (2) or --help (0): a status, for in-process callers too
        return exc.code if isinstance(exc.code, int) else 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if getattr(args, "config", None):
            # ``--config FILE``: the record's parameters become the defaults, the command line wins.
            try:
                args = cliutil.apply_config(parser, argv, args)
            except SystemExit as exc:
                return exc.code if isinstance(exc.code, int) else 2
        if getattr(args, "json", None) == "-":
            # Standard output holds the JSON document alone; everything else goes to standard error.
            with cliutil.json_to_stdout():
                return int(args.func(args) or 0)
        return int(args.func(args) or 0)
    except (CliError, ValueError, FileNotFoundError) as exc:
        print(f"haptic: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("haptic: interrupted", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        # A device that cannot be reached or faulted (haptic.drivers.DeviceError) is a user-facing
        # condition, not a bug: one line, exit 2. Imported here so the CLI starts without drivers.
        from haptic.drivers.types import DeviceError

        if isinstance(exc, DeviceError):
            print(f"haptic: device error: {exc}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
