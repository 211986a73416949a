"""``segment`` over many files: planning outputs, skipping finished files, writing each file's
outputs, worker processes, and the run's ``summary.json``.

Per input ``X.<ext>`` the outputs are ``X.icm3d.ply``, ``X.icm3d.json`` and, with ``preview``,
``X.icm3d.png``, beside the input or under ``out_dir`` (folder inputs keep their subfolders
there). The JSON is written last, so a file counts as done when all its outputs exist; a rerun
of an interrupted batch skips done files and redoes the rest. Every output is written
atomically. A file that fails is recorded and the batch goes on.

With ``workers > 1`` files go to a pool of spawned processes; each loads the model once and uses
``threads // workers`` torch threads. Block progress comes back through a queue. Files done one at
a time can instead share their blocks with ``block_workers`` helper processes
(:mod:`.block_workers`).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from icm3d_cli.errors import EXIT_SOME_FAILED, EXIT_USAGE, Icm3dError, InputError, Terminated, UsageError
from icm3d_cli.io.atomic import check_out_dir
from icm3d_cli.pipeline.batch import expand_inputs, is_own_output
from icm3d_cli.pipeline.segment import SegmentOptions, scan_warnings, segment_scan, upright

if TYPE_CHECKING:
    from icm3d_cli.pipeline.block_workers import BlockWorkers
    from icm3d_cli.pipeline.models import Model
    from icm3d_cli.scan import Scan, Segmentation

log = logging.getLogger("icm3d")

COLOR_BY = ("none", "instance", "semantic")
SUMMARY_NAME = "summary.json"
NOT_RUN = "not run"  # the status of a file a stopped batch never reached
BATCH_VERSION = 1


@dataclass(frozen=True)
class Job:
    """One input and its outputs; ``index`` is its position in the run."""

    index: int
    input: Path
    ply: Path
    json: Path
    png: Path | None

    def outputs(self) -> list[Path]:
        return [p for p in (self.ply, self.png, self.json) if p is not None]

    def done(self) -> bool:
        try:
            return all(p.is_file() for p in self.outputs())
        except OSError:  # a name the file system cannot hold (too long): not done; writing it says why
            return False


@dataclass(frozen=True)
class BatchOptions:
    """How files are handled (the network settings are :class:`SegmentOptions`)."""

    out_dir: Path | None = None
    recursive: bool = False
    overwrite: bool = False
    preview: bool = False
    color_by: str = "none"
    fields: str | None = None
    workers: int = 1
    threads: int | None = None
    block_workers: int = 0
    fmt: str | None = None  # read every input as this format, not by its suffix

    def __post_init__(self) -> None:
        if self.out_dir is not None:
            object.__setattr__(self, "out_dir", Path(self.out_dir))  # a string from a script
        if self.color_by not in COLOR_BY:
            raise UsageError(f"--color-by must be one of {', '.join(COLOR_BY)}, got {self.color_by!r}")
        if self.workers < 1:
            raise UsageError(f"--workers must be at least 1, got {self.workers}")
        if self.block_workers < 0:
            raise UsageError(f"--block-workers must be at least 0, got {self.block_workers}")
        if self.fmt is not None:
            from icm3d_cli.io.registry import known_format

            known_format(self.fmt)  # a usage error before any file is read


@dataclass
class FileResult:
    """What happened to one input. ``status``: ``ok``, ``skipped`` (outputs existed), ``failed``,
    or ``not run`` (the batch was interrupted before it; a rerun does it)."""

    input: Path
    output: Path
    status: str
    points: int | None = None
    instances: int | None = None
    seconds: float = 0.0
    error: str | None = None
    exit_code: int = 0
    warnings: list[str] = field(default_factory=list)
    traceback: str | None = None

    def row(self) -> dict[str, Any]:
        return {"input": str(self.input), "output": str(self.output), "status": self.status,
                "points": self.points, "instances": self.instances, "seconds": round(self.seconds, 3),
                "error": self.error}


@dataclass
class BatchResult:
    jobs: list[Job]
    results: list[FileResult]
    summary: Path | None

    @property
    def failed(self) -> list[FileResult]:
        return [r for r in self.results if r.status == "failed"]

    def exit_code(self) -> int:
        """0 when nothing failed; 1 when some failed and others succeeded; the failures' own code
        (if they share one, else 1) when every input failed."""
        failed = self.failed
        if not failed:
            return 0
        if len(failed) < len(self.results):
            return EXIT_SOME_FAILED
        codes = {r.exit_code for r in failed}
        return codes.pop() if len(codes) == 1 else EXIT_SOME_FAILED


class Reporter:
    """Progress callbacks of a batch; the default does nothing (the CLI shows a Rich display)."""

    def start(self, jobs: Sequence[Job]) -> None: ...

    def file_started(self, job: Job) -> None: ...

    def blocks(self, job: Job, done: int, total: int) -> None: ...

    def file_done(self, job: Job, result: FileResult) -> None: ...

    def warning(self, message: str) -> None:
        log.warning(message)

    def close(self) -> None: ...


# --- planning --------------------------------------------------------------------------------


def output_stem(path: Path) -> str:
    return path.stem + ".icm3d"


def plan_jobs(inputs: Sequence[str | Path], out_dir: Path | None = None, recursive: bool = False,
              preview: bool = False) -> list[Job]:
    """One job per input file (see :func:`~icm3d_cli.pipeline.batch.expand_inputs`); glob matches
    that are icm3d outputs are left out; two inputs that would write the same output are a usage
    error; no file at all is an input error."""
    if out_dir is not None:
        check_out_dir(out_dir)
    seen: dict[Path, None] = {}
    targets: list[tuple[Path, Path]] = []
    for item in inputs:
        text = str(item)
        is_glob = any(ch in text for ch in "*?[") and not Path(text).exists()
        root = Path(text) if Path(text).is_dir() else None
        for path in expand_inputs([item], recursive=recursive):
            if is_glob and is_own_output(path):
                continue
            key = path.resolve()
            if key in seen:
                continue
            seen[key] = None
            if out_dir is None:
                dest = path.parent
            elif root is not None:
                dest = out_dir / path.parent.relative_to(root)
            else:
                dest = out_dir
            targets.append((path, dest))
    if not targets:
        hint = ""
        if not recursive and any(Path(str(i)).is_dir() and expand_inputs([i], recursive=True) for i in inputs):
            hint = " (there are some in subfolders: add --recursive)"
        raise InputError(f"no point-cloud files found{hint}", ", ".join(str(i) for i in inputs))
    jobs, owners = [], {}
    for i, (path, dest) in enumerate(targets):
        stem = output_stem(path)
        ply = dest / f"{stem}.ply"
        key = output_key(ply)
        if key in owners:
            raise UsageError(f"{path} and {owners[key]} would both write {ply}; "
                             "rename one or segment them into different -o folders")
        owners[key] = path
        jobs.append(Job(i, path, ply, dest / f"{stem}.json", dest / f"{stem}.png" if preview else None))
    return jobs


def output_key(path: Path) -> str:
    """What makes two output paths one file: the resolved path, without case where the usual
    file systems ignore it (macOS's APFS, Windows' NTFS: ``Scan.ply`` and ``scan.ply`` from two
    folders would write one ``-o`` file)."""
    key = os.path.normcase(str(path.resolve()))
    return key.lower() if sys.platform in ("darwin", "win32") else key  # as they compare names (not casefold's ß = ss)


def summary_path(inputs: Sequence[str | Path], jobs: Sequence[Job], out_dir: Path | None) -> Path | None:
    """Where the run's summary goes: a run over a folder, a glob or several files writes
    ``summary.json`` into ``out_dir``, else into the first folder input, else beside the first
    input; a single file named on its own gets none."""
    folders = [Path(str(i)) for i in inputs if Path(str(i)).is_dir()]
    globbed = any(any(ch in str(i) for ch in "*?[") and not Path(str(i)).exists() for i in inputs)
    if not folders and not globbed and len(jobs) <= 1:
        return None
    if out_dir is not None:
        return out_dir / SUMMARY_NAME
    if folders:
        return folders[0] / SUMMARY_NAME
    return jobs[0].input.parent / SUMMARY_NAME


# --- one file --------------------------------------------------------------------------------


class _Capture(logging.Handler):
    """Collects the icm3d warnings of one file (worker processes hand them back this way)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def coloured_scan(scan: Scan, segmentation: Segmentation, color_by: str) -> Scan:
    """The scan to write: with ``color_by`` instance/semantic its rgb shows the labels (the
    input's own colours kept as ``input_red/green/blue``), else unchanged."""
    if color_by == "none":
        return scan
    from icm3d_cli.render import label_colours

    labels = segmentation.instance if color_by == "instance" else segmentation.semantic.astype(np.int64) + 1
    extra = dict(scan.extra)
    if scan.rgb is not None:
        own = scan.rgb if scan.rgb_stored is None else scan.rgb_stored  # as the file stored them
        extra = {**{f"input_{c}": own[:, i].copy() for i, c in enumerate(("red", "green", "blue"))}, **extra}
    return replace(scan, rgb=label_colours(labels), rgb_stored=None, extra=extra,
                   field_sources={k: v for k, v in scan.field_sources.items() if k != "rgb"})


