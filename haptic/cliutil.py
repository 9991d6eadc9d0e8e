"""What every ``haptic`` command shares at its edge: argument checks, outputs, progress, run configs.

* **Argument types** for argparse (``finite_float``, ``positive_float``, ``port``, ...): a bad value
  is one line naming the option, exit status 2, before any work (argparse's own error path).
* **Output paths**: ``check_output_file`` / ``check_output_dir`` refuse a path whose parent is not
  an existing directory (never create parents silently), a file where a directory is wanted and
  the other way round, and a place where no file can be written (a probe file is created and
  removed: permissions, read-only mounts, /proc), naming the option, before the run;
  ``check_output_tree`` the same for a file whose missing parents are created later.
* **JSON**: ``write_json(path, obj)``; ``-`` means standard output (progress and tables then go to
  standard error: ``report_stream``).
* **Progress** on standard error for anything longer than ~2 s (``Progress``; ``--quiet`` silences it).
* **Run configs**: ``run_config_record(command, params)`` -- every parameter that shaped a run,
  package versions and the git commit, for the ``config`` object of a JSON record.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = [
    "finite_float",
    "positive_float",
    "nonnegative_float",
    "positive_int",
    "port",
    "check_output_file",
    "check_output_dir",
    "check_output_tree",
    "write_json",
    "json_stdout",
    "report_stream",
    "Progress",
    "package_versions",
    "git_commit",
    "git_commit_note",
    "run_config_record",
    "record_params",
    "load_config_params",
    "json_to_stdout",
    "add_json_option",
    "add_quiet_option",
    "add_config_option",
    "apply_config",
    "user_config_dir",
    "RST_LITERAL",
    "help_text",
    "ArgumentDefaultsRawFormatter",
    "OneLineErrorParser",
]

#: ``args`` entries that say where outputs go or how loud the run is, not how it runs: they are
#: left out of a record's ``config.params`` and never taken from ``--config``.
OUTPUT_OPTIONS: frozenset[str] = frozenset(
    {"func", "command", "json", "save", "plot_dir", "export", "config", "quiet", "record", "write"})


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    v = _float(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def spin_ms(text: str) -> float:
    """argparse type of ``--spin-ms``: ``all`` (spin the whole wait, never sleep: inf; ``inf`` too,
    as ``--json`` records it) or a finite number >= 0 [ms]."""
    if text.strip().lower() in ("all", "inf"):
        return math.inf
    try:
        return nonnegative_float(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be 'all' or a number of milliseconds >= 0, got {text!r}") from None


def _int_at_least(text: str, minimum: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < minimum:
        raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def rt_priority(text: str) -> int:
    """argparse type: a SCHED_FIFO priority 1..99."""
    v = _int_at_least(text, 1)
    if v > 99:
        raise argparse.ArgumentTypeError(f"must be a SCHED_FIFO priority in 1..99, got {text!r}")
    return v


def port(text: str) -> int:
    """argparse type: a TCP/UDP port 0..65535 (0: any free port)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port in 0..65535, got {text!r}")
    return v


def check_output_file(option: str, path: str | os.PathLike | None) -> Path | None:
    """Refuse an output file whose parent is not an existing directory, that is a directory, or
    that cannot be written (an existing file is opened for appending, nothing written; a new one's
    directory gets a probe file, created and removed).

    ``-`` and None pass through (``-`` is standard output where the option allows it).

    Raises:
        ValueError: naming ``option`` and the path.
    """
    if path is None or str(path) == "-":
        return None if path is None else Path("-")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a directory, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        what = "is a file" if parent.exists() else "does not exist"
        raise ValueError(f"{option} {str(path)!r}: the directory {str(parent)!r} {what}")
    if p.exists():
        try:
            with open(p, "ab"):  # opened for appending, nothing written: the file is unchanged
                pass
        except OSError as exc:
            raise ValueError(f"{option} {str(path)!r} cannot be written: {exc.strerror or exc}") from None
    else:
        _check_writable_dir(option, path, parent)
    return p


