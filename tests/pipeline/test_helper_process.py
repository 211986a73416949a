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


MAIN_THAT_DIES = r"""
import multiprocessing as mp, sys, time
from icm3d_cli.pipeline.helper_process import exit_with_parent

def helper(path):
    assert exit_with_parent()  # the macOS / Windows path (Linux uses PR_SET_PDEATHSIG)
    open(path, "w").write("watching")
    time.sleep(120)

if __name__ == "__main__":
    child = mp.get_context("spawn").Process(target=helper, args=(sys.argv[1],))
    child.start()
    print(child.pid, flush=True)
    time.sleep(120)
"""


def _gone(pid: int) -> bool:
    """The process has exited (no such process, or a zombie nobody has reaped yet)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_helper_watching_its_parent_ends_when_the_parent_is_killed(tmp_path):
    import os
    import subprocess
    import time

    script = tmp_path / "main.py"
    script.write_text(MAIN_THAT_DIES)
    ready = tmp_path / "ready"
    main = subprocess.Popen([sys.executable, str(script), str(ready)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        child = int(main.stdout.readline())
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists() and not _gone(child)
        main.kill()  # SIGKILL: no handler, no finaliser of the main process runs
        main.wait()
        deadline = time.monotonic() + 10
        while not _gone(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _gone(child)
    finally:
        main.kill()


def test_exit_with_parent_needs_a_multiprocessing_parent():
    from icm3d_cli.pipeline.helper_process import exit_with_parent

    assert exit_with_parent() is False  # the test process itself: nothing to watch, no thread


def _worker_signal(queue) -> None:
    from icm3d_cli.pipeline.train import _worker_init

    _worker_init(0)
    queue.put(signal.getsignal(signal.SIGINT) == signal.SIG_IGN)


def test_training_loader_workers_leave_ctrl_c_to_the_main_process():
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    process = ctx.Process(target=_worker_signal, args=(queue,))
    process.start()
    assert queue.get(timeout=120) is True
    process.join(timeout=60)


FIRST_SPAWN_INSIDE = r"""
import multiprocessing as mp, signal
from icm3d_cli.pipeline.helper_process import starting_helpers

def report(queue):
    queue.put(signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set()))

if __name__ == "__main__":
    ctx = mp.get_context("spawn")
    with starting_helpers():  # the process's first queue starts the resource tracker in here
        queue = ctx.Queue()
        child = ctx.Process(target=report, args=(queue,))
        child.start()
    print(queue.get(timeout=60))
    child.join()
"""


def test_helpers_start_blocked_even_when_their_queue_starts_the_resource_tracker(tmp_path):
    import os
    import subprocess

    script = tmp_path / "first.py"
    script.write_text(FIRST_SPAWN_INSIDE)
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert done.stdout.strip() == "True", done.stderr


MAIN_AS_PID_1 = r"""
import multiprocessing as mp, os, queue as q

def helper(out):
    from icm3d_cli.pipeline.helper_process import follow_main_process
    follow_main_process()  # in a container the main process may be pid 1: not a dead parent
    out.put("alive")

if __name__ == "__main__":
    assert os.getpid() == 1
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    child = ctx.Process(target=helper, args=(out,))
    child.start()
    try:
        print(out.get(timeout=20))
    except q.Empty:
        print("exited")
    child.join()
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux PID namespaces")
def test_helpers_of_a_main_process_that_is_pid_1_stay(tmp_path):
    import os
    import shutil
    import subprocess

    script = tmp_path / "pid1.py"
    script.write_text(MAIN_AS_PID_1)
    unshare = shutil.which("unshare")
    probe = subprocess.run([unshare, "-pf", "--mount-proc", "true"], capture_output=True) if unshare else None
    if probe is None or probe.returncode != 0:
        pytest.skip("cannot make a PID namespace here (needs unshare and the privilege)")
    done = subprocess.run([unshare, "-pf", "--mount-proc", sys.executable, str(script)], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert done.stdout.strip() == "alive", done.stderr