def _existing(job: Job, current: Mapping[str, Any] | None = None) -> FileResult:
    """A skipped job, with its counts read back from its JSON where possible; failed (exit 2)
    if that JSON says another input wrote the outputs (``scan.las`` done, now ``scan.laz``).
    ``current`` (the run's model ``name``/``sha256`` and ``settings``): a JSON of another model
    or other settings gives the skipped result a warning naming them."""
    points = instances = None
    doc: dict = {}
    try:
        doc = json.loads(job.json.read_text(encoding="utf-8"))
        points, instances = doc.get("num_points"), doc.get("num_instances")
        recorded = doc.get("input_name")
    except (OSError, ValueError, AttributeError):
        recorded = None
    if isinstance(recorded, str) and recorded != job.input.name:
        return FileResult(job.input, job.ply, "failed", exit_code=EXIT_USAGE,
                          error=f"{job.input}: {job.ply} exists but was written for {recorded}; "
                                "pass --overwrite or choose another -o folder")
    result = FileResult(job.input, job.ply, "skipped", points, instances)
    changed = outputs_made_otherwise(doc, current) if current is not None and isinstance(doc, dict) else []
    if changed:
        result.warnings.append(f"its outputs were made with {', '.join(changed)} than this run's; --overwrite redoes it")
    return result


