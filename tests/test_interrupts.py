"""Tests of handtrack_cli.interrupts: Ctrl-C and SIGTERM held back to a safe point."""

from __future__ import annotations

import ctypes
import os
import signal

import pytest

from handtrack_cli.interrupts import DeferredInterrupts, wrapped_interrupt


def test_a_signal_is_raised_at_the_check_not_where_it_lands():
    """SIGINT inside the context is noted, and raised as KeyboardInterrupt by the next check."""
    with DeferredInterrupts() as interrupts:
        os.kill(os.getpid(), signal.SIGINT)
        assert [signum for signum, _ in interrupts.pending] == [signal.SIGINT]
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
        interrupts.check()  # raised once only


def test_a_second_signal_is_raised_at_once():
    """Ctrl-C twice does not wait for the check."""
    with pytest.raises(KeyboardInterrupt), DeferredInterrupts():
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        pytest.fail("the second signal was held back")


def test_a_pending_signal_is_raised_on_leaving_and_the_handlers_are_restored():
    """Work that ends with a signal pending still raises it, and the handlers are the ones before."""
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt), DeferredInterrupts():
        os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


def test_a_default_sigterm_is_left_alone():
    """A library caller's SIGTERM (SIG_DFL: the process ends) is not turned into a KeyboardInterrupt."""
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        with DeferredInterrupts():
            assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_python_handler_of_the_callers_runs_at_the_check():
    """A handler the caller installed is not replaced by a KeyboardInterrupt: it runs at the check."""
    seen = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: seen.append(signum))
    try:
        with DeferredInterrupts() as interrupts:
            os.kill(os.getpid(), signal.SIGTERM)
            assert seen == []
            interrupts.check()
            assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_an_error_while_a_signal_is_pending_becomes_the_interrupt():
    """A render worker the same Ctrl-C stopped fails the frame: the interrupt propagates, the error its context."""
    with pytest.raises(KeyboardInterrupt) as raised, DeferredInterrupts():
        os.kill(os.getpid(), signal.SIGINT)
        raise EOFError("a render worker ended")
    assert isinstance(raised.value.__context__, EOFError)


class _Interrupting:
    """A ctypes argument type whose conversion is interrupted, as PyOpenGL's ``from_param`` can be."""

    @classmethod
    def from_param(cls, value):
        raise KeyboardInterrupt


def test_a_keyboard_interrupt_that_ctypes_wrapped_is_recognised():
    """ctypes turns a KeyboardInterrupt in an argument's conversion into ArgumentError; the CLI sees it as Ctrl-C."""
    labs = ctypes.CDLL(None).labs
    labs.argtypes = [_Interrupting]
    with pytest.raises(ctypes.ArgumentError) as raised:
        labs(1)
    assert wrapped_interrupt(raised.value)
    labs.argtypes = [ctypes.c_long]
    with pytest.raises(ctypes.ArgumentError) as other:
        labs("one")
    assert not wrapped_interrupt(other.value)


def test_a_wrapped_interrupt_in_the_context_leaves_it_as_an_interrupt():
    """A second Ctrl-C that ctypes wrapped inside the work comes out of the context as KeyboardInterrupt."""
    labs = ctypes.CDLL(None).labs
    labs.argtypes = [_Interrupting]
    with pytest.raises(KeyboardInterrupt), DeferredInterrupts():
        labs(1)


def test_an_inner_context_stops_at_its_own_check():
    """A task run inside a batch's context (both defer) is interrupted at the task's own next check."""
    with DeferredInterrupts() as batch:
        with pytest.raises(KeyboardInterrupt), DeferredInterrupts() as task:
            os.kill(os.getpid(), signal.SIGINT)
            task.check()
        assert batch.pending == [] and signal.getsignal(signal.SIGINT) == batch._note
