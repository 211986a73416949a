"""The CLI's signals: SIGTERM taken as a Ctrl-C that must not wait (:class:`~.errors.Terminated`),
steps that an interrupt must not cut in two, and signals held pending while helpers start. A
library caller's signals are left alone: only the CLI's main process installs the handler."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from icm3d_cli.errors import Terminated


def terminate_on_sigterm() -> None:
    """Make the first SIGTERM raise :class:`Terminated` in the main thread, and ignore those that
    follow (a scheduler and a launcher such as torchrun each send one: the second must not break
    the saving the first started). The CLI's main process only: a library leaves its caller's
    signals alone."""

    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        _SIGTERM_SEEN.append(signum)
        raise Terminated()

    signal.signal(signal.SIGTERM, handler)


_SIGTERM_SEEN: list[int] = []


def sigterm_seen() -> bool:
    """Whether :func:`terminate_on_sigterm`'s handler has run (typer turns any interrupt while it
    parses into exit 130: the caller tells SIGTERM's 143 by this)."""
    return bool(_SIGTERM_SEEN)


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM off while the body runs (an optimiser step: stopped half-way, the
    weights saved as ``last`` would be neither step's), then hand the first that came to its
    handler. Only signals with a Python handler are held (SIGTERM's default kills at once, as
    before); in a thread other than the main one the body just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    kinds = {signal.SIGINT, signal.SIGTERM}
    with signals_blocked(kinds):  # the handlers swapped as one: a signal in between finds one or the other
        held = {s: h for s in kinds if callable(h := signal.getsignal(s))}
        for s in held:
            signal.signal(s, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        with signals_blocked(kinds):
            for s, h in held.items():
                signal.signal(s, h)
    if came:
        held[came[0]](came[0], None)  # raises: KeyboardInterrupt, or Terminated


@contextmanager
def signals_blocked(kinds: set) -> Iterator[None]:
    """These signals held pending in this thread while the body runs (where the platform has
    signal masks)."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, kinds)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