def outputs_made_otherwise(doc: Mapping[str, Any], current: Mapping[str, Any]) -> list[str]:
    """What a summary's run did otherwise than ``current``: ``another model (NAME)``, ``other
    settings (KEYS)``; empty when the same (or the summary does not say)."""
    out = []
    model = doc.get("model") if isinstance(doc.get("model"), dict) else {}
    if model.get("sha256") and model.get("sha256") != current["sha256"]:
        out.append(f"another model ({model.get('name')})")
    recorded = doc.get("settings") if isinstance(doc.get("settings"), dict) else {}
    now = json.loads(json.dumps(current["settings"]))  # as the summary holds them
    keys = sorted(k for k in now if k in recorded and recorded[k] != now[k])
    if keys:
        out.append(f"other settings ({', '.join(keys)})")
    return out


def _unreported(job: Job, began: float) -> FileResult:
    """A job a stopped batch has no result for: ``ok`` when all its outputs are there all the same
    and were written since the batch ``began`` (a worker finished it while the batch stopped;
    older outputs are a previous run's), else ``not run``."""
    if job.done():
        try:
            fresh = all(p.stat().st_mtime >= began for p in job.outputs())
        except OSError:
            fresh = False
        done = _existing(job) if fresh else None
        if done is not None and done.status == "skipped":
            return replace(done, status="ok")
    return FileResult(job.input, job.ply, NOT_RUN)


