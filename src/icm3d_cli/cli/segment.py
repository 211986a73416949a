"""``icm3d segment``: scans in, instance-labelled clouds and JSON summaries out."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from icm3d_cli.cli.console import info, report_errors, settings, stderr, warn
from icm3d_cli.pipeline.models import DEFAULT_MODEL, shipped_model_names

if TYPE_CHECKING:
    from icm3d_cli.pipeline.segment_batch import FileResult, Job


class RichReporter:
    """Files and blocks as a Rich progress display on stderr (a terminal only), and one line per
    finished file."""

    def __init__(self) -> None:
        self.progress = None
        self.files = self.blocks_task = None
        self.total = 0

    def start(self, jobs) -> None:
        self.total = len(jobs)
        if settings.quiet or not stderr.is_terminal:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), console=stderr, transient=True)
        self.files = self.progress.add_task("files", total=len(jobs))
        self.blocks_task = self.progress.add_task("blocks", total=None)
        self.progress.start()

    def file_started(self, job: Job) -> None:
        if self.progress:
            self.progress.update(self.blocks_task, description=f"blocks of {job.input.name}", completed=0, total=None)

    def blocks(self, job: Job, done: int, total: int) -> None:
        if self.progress:
            self.progress.update(self.blocks_task, description=f"blocks of {job.input.name}", completed=done, total=total)

    def file_done(self, job: Job, result: FileResult) -> None:
        if self.progress:
            self.progress.advance(self.files)
        if result.status == "failed":
            stderr.print(f"error: {result.error}", style="red", markup=False)
            if settings.verbose and result.traceback:
                stderr.print(result.traceback, markup=False)
        elif result.status == "skipped" and result.warnings:  # made with another model or settings
            warn(f"skipped {job.input} ({job.ply.name} exists): {result.warnings[0]}")
        elif result.status == "skipped":
            info(f"skipped {job.input} ({job.ply.name} exists; --overwrite redoes it)")
        else:
            info(f"wrote {job.ply} ({result.points:,} points, {result.instances} instances, {result.seconds:.1f} s)")

    def warning(self, message: str) -> None:
        warn(message)

    def close(self) -> None:
        if self.progress:
            self.progress.stop()


def segment(
    inputs: Annotated[list[str], typer.Argument(help="Point-cloud files, folders or globs.", show_default=False)],
    model: Annotated[str, typer.Option("-m", "--model", help=f"Model folder or shipped model name ({', '.join(shipped_model_names()) or 'none installed'}).")] = DEFAULT_MODEL,
    out_dir: Annotated[Path | None, typer.Option("-o", "--out-dir", help="Output folder (default: beside each input).")] = None,
    recursive: Annotated[bool, typer.Option("--recursive", help="Look into subfolders of folder inputs.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo files whose outputs exist.")] = False,
    block_size: Annotated[float | None, typer.Option("--block-size", help="Block edge in metres (default: the model's, usually 1.0).")] = None,
    stride: Annotated[float | None, typer.Option("--stride", help="Block stride in metres (default: the model's, usually 0.5).")] = None,
    score_threshold: Annotated[float | None, typer.Option("--score-threshold", help="Keep cubes scoring above this (default: the model's, usually 0.3; no effect for a model that decodes by votes, as the default does).")] = None,
    nms_iou: Annotated[float | None, typer.Option("--nms-iou", help="Mask IoU above which NMS drops the weaker instance (default: the model's: 0.2 for indoor-synthetic, 0.3 for scannet-dev).")] = None,
    min_points: Annotated[int | None, typer.Option("--min-points", help="Drop block instances of fewer network points (voxels) (default: the model's).")] = None,
    scan_min_points: Annotated[int | None, typer.Option("--scan-min-points", help="Drop merged instances of fewer network points (voxels); 0: --min-points (default: the model's, 100 for indoor-synthetic).")] = None,
    voxel_size: Annotated[float | None, typer.Option("--voxel-size", help="Thin the scan to one point per cube of this edge (metres) for the network; 0 keeps all (default: the model's, 4 cm for the room models, 5 mm for tabletop-synthetic, scaled with --block-size).")] = None,
    color_by: Annotated[str, typer.Option("--color-by", help="Recolour the output for viewers: instance, semantic or none (original colours kept as input_red/green/blue).")] = "none",
    preview: Annotated[bool, typer.Option("--preview", help="Also write X.icm3d.png: top and oblique views coloured by instance.")] = False,
    workers: Annotated[int, typer.Option("--workers", help="Files processed in parallel (processes; threads split between them).")] = 1,
    block_workers: Annotated[int | None, typer.Option("--block-workers", help="Helper processes sharing each file's blocks with the main one; same outputs, less time on a multi-core CPU (default: 1 with 2+ cores for files of 1 MB or more, 24 MB where the helper is spawned: macOS, Windows, --threads above 1; else 0; none while --workers > 1 runs several files at once).", show_default=False)] = None,
    device: Annotated[str | None, typer.Option("--device", help="auto, cpu, cuda or cuda:N (default: the global --device).")] = None,
    precision: Annotated[str, typer.Option("--precision", help="fp32 or bf16.")] = "fp32",
    scale: Annotated[float, typer.Option("--scale", help="Multiply coordinates by this to get metres (0.001 for millimetres); outputs keep the input's coordinates.")] = 1.0,
    up: Annotated[str, typer.Option("--up", help="The file's up: z, -y for a level depth camera's frame (x right, y down, z forward), y, x, -x, -z, or a direction X,Y,Z in the file's coordinates (a tilted camera's up, from its pose). Outputs keep the input's coordinates.")] = "z",
    fields: Annotated[str | None, typer.Option("--fields", help="Label fields of the input: instance=NAME,semantic=NAME.")] = None,
    fmt: Annotated[str | None, typer.Option("--format", help="Read every input as this format (ply, pcd, npy, npz, txt, las, e57) instead of by suffix.")] = None,
) -> None:
    """Segment scans into object instances.

    For each input X writes X.icm3d.ply (every input point, in input order, with its properties
    and instance, semantic and score added) and X.icm3d.json (the objects found); --preview adds
    X.icm3d.png. A run over a folder, a glob or several files also writes summary.json (into -o,
    else the folder). Files whose outputs exist are skipped unless --overwrite, so rerunning an
    interrupted batch resumes it; a file that fails is reported and the others are still written.
    """
    with report_errors():
        from icm3d_cli.cli.console import DEVICE_PATTERN
        from icm3d_cli.errors import UsageError

        if device is not None and not DEVICE_PATTERN.match(device):
            raise UsageError(f"--device must be auto, cpu, cuda or cuda:N, got {device!r}")
        from icm3d_cli.pipeline.models import resolve_model

        folder = resolve_model(model)  # a missing model is reported before any input is read
        from icm3d_cli.pipeline.segment import SegmentOptions
        from icm3d_cli.pipeline.segment_batch import BatchOptions, plan_jobs

        options = SegmentOptions(block_size=block_size, stride=stride, score_threshold=score_threshold, nms_iou=nms_iou,
                                 min_points=min_points, scan_min_points=scan_min_points, voxel_size=voxel_size, scale=scale, up=up)
        batch = BatchOptions(out_dir=out_dir, recursive=recursive, overwrite=overwrite, preview=preview,
                             color_by=color_by.lower(), fields=fields, workers=workers, threads=settings.threads,
                             block_workers=block_workers or 0, fmt=fmt)
        jobs = plan_jobs(inputs, out_dir, recursive, preview)  # input errors before the model loads
        result = _run(inputs, jobs, folder, options, batch, block_workers, device or settings.device, precision)
        failed = result.failed
        done = len(result.results) - len(failed)
        if result.summary is not None:
            info(f"wrote {result.summary}")
        if failed:
            if done:
                stderr.print(f"error: {len(failed)} of {len(result.results)} files failed: "
                             + ", ".join(str(r.input) for r in failed), style="red", markup=False)
            raise typer.Exit(result.exit_code())


def _run(inputs, jobs, folder, options, batch, block_workers, device, precision):
    """Load the model, start the block workers (right after the model loads, before any scan is
    read: see ``block_workers.start_for_command``), then segment."""
    from icm3d_cli import api
    from icm3d_cli.cli.console import INFERENCE_THREADS, configure_torch
    from icm3d_cli.pipeline import block_workers as helpers

    todo = [j.input for j in jobs if batch.overwrite or not j.done()]
    threads = settings.threads or INFERENCE_THREADS
    count = helpers.auto_count(todo, batch.workers, device, threads) if block_workers is None else block_workers
    configure_torch(default=INFERENCE_THREADS)
    loaded = api.load_model(folder, device, precision)
    if options.score_threshold is not None and loaded.config.candidates == "votes":
        warn("--score-threshold has no effect: this model takes its candidates from votes, not cube scores")
    one_at_a_time = batch.workers == 1 or len(todo) < 2
    workers = helpers.start_for_command(loaded, count if todo and one_at_a_time else 0, threads)
    try:
        return api.segment_files(inputs, loaded, options, batch, RichReporter(), workers)
    finally:
        if workers is not None:
            workers.close()
