"""What every helper process of the main one (block workers, a parallel batch's file workers)
does first: leave Ctrl-C to the main process and die with it.

Ctrl-C in a terminal signals the whole process group. A helper that took it itself could die
half-way through a file, or, if it survived while the main process exited, wait for work for
ever, an orphan holding the terminal's pipes. So helpers ignore it; the main process decides
(a batch finishes the files in progress, see :mod:`.segment_batch`), and on Linux the helper is
killed as soon as the main process ends, however it ends (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import os
import signal
import sys


def follow_main_process() -> None:
    """Ignore SIGINT; on Linux, get SIGKILL when the parent process dies (and exit at once if it
    already has)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the parent died before that
            os._exit(1)
