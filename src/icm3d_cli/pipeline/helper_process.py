"""What every helper process of the main one (block workers, a parallel batch's file workers)
does first: leave Ctrl-C to the main process and die with it.

Ctrl-C in a terminal signals the whole process group. A helper that took it itself could die
half-way through a file, or, if it survived while the main process exited, wait for work for
ever, an orphan holding the terminal's pipes. So helpers ignore it; the main process decides
(a batch finishes the files in progress, see :mod:`.segment_batch`), and the helper ends as soon
as the main process does, however it ends: on Linux by ``PR_SET_PDEATHSIG``; elsewhere (macOS,
Windows) a watcher thread waits on multiprocessing's sentinel of the parent, which fires when
the parent is gone (a ``kill``, an IDE's stop button, a crash).

A helper cannot ignore Ctrl-C before its first line runs: a spawned interpreter imports for a
second or more first, and a Ctrl-C then would print its traceback or break the pool. So the
main process starts helpers inside :func:`starting_helpers`, with SIGINT blocked: the children
inherit the blocked signal (the signal mask survives fork and exec) and keep a Ctrl-C pending
until :func:`follow_main_process` ignores it (which discards it) and unblocks it.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager

_CAN_BLOCK = hasattr(signal, "pthread_sigmask")


@contextmanager
def starting_helpers(spawned: bool = True) -> Iterator[None]:
    """Block SIGINT in this thread while the body starts helper processes, so that they start
    with it blocked; a Ctrl-C meanwhile reaches this process when the body ends (or at once, if
    another of its threads takes it), never a helper that cannot ignore it yet. ``spawned``:
    the helpers are spawned (their queues need multiprocessing's resource tracker), not forked."""
    from icm3d_cli.signals import signals_blocked

    if spawned and _CAN_BLOCK:
        _tracker_running()
    with signals_blocked({signal.SIGINT}):
        yield


def _tracker_running() -> None:
    """Start multiprocessing's resource tracker now if it is not running: starting it (which
    the first spawned queue or process does) unblocks SIGINT in the calling thread afterwards,
    which would undo :func:`starting_helpers` for every helper started after it."""
    try:
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
    except (ImportError, AttributeError, OSError):  # no tracker on this platform: nothing undoes the block
        pass


def follow_main_process(ignore_sigterm: bool = False) -> None:
    """Ignore SIGINT (one pending since the start is discarded) and unblock it, and with
    ``ignore_sigterm`` SIGTERM too; end when the parent process does (and at once if it already
    has). Call it first in a helper's initializer. SIGTERM is ignored only where the main process
    must outlive its helpers' death to save its work (train's loader workers: torch raises in the
    main process the moment one dies); elsewhere ``Process.terminate`` must still stop a helper."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if ignore_sigterm and hasattr(signal, "SIGTERM"):  # a cluster's time limit signals every process
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if _CAN_BLOCK:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if parent_gone():  # the parent died before that
            os._exit(1)
    else:
        exit_with_parent()


def parent_gone() -> bool:
    """Whether this multiprocessing child's parent has died (the child was re-parented): its
    parent's pid is no longer ``os.getppid()``. Not "the parent is 1": in a container the main
    process may be pid 1 itself."""
    import multiprocessing

    parent = multiprocessing.parent_process()
    return parent is not None and os.getppid() != parent.pid


def exit_with_parent() -> bool:
    """Start a daemon thread that ends this process when its multiprocessing parent ends (its
    sentinel becomes ready); False when this process has no such parent."""
    import multiprocessing
    import threading
    from multiprocessing.connection import wait

    parent = multiprocessing.parent_process()
    if parent is None:
        return False

    def watch() -> None:
        wait([parent.sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="icm3d-parent-watch", daemon=True).start()
    return True
