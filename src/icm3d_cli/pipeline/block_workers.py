"""Helper processes that share one scan's blocks with the main process (``segment --block-workers``).

A helper runs whole batches, neighbourhoods, network and decoder (:func:`.windows.run_batch`),
on the block arrays the main process sends it, and sends back the decoded windows. The main
process hands a batch to a helper while one has room (two batches each, so a helper never waits
for the next), computes the following batches itself meanwhile, and uses every result in tiling
order, so block merging sees exactly what a run without helpers sees: the outputs are the same
(tested). A helper takes batches only once it has started (a spawned process imports torch and
opens the model, 2-3 s on the development machine), so the main process never waits for one
that is still starting; start helpers early (the CLI does, before it loads its own model) and
keep them for all the files of a run.

Why processes, and whole batches: the Python parts of the network and of the neighbourhood code
hold the GIL, so a thread computing neighbourhoods beside the network doubled the network's
time; a ``DataLoader`` worker computing only neighbourhoods was slower than none (its tensors
come back through fresh shared memory, which this VM backs slowly). Here each process does its
share of all the work on its own memory (docs/BENCHMARKS.md, "Block workers").
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from icm3d_cli.data.blocks import Tiling
    from icm3d_cli.model.decode import DecodeSettings
    from icm3d_cli.pipeline.models import Model
    from icm3d_cli.pipeline.windows import WindowArrays, WindowResult

AUTO_MIN_BYTES = 1 << 20  # ``--block-workers`` by default only for files this large (about 45k points)
BATCHES_PER_HELPER = 2  # handed out ahead, so a helper has the next batch when it finishes one
MAX_AHEAD = 64  # batches the main process computes ahead of the one merging waits for
HELPER_TIMEOUT = 120.0  # seconds to wait for a helper's batch (one takes well under a second) before doing it here

_HELPER: dict[str, Any] = {}


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def auto_count(paths: list[os.PathLike[str]], file_workers: int = 1, device: str = "cpu") -> int:
    """The default number of block workers: 1 on a CPU with two or more cores when files are done
    one at a time and one of ``paths`` holds at least AUTO_MIN_BYTES (a small scan is done before
    a helper has started), else 0."""
    if file_workers > 1 or device.startswith("cuda") or usable_cores() < 2:
        return 0
    sizes = []
    for path in paths:
        try:
            sizes.append(os.path.getsize(path))
        except OSError:
            continue
    return int(any(size >= AUTO_MIN_BYTES for size in sizes))


def _quiet(threads: int) -> None:
    import logging
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    torch.set_num_threads(threads)
    logging.getLogger("icm3d").addHandler(logging.NullHandler())


def _init(folder: str, precision: str, threads: int) -> None:
    """A spawned helper: a fresh interpreter opening the model folder."""
    os.environ["OMP_NUM_THREADS"] = str(threads)  # the k-d tree's OpenMP threads, read at its import
    from icm3d_cli.allocator import keep_freed_memory
    from icm3d_cli.pipeline.models import open_model

    keep_freed_memory()
    _quiet(threads)
    _HELPER["model"] = open_model(folder, "cpu", precision)


def _init_forked(model: Model, threads: int) -> None:
    """A forked helper: the parent's model, inherited (the allocator settings are too)."""
    _quiet(threads)
    _HELPER["model"] = model


def _ready() -> str:
    return _HELPER["model"].sha256


def _run(arrays: WindowArrays, settings: DecodeSettings) -> tuple[list[WindowResult], dict[str, float]]:
    from icm3d_cli.pipeline.windows import run_batch

    timings: dict[str, float] = {}
    return run_batch(_HELPER["model"], arrays, settings, timings), timings


class BlockWorkers:
    """``count`` helper processes with ``model`` on the CPU; use them with
    :func:`ordered_batches` (or ``segment_scan(..., workers=)``), :meth:`close` them at the end
    (or use ``with``), and keep them for all the scans of a run.

    ``start="spawn"`` (the default) starts fresh interpreters that import torch and open the
    model's folder themselves (2-3 s before they take work; they refuse work if the folder's
    weights are not ``model``'s). ``start="fork"`` (Linux) copies this process and its loaded
    model at once, but is only safe before this process has run OpenMP code (neighbour searches,
    Open3D, torch on several threads), whose thread pools a forked child cannot use: the CLI
    forks its helpers right after loading the model, before reading any scan."""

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
        self._started = [self._pool.submit(_ready) for _ in range(count)]
        self.broken: str | None = None  # why the helpers are no longer used, once they fail

    def __enter__(self) -> BlockWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.broken:  # a helper that stopped answering would never take the exit sentinel
            for process in list((getattr(self._pool, "_processes", None) or {}).values()):
                process.kill()
        self._pool.shutdown(wait=True, cancel_futures=True)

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
                sha = started.result()
            except Exception as e:  # noqa: BLE001 - a helper that cannot start leaves the work to us
                self.broken = f"block worker failed to start: {type(e).__name__}: {e}"
                return 0
            if sha != model.sha256:
                self.broken = "block workers hold another model"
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
    ``workers`` when given (a batch whose helper fails, or takes more than HELPER_TIMEOUT, is
    done here instead, and the helpers are not used again: ``workers.broken`` says why). Adds the seconds per stage to ``timings`` (summed over the processes:
    CPU time, not wall time) and the number of samples the helpers did, ``helper_samples``."""
    from icm3d_cli.pipeline.windows import num_batches, run_batch, window_arrays

    n = num_batches(tiling, batch_size, pad)
    if workers is not None:
        timings.setdefault("helper_samples", 0.0)
    done: dict[int, tuple[WindowArrays, list[WindowResult]]] = {}
    handed: dict[int, tuple[WindowArrays, Future]] = {}
    assigned = 0  # batches below this one are done, handed out or already yielded

    def add(extra: dict[str, float]) -> None:
        for key, value in extra.items():
            timings[key] = timings.get(key, 0.0) + value

    for k in range(n):
        while k not in done:
            if workers is not None:
                room = workers.capacity(model) - len(handed)
                while room > 0 and assigned < n:
                    arrays = window_arrays(tiling, assigned, batch_size, pad)
                    handed[assigned] = (arrays, workers.submit(arrays, settings))
                    assigned += 1
                    room -= 1
            if k in handed:
                arrays, future = handed[k]
                if future.done() or assigned == n or len(done) >= MAX_AHEAD:
                    del handed[k]
                    try:
                        results, extra = future.result(timeout=HELPER_TIMEOUT)
                    except Exception as e:  # noqa: BLE001 - a helper died: do its batch here
                        workers.broken = f"block worker failed: {type(e).__name__}: {e}"
                        results = run_batch(model, arrays, settings, timings)
                    else:
                        add(extra)
                        timings["helper_samples"] = timings.get("helper_samples", 0.0) + arrays.stop - arrays.start
                    done[k] = (arrays, results)
                    continue
            arrays = window_arrays(tiling, assigned, batch_size, pad)  # k itself, or work ahead
            done[assigned] = (arrays, run_batch(model, arrays, settings, timings))
            assigned += 1
        yield done.pop(k)
