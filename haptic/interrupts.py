"""SIGINT and SIGTERM as one ``KeyboardInterrupt`` that never lands inside a write
(``InterruptGuard``), for the commands that write files run by run (``haptic.recording``) and for
``haptic serve``."""

from __future__ import annotations

import signal
import threading
from collections.abc import Sequence

__all__ = ["InterruptGuard", "SignalInterrupt"]


class SignalInterrupt(KeyboardInterrupt):
    """The ``KeyboardInterrupt`` that :class:`InterruptGuard` raises for SIGINT or SIGTERM.

    A subclass, so that every ``except KeyboardInterrupt`` still catches it, but not the class
    itself: CPython (``run_eval_code_obj`` in Python/pythonrun.c; seen on 3.11) marks the process
    as killed by Ctrl-C whenever a ``KeyboardInterrupt`` leaves the code of an ``exec``/``eval`` of
    a string -- such as the methods ``dataclasses`` and ``namedtuple`` build while a module is
    imported lazily at a run's first tick -- even when the program catches it later. Under
    ``python -m`` the process then ends by re-raising SIGINT on itself (status -2, after SIGTERM
    too) instead of with the 130 / 143 the command returned. The check compares the exception
    type for identity, so a subclass leaves the exit status to the command
    (``tests/test_recording.py`` reproduces both).
    """


class InterruptGuard:
    """SIGINT and SIGTERM as one ``KeyboardInterrupt`` in the main thread, never inside a write.

    While installed (``with guard:``, main thread only; elsewhere it installs nothing), the first
    SIGINT or SIGTERM raises ``KeyboardInterrupt`` (a :class:`SignalInterrupt`) in the main
    thread, like Ctrl-C always does, except that:

    * inside :meth:`deferred` (a run being sent and flushed) it is held back and raised when the
      outermost deferred block ends without an error, so a run is either wholly in the file or
      not at all;
    * after :meth:`hold` (the clean-up: closing the file) it is never raised;
    * only the first signal raises: later ones are counted, so the ``KeyboardInterrupt`` that
      starts the shutdown cannot be interrupted by a second one before the file is closed. (A
      process that hangs there still dies on SIGKILL; its file then lacks rerun's footer.)

    Python runs signal handlers between bytecodes of the main thread, so a signal that arrives
    while rerun's native code runs (``send_columns``, ``flush``) is handled when the call returns;
    the deferral covers the Python code between those calls.

    Args:
        signals: the signals to handle (default SIGINT and SIGTERM); ``()`` makes a guard that
            installs nothing (``deferred`` and ``hold`` then change nothing).
        reraise: on exit, raise ``KeyboardInterrupt`` if a signal arrived but was never raised
            (held back to the end), so a library caller still sees the Ctrl-C. Commands that
            return an exit status pass False and read :attr:`exit_code`.

    A command reads :attr:`signum` after :meth:`hold` to choose its exit status; a signal that
    arrives after that last read (the command has decided, its files are closed) cannot change the
    status it returns any more, so on exit the guard lets it take its default action: the process
    ends by that signal, as for a signal after the command had returned (before, such a signal was
    swallowed and the command exited 0).

    Attributes:
        signum: the first signal received, or None.
        count: how many signals were received.
        raised: whether a ``KeyboardInterrupt`` was raised for them.
    """

    def __init__(self, signals: Sequence[int] | None = None, *, reraise: bool = True) -> None:
        self.signals = tuple((signal.SIGINT, signal.SIGTERM) if signals is None else signals)
        self.reraise = reraise
        self._signum: int | None = None
        self._decided = False
        self._late: int | None = None
        self.count = 0
        self.raised = False
        self._depth = 0
        self._held = False
        self._pending = False
        self._previous: dict[int, object] = {}

    @property
    def signum(self) -> int | None:
        """The first signal received, or None (read after :meth:`hold`: the command's decision)."""
        if self._held:
            self._decided = True
        return self._signum

    @property
    def exit_code(self) -> int | None:
        """``128 + signum`` (130 for SIGINT, 143 for SIGTERM), or None without a signal."""
        return None if self.signum is None else 128 + int(self.signum)

    def _handle(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        if self._decided and self._late is None:
            self._late = signum  # after the command's last look: it takes its default action on exit
        if self._signum is None:
            self._signum = signum
        self.count += 1
        if self.raised or self._held:
            return
        if self._depth:
            self._pending = True
            return
        self.raised = True
        raise SignalInterrupt

    def __enter__(self) -> "InterruptGuard":
        if threading.current_thread() is threading.main_thread():
            for s in self.signals:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._held = True
        for s, handler in self._previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._late is not None and exc_type is None:
            import os

            signal.signal(self._late, signal.SIG_DFL)
            os.kill(os.getpid(), self._late)
        if self.reraise and exc_type is None and self._signum is not None and not self.raised:
            self.raised = True
            raise SignalInterrupt

    def hold(self) -> None:
        """From now on never raise: the caller is cleaning up (closing files) and then exits."""
        self._held = True

    def deferred(self) -> "_Deferred":
        """Context manager: a signal inside is raised when the outermost block ends cleanly."""
        return _Deferred(self)


class _Deferred:
    __slots__ = ("_guard",)

    def __init__(self, guard: InterruptGuard) -> None:
        self._guard = guard

    def __enter__(self) -> None:
        self._guard._depth += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        g = self._guard
        g._depth -= 1
        if g._depth == 0 and g._pending:
            g._pending = False
            if exc_type is None and not g._held and not g.raised:
                g.raised = True
                raise SignalInterrupt