def segment_file(job: Job, model: Model, options: SegmentOptions, batch: BatchOptions,
                 progress=None, workers: BlockWorkers | None = None) -> FileResult:
    """Read, segment and write one job (its blocks shared with ``workers``); errors become a
    failed :class:`FileResult`."""
    from icm3d_cli.io import read_scan, write_scan
    from icm3d_cli.io.atomic import write_bytes_atomic
    from icm3d_cli.io.fields import storable
    from icm3d_cli.pipeline.summary import scan_summary

    capture = _Capture()
    log.addHandler(capture)
    t0 = time.perf_counter()
    result = FileResult(job.input, job.ply, "ok")
    try:
        scan = read_scan(job.input, fmt=batch.fmt, fields=batch.fields)
        result.points = scan.num_points
        for name, values in scan.extra.items():  # a field the PLY output cannot hold: said before the network runs
            storable(values[:0], name, "PLY")
        for message in scan_warnings(scan.xyz, model, options, scan.organised, scan.units,
                                     scan.rgb is not None):
            log.warning("%s: %s", job.input, message)
        segmentation, timings = segment_scan(scan, model, options, progress, workers)
        result.instances = len(segmentation.instances)
        write_scan(job.ply, coloured_scan(scan, segmentation, batch.color_by), segmentation, overwrite=True)
        if job.png is not None:
            from icm3d_cli.render import label_colours, render_views

            render_views(upright(scan.xyz, options.up), label_colours(segmentation.instance), job.png,  # seen z-up
                         title=f"{job.input.name}: {len(segmentation.instances)} instances", overwrite=True)
        timings["total"] = time.perf_counter() - t0
        settings = options.resolved(model) | {"color_by": batch.color_by}
        doc = scan_summary(scan, segmentation, model.name, model.sha256, model.class_names, settings, timings)
        write_bytes_atomic(job.json, (json.dumps(doc, indent=2) + "\n").encode("utf-8"), overwrite=True)
    except Icm3dError as e:
        message = str(e) if e.path else f"{job.input}: {e}"  # every line names its file
        result.status, result.error, result.exit_code = "failed", message, e.exit_code
        result.traceback = traceback.format_exc()
    except OSError as e:  # writing the outputs (reading raises InputError): choose another -o
        result.status, result.exit_code = "failed", EXIT_USAGE
        folder = Path(e.filename).parent if e.filename else job.ply.parent  # the file: a temporary name
        result.error = f"{job.input}: cannot write in {folder} ({e.strerror or e})"
        result.traceback = traceback.format_exc()
    except MemoryError:
        result.status, result.error, result.exit_code = "failed", f"{job.input}: out of memory", EXIT_SOME_FAILED
    except Exception as e:  # noqa: BLE001 - one bad file must not stop the batch
        result.status, result.exit_code = "failed", EXIT_SOME_FAILED
        result.error = f"{job.input}: internal error: {type(e).__name__}: {e}"
        result.traceback = traceback.format_exc()
    finally:
        log.removeHandler(capture)
    result.seconds = time.perf_counter() - t0
    result.warnings = capture.messages
    return result


# --- workers ---------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_init(folder: str, device: str, precision: str, threads: int, queue) -> None:
    from icm3d_cli.pipeline.helper_process import follow_main_process

    follow_main_process()
    import torch

    from icm3d_cli.pipeline.models import open_model

    torch.set_num_threads(threads)
    logger = logging.getLogger("icm3d")
    logger.handlers.clear()
    logger.addHandler(logging.NullHandler())
    logger.setLevel(logging.WARNING)
    logger.propagate = False
    _WORKER["model"] = open_model(folder, device, precision)
    _WORKER["queue"] = queue


