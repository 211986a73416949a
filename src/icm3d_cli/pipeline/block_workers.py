"""Helper processes that share one scan's blocks with the main process (``segment --block-workers``).

A helper runs whole batches, neighbourhoods, network and decoder (:func:`.windows.process_batch`),
on the block arrays the main process sends it, and sends back the decoded windows. The main
process hands a batch to a helper while one has room (two batches each, so a helper never waits
for the next), computes the following batches itself meanwhile, and uses every result in tiling
order, so block merging sees exactly what a run without helpers sees: the outputs are the same
(tested). A helper takes batches only once it has started (a spawned process imports torch and
opens the model, 2-3 s on the development machine; a forked one is ready at once), so the main
process never waits for one that is still starting; keep helpers for all the files of a run.

Why processes, and whole batches: the Python parts of the network and of the neighbourhood code
hold the GIL, so a thread computing neighbourhoods beside the network doubled the network's
time; a ``DataLoader`` worker computing only neighbourhoods was slower than none (its tensors
come back through fresh shared memory, which this VM backs slowly). Here each process does its
share of all the work on its own memory (docs/BENCHMARKS.md, "Block workers").
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

from icm3d_cli.pipeline.helper_process import follow_main_process, starting_helpers

if TYPE_CHECKING:
    from icm3d_cli.data.blocks import Tiling
    from icm3d_cli.model.decode import DecodeSettings
    from icm3d_cli.pipeline.models import Model
    from icm3d_cli.pipeline.windows import WindowArrays, WindowResult

AUTO_MIN_BYTES = 1 << 20  # ``--block-workers`` by default only for files this large (about 45k points)
# where helpers are spawned (macOS, Windows, more than one thread: see start_for_command) one
# starts in 2-3 s, about what the example room's 2.4 MB take whole: only for files ten times that
AUTO_MIN_BYTES_SPAWNED = 24 << 20
BATCHES_PER_HELPER = 2  # handed out ahead, so a helper has the next batch when it finishes one
MAX_AHEAD = 64  # batches the main process computes ahead of the one merging waits for
HELPER_TIMEOUT = 120.0  # seconds to wait for a helper's batch (one takes well under a second) before doing it here
CLOSE_TIMEOUT = 10.0  # seconds a helper gets to finish its batch and exit at close() before it is killed

_HELPER: dict[str, Any] = {}


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def auto_count(paths: list[os.PathLike[str]], file_workers: int = 1, device: str = "cpu", threads: int = 1) -> int:
    """The default number of block workers: 1 on a CPU with two or more cores when files are done
    one at a time and one of ``paths`` holds at least AUTO_MIN_BYTES, or AUTO_MIN_BYTES_SPAWNED
    where the helper would be spawned (a small scan is done before a helper has started), else 0."""
    if file_workers > 1 or device.startswith("cuda") or usable_cores() < 2:
        return 0
    least = AUTO_MIN_BYTES if start_method(threads) == "fork" else AUTO_MIN_BYTES_SPAWNED
    sizes = []
    for path in paths:
        try:
            sizes.append(os.path.getsize(path))
        except OSError:
            continue
    return int(any(size >= least for size in sizes))


def start_method(threads: int) -> str:
    """How the CLI starts block workers: forked on Linux with one torch thread (the parent's
    loaded model, ready at once), else spawned (fork is unsafe there: macOS, torch's threads)."""
    return "fork" if sys.platform.startswith("linux") and threads == 1 else "spawn"


def start_for_command(model: Model, count: int, threads: int) -> BlockWorkers | None:
    """The CLI's block workers for ``model`` (None for 0, or a model not on the CPU): forked on
    Linux with one torch thread (call it right after loading the model, before any scan is
    processed; see :class:`BlockWorkers`), else spawned."""
    if count < 1 or model.device.type != "cpu":
        return None
    return BlockWorkers(model, count, threads, start_method(threads))


def _quiet(threads: int) -> None:
    import logging

    import torch

    torch.set_num_threads(threads)
    logging.getLogger("icm3d").addHandler(logging.NullHandler())


def _init(folder: str, precision: str, threads: int) -> None:
    """A spawned helper: a fresh interpreter opening the model folder."""
    follow_main_process()
    os.environ["OMP_NUM_THREADS"] = str(threads)  # OpenMP's default, before torch loads its runtime
    from icm3d_cli.allocator import keep_freed_memory
    from icm3d_cli.pipeline.models import open_model

    keep_freed_memory()
    _quiet(threads)
    _HELPER["model"] = open_model(folder, "cpu", precision)


def _init_forked(model: Model, threads: int) -> None:
    """A forked helper: the parent's model, inherited (the allocator settings are too)."""
    follow_main_process()
    _quiet(threads)
    _HELPER["model"] = model


def _ready() -> tuple[str, str]:
    model = _HELPER["model"]
    return model.sha256, model.precision


def _run(arrays: WindowArrays, settings: DecodeSettings) -> tuple[list[WindowResult], dict[str, float]]:
    from icm3d_cli.pipeline.windows import process_batch

    timings: dict[str, float] = {}
    return process_batch(_HELPER["model"], arrays, settings, timings), timings


class BlockWorkers:
    """``count`` helper processes with ``model`` on the CPU; use them with
    :func:`ordered_batches` (or ``segment_scan(..., workers=)``), :meth:`close` them at the end
    (or use ``with``), and keep them for all the scans of a run.

    ``start="spawn"`` (the default) starts fresh interpreters that import torch and open the
    model's folder themselves (2-3 s before they take work; they are not used if the folder's
    recorded weights hash or the precision differ from ``model``'s). ``start="fork"`` (Linux) copies this process and its loaded
    model at once. Forking is safe only while this process's OpenMP has run on one thread: the
    k-d tree searches run on torch's OpenMP runtime (torch loads it first, for the whole
    process), and a child forked after searches on two or more threads hangs on its first
    search. The CLI forks only with one torch thread, right after loading the model."""

    def __init__(self, model: Model, count: int, threads: int = 1, start: str = "spawn") -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if count < 1:
            raise ValueError(f"need at least one block worker, got {count}")
        if model.device.type != "cpu":
            raise ValueError(f"block workers run on the CPU, not beside a model on {model.device}")
        if start not in ("spawn", "fork"):
            raise ValueError(f"start must be spawn or fork, got {start!r}")
        self.count = count
        if start == "fork":
            init, args = _init_forked, (model, threads)
        else:
            init, args = _init, (str(model.folder), model.precision, threads)
        self._pool = ProcessPoolExecutor(count, mp_context=mp.get_context(start), initializer=init, initargs=args)
        with starting_helpers(spawned=start == "spawn"):  # the pool starts its processes on these submissions
            self._started = [self._pool.submit(_ready) for _ in range(count)]
        self.broken: str | None = None  # why the helpers are no longer used, once they fail

    def __enter__(self) -> BlockWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the helpers: each finishes its batch and exits, or is killed after CLOSE_TIMEOUT
        (at once once they failed: one that stopped answering would never take the exit
        sentinel)."""
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        deadline = time.monotonic() + (0.0 if self.broken else CLOSE_TIMEOUT)  # a broken one: no waiting
        for process in processes:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join()
        self._pool.shutdown(wait=True)

    def capacity(self, model: Model) -> int:
        """Batches the helpers can hold now: 0 while none has started, or when they failed or
        hold another model than ``model`` (then they stay unused)."""
        if self.broken or model.device.type != "cpu":
            return 0
        ready = 0
        for started in self._started:
            if not started.done():
                continue
            try:
                held = started.result()
            except Exception as e:  # noqa: BLE001 - a helper that cannot start leaves the work to us
                self.broken = f"block worker failed to start: {type(e).__name__}: {e}"
                return 0
            if tuple(held) != (model.sha256, model.precision):
                self.broken = "block workers hold another model (or precision)"
                return 0
            ready += 1
        return BATCHES_PER_HELPER * ready

    def submit(self, arrays: WindowArrays, settings: DecodeSettings) -> Future:
        """The batch's future; a pool that broke gives a future holding the error (raised by
        ``result()``, where :func:`ordered_batches` does the batch itself)."""
        try:
            return self._pool.submit(_run, arrays, settings)
        except Exception as e:  # noqa: BLE001 - BrokenProcessPool, or shut down
            failed: Future = Future()
            failed.set_exception(e)
            return failed


def ordered_batches(tiling: Tiling, model: Model, settings: DecodeSettings, batch_size: int, pad: bool,
                    timings: dict[str, float], workers: BlockWorkers | None = None
                    ) -> Iterator[tuple[WindowArrays, list[WindowResult]]]:
    """Every batch of ``tiling`` with its decoded windows, in tiling order, shared with
    ``workers`` when given. A batch whose helper raises is done here instead; when the pool
    broke (a helper died) or a helper took more than HELPER_TIMEOUT, the helpers are not used
    again (``workers.broken`` says why) and the batches they still hold are done here at once.
    Adds the seconds per stage to ``timings`` (summed over the processes, so more than the
    wall time when helpers work) and the number of samples the helpers did, ``helper_samples``."""
    from icm3d_cli.pipeline.windows import num_batches, process_batch, window_arrays

    n = num_batches(tiling, batch_size, pad)
    if workers is not None:
        timings.setdefault("helper_samples", 0.0)
    done: dict[int, tuple[WindowArrays, list[WindowResult]]] = {}
    handed: dict[int, tuple[WindowArrays, Future]] = {}
    assigned = 0  # batches below this one are done, handed out or already yielded

    def from_helper(arrays: WindowArrays, future: Future) -> list[WindowResult] | None:
        if workers.broken:
            future.cancel()
            return None
        try:
            results, extra = future.result(timeout=HELPER_TIMEOUT)
        except (BrokenProcessPool, FutureTimeout) as e:
            workers.broken = f"block worker failed: {type(e).__name__}: {e}"
            return None
        except Exception:  # noqa: BLE001 - the batch itself failed there: do it here (and fail here)
            return None
        for key, value in extra.items():
            timings[key] = timings.get(key, 0.0) + value
        timings["helper_samples"] += arrays.stop - arrays.start
        return results

    try:
        for k in range(n):
            while k not in done:
                mine = None
                if k == assigned:  # nobody holds batch k yet: it is this process's
                    mine = window_arrays(tiling, k, batch_size, pad)
                    assigned += 1
                if workers is not None:  # the helpers take the next ones meanwhile
                    room = workers.capacity(model) - len(handed)
                    while room > 0 and assigned < n:
                        arrays = window_arrays(tiling, assigned, batch_size, pad)
                        handed[assigned] = (arrays, workers.submit(arrays, settings))
                        assigned += 1
                        room -= 1
                if mine is not None:
                    done[k] = (mine, process_batch(model, mine, settings, timings))
                    continue
                arrays, future = handed[k]  # below ``assigned``, not done: a helper holds it
                if workers.broken or future.done() or assigned == n or len(done) >= MAX_AHEAD:
                    del handed[k]
                    results = from_helper(arrays, future)
                    done[k] = (arrays, results if results is not None else process_batch(model, arrays, settings, timings))
                    continue
                arrays = window_arrays(tiling, assigned, batch_size, pad)  # work ahead while it does
                done[assigned] = (arrays, process_batch(model, arrays, settings, timings))
                assigned += 1
            yield done.pop(k)
    finally:  # stopped early (the consumer failed): the helpers' pending batches are not needed
        for _, future in handed.values():
            future.cancel()
