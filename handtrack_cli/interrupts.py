"""Ctrl-C and SIGTERM held back until a unit of work is done.

Python runs a signal handler between two bytecodes of the main thread, and
the default SIGINT handler (and the CLI's SIGTERM handler) raise
KeyboardInterrupt there. When that bytecode is ctypes converting an argument
of an OpenGL call (PyOpenGL's ``from_param``), ctypes turns the exception
into ``ctypes.ArgumentError: argument 1: KeyboardInterrupt:``, which no
``except KeyboardInterrupt`` catches: ``track`` interrupted by SIGTERM in CI
once said "internal error" instead of keeping its rows and exiting 130.

:class:`DeferredInterrupts` replaces those handlers by ones that only note
the signal; the work asks :meth:`DeferredInterrupts.check` at its own safe
points (the tracker after each frame's row is written) and the
KeyboardInterrupt is raised there, from plain Python. A second signal while
one is pending is raised at once: a user who presses Ctrl-C twice wants out
now. Outside the main thread (where Python runs no handlers) it does nothing.
"""

from __future__ import annotations

import signal
import threading

#: The signals held back, where their handler is Python's (raises KeyboardInterrupt).
DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class DeferredInterrupts:
    """A context in which SIGINT and SIGTERM are raised as KeyboardInterrupt only at :meth:`check`.

    A signal whose handler is not a Python callable (``SIG_DFL``: SIGTERM
    kills a library caller's process as before; ``SIG_IGN``) is left alone.
    A signal still pending when the context ends is raised on leaving it.
    """

    def __init__(self):
        self.pending: list[int] = []
        self._previous: dict[int, object] = {}

    def __enter__(self) -> DeferredInterrupts:
        if threading.current_thread() is threading.main_thread():
            for signum in DEFERRED_SIGNALS:
                handler = signal.getsignal(signum)
                if callable(handler):
                    self._previous[signum] = signal.signal(signum, self._note)
        return self

    def _note(self, signum, frame) -> None:
        if self.pending:
            self.pending.clear()
            raise KeyboardInterrupt
        self.pending.append(signum)

    def check(self) -> None:
        """Raise KeyboardInterrupt if a signal came since the last check."""
        if self.pending:
            self.pending.clear()
            raise KeyboardInterrupt

    def __exit__(self, exc_type, exc, tb) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
        if exc_type is None:
            self.check()