def _worker_run(job: Job, options: SegmentOptions, batch: BatchOptions) -> FileResult:
    queue = _WORKER["queue"]
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.monotonic()
        if done == total or now - last[0] > 0.2:
            last[0] = now
            queue.put((job.index, done, total))

    return segment_file(job, _WORKER["model"], options, batch, progress)


def _stop_now(workers: list) -> None:
    """Kill a pool's worker processes and wait for them, 5 s at most in all (a stop that must not
    wait: nothing they hold is finished or written afterwards; a file they were writing leaves
    only its hidden temporary, ``.X.icm3d.<hex>.tmp.ply``, never taken as an input)."""
    for worker in workers:
        worker.kill()
    deadline = time.monotonic() + 5.0
    for worker in workers:
        worker.join(timeout=max(0.0, deadline - time.monotonic()))


def died_result(job: Job, error: BaseException, interrupted: bool) -> FileResult:
    """The result of a file whose worker process died: failed, unless a Ctrl-C had stopped the
    batch (Windows signals every process of the console, so it takes the workers down too): then
    the file was not run, and a rerun does it."""
    if interrupted:
        return FileResult(job.input, job.ply, NOT_RUN)
    return FileResult(job.input, job.ply, "failed", error=f"{job.input}: worker process died ({error})",
                      exit_code=EXIT_SOME_FAILED)


def _run_parallel(jobs: list[Job], model: Model, options: SegmentOptions, batch: BatchOptions,
                  reporter: Reporter, results: dict[int, FileResult]) -> None:
    import multiprocessing as mp
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    import torch

    from icm3d_cli.pipeline.helper_process import starting_helpers

    ctx = mp.get_context("spawn")
    events = ctx.Queue()
    workers = min(batch.workers, len(jobs))
    threads = max(1, (batch.threads or torch.get_num_threads()) // workers)
    by_index = {j.index: j for j in jobs}
    interrupted = False
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init,
                             initargs=(str(model.folder), str(model.device), model.precision, threads, events)) as pool:
        pending = {}
        started: set[int] = set()

        def collect(fut) -> None:
            job = pending.pop(fut)
            try:
                result = fut.result()
            except BrokenProcessPool as e:
                result = died_result(job, e, interrupted)
            for message in result.warnings:
                reporter.warning(message)
            results[job.index] = result
            if result.status != NOT_RUN:
                reporter.file_done(job, result)

        try:
            with starting_helpers():  # the pool starts its processes on these submissions
                for job in jobs:
                    pending[pool.submit(_worker_run, job, options, batch)] = job
            while pending:
                done, _ = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        index, d, total = events.get_nowait()
                    except queue_mod.Empty:
                        break
                    if index not in started:
                        started.add(index)
                        reporter.file_started(by_index[index])
                    reporter.blocks(by_index[index], d, total)
                for fut in done:
                    collect(fut)
        except KeyboardInterrupt as e:
            interrupted = type(e)  # handled below, once this exception and its traceback are gone
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        if interrupted is Terminated:  # SIGTERM: a deadline follows (a cluster's SIGKILL), stop now
            workers_now = list((getattr(pool, "_processes", None) or {}).values())  # gone after shutdown
            pool.shutdown(wait=False, cancel_futures=True)
            _stop_now(workers_now)
            for fut in [f for f in pending if f.done() and not f.cancelled()]:
                collect(fut)
        elif interrupted:
            # Ctrl-C: start no more files but let the workers finish theirs (they ignore it);
            # a second Ctrl-C stops at once, and the workers die with this process
            # (helper_process), their unfinished outputs not written
            running = min(sum(f.running() for f in pending), workers)  # the pool queues one ahead, "running" too
            if running:
                reporter.warning(f"interrupted: finishing the {running} file(s) in progress "
                                 "(Ctrl-C again stops now); run the same command to do the rest")
            try:
                pool.shutdown(wait=True, cancel_futures=True)
            except KeyboardInterrupt:  # the second: leave now, without waiting again on the way out
                pool.shutdown(wait=False)
            for fut in [f for f in pending if f.done() and not f.cancelled()]:
                collect(fut)
    if interrupted:
        # the pool's queues and ours released now (the process's exit skips their finalisers,
        # and the resource tracker would warn about their semaphores)
        del pool, events, pending
        raise interrupted()


