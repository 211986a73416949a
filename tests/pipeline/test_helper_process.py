"""Helper processes and Ctrl-C: started inside ``starting_helpers`` they hold SIGINT blocked from
their first instruction until ``follow_main_process`` ignores it."""

from __future__ import annotations

import multiprocessing as mp
import signal
import sys

import pytest

from icm3d_cli.pipeline.helper_process import follow_main_process, starting_helpers

pytestmark = pytest.mark.skipif(not hasattr(signal, "pthread_sigmask"), reason="no signal masks on this platform")


def _report(queue) -> None:
    """In the child: SIGINT blocked at start? then, after follow_main_process: ignored, unblocked?"""
    at_start = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    follow_main_process()
    after = signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
    queue.put((at_start, after, signal.getsignal(signal.SIGINT) == signal.SIG_IGN))


def _child_state(method: str, inside: bool) -> tuple[bool, bool, bool]:
    ctx = mp.get_context(method)
    queue = ctx.Queue()
    process = ctx.Process(target=_report, args=(queue,))
    if inside:
        with starting_helpers():
            process.start()
    else:
        process.start()
    state = queue.get(timeout=60)
    process.join(timeout=60)
    return state


@pytest.mark.parametrize("method", ["spawn"] + (["fork"] if sys.platform.startswith("linux") else []))
def test_helpers_started_inside_hold_sigint_blocked_until_they_ignore_it(method):
    before = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    assert _child_state(method, inside=True) == (True, False, True)
    assert _child_state(method, inside=False)[0] is False  # the window the block closes
    assert signal.pthread_sigmask(signal.SIG_BLOCK, set()) == before  # this process's mask restored
