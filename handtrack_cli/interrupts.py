"""Ctrl-C and SIGTERM held back until a unit of work is done.

Python runs a signal handler between two bytecodes of the main thread, and
the default SIGINT handler (and the CLI's SIGTERM handler) raise
KeyboardInterrupt there. When that bytecode is ctypes converting an argument
of an OpenGL call (PyOpenGL's ``from_param``), ctypes turns the exception
into ``ctypes.ArgumentError: argument 1: KeyboardInterrupt:``, which no
``except KeyboardInterrupt`` catches: ``track`` interrupted by SIGTERM in CI
once said "internal error" instead of keeping its rows and exiting 130.

:class:`DeferredInterrupts` replaces the handlers by ones that only note the
signal; the work asks :meth:`DeferredInterrupts.check` at its own safe
points (the tracker at the top of each frame and after each row is
written), and the handler that was there before runs there, from plain
Python (the default ones raise KeyboardInterrupt). A second signal while
one is pending runs it at once: a user who presses Ctrl-C twice wants out
now. Outside the main thread (where Python runs no handlers) it does
nothing. :func:`wrapped_interrupt` recognises a KeyboardInterrupt that
ctypes wrapped all the same (a second Ctrl-C inside an OpenGL call).
"""

from __future__ import annotations

import ctypes
import signal
import threading

#: The signals held back, where their handler is a Python function (SIG_DFL and SIG_IGN are left alone).
DEFERRED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def wrapped_interrupt(e: BaseException) -> bool:
    """Whether ``e`` is a KeyboardInterrupt that ctypes wrapped while converting a foreign call's argument
    (``ArgumentError``, message ``argument N: KeyboardInterrupt: ...``)."""
    return isinstance(e, ctypes.ArgumentError) and any(
        str(a).split(": ")[1:2] == ["KeyboardInterrupt"] for a in e.args)


class DeferredInterrupts:
    """A context in which SIGINT's and SIGTERM's Python handlers run only at :meth:`check`.

    A signal whose handler is not a Python callable (``SIG_DFL``: SIGTERM
    ends a library caller's process as before; ``SIG_IGN``) is left alone.
    On leaving the context a pending signal's handler runs; when the block
    ends in an exception meanwhile (a render worker that the same Ctrl-C
    stopped, a KeyboardInterrupt that ctypes wrapped), it runs from that
    exception, so the interrupt is what propagates, the exception its context.
    """

    def __init__(self):
        self.pending: list[tuple[int, object]] = []
        self._previous: dict[int, object] = {}  # the handlers a check runs
        self._handlers_before: dict[int, object] = {}  # the handlers restored on leaving

    def __enter__(self) -> DeferredInterrupts:
        if threading.current_thread() is threading.main_thread():
            for signum in DEFERRED_SIGNALS:
                handler = signal.getsignal(signum)
                if callable(handler):
                    self._handlers_before[signum] = signal.signal(signum, self._note)
                    # inside another such context (a batch running a task in this process): this one's checks
                    # run the handler that one deferred, so the task still stops at its own next row
                    outer = getattr(handler, "__self__", None)
                    self._previous[signum] = outer._previous[signum] if isinstance(outer, DeferredInterrupts) \
                        and signum in outer._previous else handler
        return self

    def _note(self, signum, frame) -> None:
        self.pending.append((signum, frame))
        if len(self.pending) > 1:
            self.check()

    def check(self) -> None:
        """Run the handler of the signal that came since the last check (the default ones raise
        KeyboardInterrupt)."""
        if self.pending:
            signum, frame = self.pending[0]
            self.pending.clear()
            self._previous[signum](signum, frame)

    def __exit__(self, exc_type, exc, tb) -> None:
        pending = self.pending[:1]
        previous, self._previous = self._previous, {}
        for signum, handler in self._handlers_before.items():
            signal.signal(signum, handler)
        self._handlers_before = {}
        self.pending.clear()
        if exc is not None and wrapped_interrupt(exc):
            raise KeyboardInterrupt from exc
        if pending and not isinstance(exc, KeyboardInterrupt):
            signum, frame = pending[0]
            previous[signum](signum, frame)