def _check_writable_dir(option: str, path, directory: Path) -> None:
    """Create and remove a probe file in ``directory``: the one honest test that a later write can
    succeed (permissions, a read-only mount, /proc, a full quota's refusal to create)."""
    import tempfile

    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".haptic-write-check-")
    except OSError as exc:
        raise ValueError(f"{option} {str(path)!r}: cannot create a file in {str(directory)!r} "
                         f"({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def check_output_dir(option: str, path: str | os.PathLike | None) -> Path | None:
    """An output directory: it may not exist yet (it is created), but its parent must.

    Raises:
        ValueError: naming ``option`` and the path.
    """
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a file, not a directory")
    parent = p.parent if str(p.parent) else Path(".")
    if not p.exists() and not parent.is_dir():
        what = "is a file" if parent.exists() else "does not exist"
        raise ValueError(f"{option} {str(path)!r}: the directory {str(parent)!r} {what}")
    _check_writable_dir(option, path, p if p.exists() else parent)
    return p


def check_output_tree(option: str, path: str | os.PathLike) -> Path:
    """An output file whose missing parent directories are created later: the nearest existing
    ancestor must be a writable directory (not a file).

    Raises:
        ValueError: naming ``option`` and the path.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a directory, not a file")
    for q in p.parents:
        if q.exists():
            if not q.is_dir():
                raise ValueError(f"{option} {str(path)!r}: {str(q)!r} is a file, not a directory")
            if p.exists():
                return check_output_file(option, p)
            _check_writable_dir(option, path, q)
            return p
    return p


def report_stream(json_path: str | None):
    """Where tables and messages go: standard error when the JSON goes to standard output."""
    return sys.stderr if json_path == "-" else sys.stdout


#: The real standard output while :func:`json_to_stdout` sends everything else to standard error.
_JSON_STDOUT = None


class json_to_stdout:
    """Context: ``print`` goes to standard error, :func:`write_json` ``-`` to the real standard output.

    ``haptic.cli.main`` wraps a command given ``--json -`` in it, so that standard output holds the
    JSON document alone (tables, progress and "wrote" lines on standard error) for every command.
    """

    def __enter__(self):
        global _JSON_STDOUT
        self._prev = (_JSON_STDOUT, sys.stdout)
        _JSON_STDOUT = sys.stdout
        sys.stdout = sys.stderr
        return self

    def __exit__(self, *exc):
        global _JSON_STDOUT
        _JSON_STDOUT, sys.stdout = self._prev
        return False


def json_stdout():
    """The stream a JSON document for ``-`` goes to: the real standard output, also inside
    :class:`json_to_stdout` (where ``sys.stdout`` is standard error)."""
    return _JSON_STDOUT if _JSON_STDOUT is not None else sys.stdout


def write_json(path: str | os.PathLike, obj, *, message: bool = True) -> None:
    """Write ``obj`` as JSON to ``path`` (``-``: standard output); non-finite floats become null."""
    text = json.dumps(_finite_json(obj), indent=2, default=_default)
    if str(path) == "-":
        out = json_stdout()
        out.write(text + "\n")
        out.flush()
        return
    Path(path).write_text(text + "\n")
    if message:
        print(f"wrote {path}", file=sys.stderr)


def _default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        from dataclasses import asdict

        return asdict(o)
    return str(o)


def _finite_json(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


class Progress:
    """A one-line progress report on standard error (``done / total`` and the time left).

    Silent when ``quiet``, and until ``delay_s`` has passed (short commands print nothing).
    """

    def __init__(self, total: int, what: str, *, quiet: bool = False, delay_s: float = 2.0) -> None:
        self.total = max(int(total), 1)
        self.what = what
        self.quiet = quiet
        self.delay_s = delay_s
        self.done = 0
        self._t0 = time.monotonic()
        self._shown = False
        self._last = 0.0

    def advance(self, n: int = 1, label: str = "") -> None:
        """Count ``n`` more units done; print at most every 0.5 s."""
        self.done += n
        if self.quiet:
            return
        now = time.monotonic()
        if now - self._t0 < self.delay_s or (now - self._last < 0.5 and self.done < self.total):
            return
        self._last = now
        el = now - self._t0
        left = el / self.done * (self.total - self.done) if self.done else math.nan
        text = f"{self.what}: {self.done}/{self.total} ({el:.0f} s, ~{left:.0f} s left) {label[:40]}"
        tty = getattr(sys.stderr, "isatty", lambda: False)()
        # A terminal gets one line rewritten in place; a file or pipe gets whole lines.
        sys.stderr.write(f"\r{text:<{len(self.what) + 70}}" if tty else text + "\n")
        sys.stderr.flush()
        self._shown = tty

    def close(self) -> None:
        """End the line (if anything was printed)."""
        if self._shown and not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages a run depends on."""
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for name in ("haptic-smc", "mujoco", "numpy", "rerun-sdk", "viser", "scipy", "ray"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def git_commit() -> str | None:
    """The git commit of the source tree (None outside a checkout), '+dirty' when modified."""
    root = Path(__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (sha + ("+dirty" if dirty else "")) or None


def run_config_record(command: str, params: dict) -> dict:
    """The ``config`` object of a JSON record: the command, every parameter, versions, commit.

    Without a git checkout (``pip install .``) ``git_commit`` is null and ``git_commit_note`` says
    why; ``versions["haptic-smc"]`` then names the installed release.
    """
    rec = {"command": command, "params": params, "versions": package_versions(), "git_commit": git_commit()}
    if rec["git_commit"] is None:
        rec["git_commit_note"] = git_commit_note()
    return rec


def git_commit_note() -> str:
    """Why :func:`git_commit` is None (for the record that carries the null)."""
    return (f"null: the code ran from {Path(__file__).resolve().parent.parent}, which is not a git checkout "
            "(an installed package, pip install .) or where git did not answer; versions['haptic-smc'] names "
            "the installed release")


def record_params(args, *, exclude: tuple[str, ...] = ()) -> dict:
    """The run-shaping entries of an argparse namespace (outputs and private entries left out).

    This is what ``--config`` gives back to the parser: the values as the command parsed them.
    """
    out = {}
    for k, v in sorted(vars(args).items()):
        if k in OUTPUT_OPTIONS or k in exclude or k.startswith("_") or callable(v):
            continue
        if isinstance(v, float) and math.isinf(v):
            v = "inf" if v > 0 else "-inf"  # JSON has no infinity; the option's type parses the string back
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def load_config_params(path: str | os.PathLike, command: str) -> dict:
    """``config.params`` of a JSON record written by ``haptic <command> --json``.

    Raises:
        ValueError: naming ``--config``: no such file, not JSON, no ``config`` object, or the
            record of another command.
    """
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"--config {str(path)!r} is a directory; give a JSON record written by "
                         f"haptic {command} --json FILE")
    if not p.is_file():
        raise ValueError(f"--config {str(path)!r}: no such file")
    try:
        rec = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"--config {str(path)!r} is not a JSON record: {exc}") from None
    cfg = rec.get("config") if isinstance(rec, dict) else None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("params"), dict):
        raise ValueError(f"--config {str(path)!r} has no config.params object (write one with "
                         f"haptic {command} --json FILE)")
    if cfg.get("command") != command:
        raise ValueError(f"--config {str(path)!r} is a record of 'haptic {cfg.get('command')}', not of "
                         f"'haptic {command}'")
    return dict(cfg["params"])