# --- the batch -------------------------------------------------------------------------------


def write_summary(path: Path, model: Model, results: Sequence[FileResult]) -> None:
    from icm3d_cli.io.atomic import write_bytes_atomic

    doc = {
        "icm3d_batch_version": BATCH_VERSION,
        "model": {"name": model.name, "sha256": model.sha256},
        "num_files": len(results),
        "num_ok": sum(r.status == "ok" for r in results),
        "num_skipped": sum(r.status == "skipped" for r in results),
        "num_failed": sum(r.status == "failed" for r in results),
        "num_not_run": sum(r.status == NOT_RUN for r in results),
        "failed": [str(r.input) for r in results if r.status == "failed"],
        "files": [r.row() for r in results],
    }
    write_bytes_atomic(path, (json.dumps(doc, indent=2) + "\n").encode("utf-8"), overwrite=True)


def run_batch(inputs: Sequence[str | Path], model: Model, options: SegmentOptions = SegmentOptions(),
              batch: BatchOptions = BatchOptions(), reporter: Reporter | None = None,
              workers: BlockWorkers | None = None) -> BatchResult:
    """Segment every input (files, folders, globs); see the module docstring. Files done one
    at a time share their blocks with ``workers`` (the caller's, started early and closed by it),
    else with ``batch.block_workers`` helpers started here (on the CPU only)."""
    began = time.time()  # outputs written since then are this run's (_unreported)
    reporter = reporter or Reporter()
    jobs = plan_jobs(inputs, batch.out_dir, batch.recursive, batch.preview)
    summary = summary_path(inputs, jobs, batch.out_dir)
    if summary is not None and summary.is_dir():  # said before any work, as for the outputs
        raise UsageError("is a folder; name the file to write", summary)
    # the settings as used (a --stride above the block size fails here, before any file and
    # before the summary of an earlier run could be rewritten)
    current = {"sha256": model.sha256, "settings": options.resolved(model) | {"color_by": batch.color_by}}
    results: dict[int, FileResult] = {}
    todo = []
    own = None
    reporter.start(jobs)
    try:
        for job in jobs:
            if job.done() and not batch.overwrite:
                results[job.index] = _existing(job, current)
                reporter.file_done(job, results[job.index])
            else:
                todo.append(job)
        if batch.workers > 1 and len(todo) > 1:
            _run_parallel(todo, model, options, batch, reporter, results)
        else:
            if workers is None and batch.block_workers and todo and model.device.type == "cpu":
                from icm3d_cli.pipeline.block_workers import BlockWorkers

                own = workers = BlockWorkers(model, batch.block_workers)
            for job in todo:
                reporter.file_started(job)
                result = segment_file(job, model, options, batch, lambda d, t, job=job: reporter.blocks(job, d, t),
                                      workers)
                results[job.index] = result
                reporter.file_done(job, result)
    finally:
        if own is not None:
            own.close()
        reporter.close()
        ordered = [results.get(j.index) or _unreported(j, began) for j in jobs]
        if summary is not None and ordered:
            try:
                write_summary(summary, model, ordered)
            except OSError as e:
                log.warning("cannot write %s (%s)", summary, e.strerror or e)
                summary = None  # the result names only what was written
    return BatchResult(jobs, [results[j.index] for j in jobs], summary)
