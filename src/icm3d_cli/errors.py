"""Errors that carry the exit code of the DESIGN.md contract.

The CLI turns any :class:`Icm3dError` into one line on stderr and its exit code; everything else is
a bug and shows a traceback only with ``--verbose``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

EXIT_OK = 0
EXIT_SOME_FAILED = 1
EXIT_USAGE = 2
EXIT_BAD_INPUT = 3
EXIT_BAD_MODEL = 4
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as shells report a Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM


class Icm3dError(Exception):
    """Base class: a message meant for the user and the exit code that goes with it."""

    exit_code = EXIT_USAGE

    def __init__(self, message: str, path: object | None = None) -> None:
        self.path = None if path is None else str(path)
        text = f"{self.path}: {message}" if self.path else message
        super().__init__(text)


class UsageError(Icm3dError):
    """Wrong options or arguments (exit 2)."""

    exit_code = EXIT_USAGE


class NotBuiltError(Icm3dError):
    """A command whose core does not exist yet (exit 2)."""

    exit_code = EXIT_USAGE


class InputError(Icm3dError):
    """Unreadable or invalid input: missing file, unknown format, malformed content (exit 3)."""

    exit_code = EXIT_BAD_INPUT


class OutputExistsError(Icm3dError):
    """An output file exists and ``--overwrite`` was not given (exit 2: the command line decides)."""

    exit_code = EXIT_USAGE


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a cluster's time limit, a container's stop) taken as a Ctrl-C that must
    not wait: ``train`` saves ``last``, a batch stops without finishing its files; exit 143."""


def terminate_on_sigterm() -> None:
    """Make the first SIGTERM raise :class:`Terminated` in the main thread, and ignore those that
    follow (a scheduler and a launcher such as torchrun each send one: the second must not break
    the saving the first started). The CLI's main process only: a library leaves its caller's
    signals alone."""
    import signal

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
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    kinds = {signal.SIGINT, signal.SIGTERM}
    with _blocked(kinds):  # the handlers swapped as one: a signal in between finds one or the other
        held = {s: h for s in kinds if callable(h := signal.getsignal(s))}
        for s in held:
            signal.signal(s, lambda signum, frame: came.append(signum))
    try:
        yield
    finally:
        with _blocked(kinds):
            for s, h in held.items():
                signal.signal(s, h)
    if came:
        held[came[0]](came[0], None)  # raises: KeyboardInterrupt, or Terminated


@contextmanager
def _blocked(kinds: set) -> Iterator[None]:
    """These signals held pending while the body runs (where the platform has signal masks)."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, kinds)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class ModelError(Icm3dError):
    """A model folder that cannot be used: not safetensors, tampered, config/weights mismatch (exit 4)."""

    exit_code = EXIT_BAD_MODEL