def apply_config(parser: argparse.ArgumentParser, argv: list[str] | None, args: argparse.Namespace):
    """Re-parse ``argv`` with the ``--config`` record's parameters as the sub-command's defaults.

    Options given on the command line win over the record; outputs (``--json``, ``--save``, ...)
    are never taken from it. Returns the new namespace.
    """
    sp = parser.subcommands[args.command]  # set by haptic.cli.build_parser
    params = load_config_params(args.config, args.command)
    known = set(vars(sp.parse_known_args([])[0]))
    unknown = sorted(k for k in params if k not in known or k in OUTPUT_OPTIONS)
    if unknown:
        print(f"haptic {args.command}: --config: ignoring {', '.join(unknown)} (not options of this version)",
              file=sys.stderr)
    sp.set_defaults(**{k: v for k, v in params.items() if k in known and k not in OUTPUT_OPTIONS})
    return parser.parse_args(argv)


def add_json_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--json PATH`` (``-``: standard output)."""
    p.add_argument("--json", default=None, metavar="PATH",
                   help=f"write {what} as JSON, with a config object (every parameter, versions, git commit); "
                        "'-' writes it to standard output and the tables to standard error")


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress line on standard error."""
    p.add_argument("--quiet", action="store_true", help="no progress report on standard error")


def add_config_option(p: argparse.ArgumentParser, command: str) -> None:
    """``--config FILE``: rerun a JSON record of this command."""
    p.add_argument("--config", default=None, metavar="FILE.json",
                   help=f"rerun the run a 'haptic {command} --json' record describes (its config.params); "
                        "options given here override the record's")


def user_config_dir() -> Path:
    """``$XDG_CONFIG_HOME/haptic`` (default ``~/.config/haptic``): where user files of haptic live."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "haptic"


#: reST inline literals (````x````) as they read in a terminal.
RST_LITERAL = ("``", "'")


def help_text(doc: str | None) -> str:
    """A module docstring for ``--help``: reST double backticks shown as plain quotes."""
    return (doc or "").replace("``", "'")


class ArgumentDefaultsRawFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's line breaks and appends '(default: X)' to options with a default."""

    def _get_help_string(self, action):
        h = action.help or ""
        if "default" in h.lower() or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
            return h
        d = action.default
        if isinstance(d, (list, tuple)):
            d = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d)
        elif isinstance(d, float):
            d = f"{d:g}"
        d = str(d).replace("%", "%%")
        return f"{h} (default: {d})" if h else f"(default: {d})"


class OneLineErrorParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line naming the option (exit status 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")
