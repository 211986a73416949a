"""``icm3d evaluate``: predictions against ground truth with the benchmarks' own metrics."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from icm3d_cli.cli.console import info, report_errors, stdout


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100.0 * value:.1f}"


def _table(title: str, columns: list[str], per_class: dict[str, dict[str, Any]], means: dict[str, Any], keys: list[str]):
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    table.add_column("class")
    for c in columns:
        table.add_column(c, justify="right")
    for name, row in per_class.items():
        table.add_row(name, *(_pct(row[k]) for k in keys))
    table.add_section()
    table.add_row("mean", *(_pct(means[k]) for k in means))
    return table


def present(result: dict[str, Any]) -> None:
    """The evaluation as tables (percent) on stdout."""
    sc, s3, sem, ag = result["scannet"], result["s3dis"], result["semantic"], result["class_agnostic"]
    stdout.print(_table("ScanNet AP", ["AP", "AP50", "AP25"], sc["per_class"],
                        {k: sc[k] for k in ("mAP", "AP50", "AP25")}, ["AP", "AP50", "AP25"]))
    stdout.print(_table("S3DIS coverage / precision / recall (IoU 0.5)", ["Cov", "WCov", "Prec", "Rec"], s3["per_class"],
                        {k: s3[k] for k in ("mCov", "mWCov", "mPrec", "mRec")}, ["Cov", "WCov", "Prec", "Rec"]))
    stdout.print(_table("Semantic IoU", ["IoU"], sem["per_class"], {"mIoU": sem["mIoU"]}, ["IoU"]))
    stdout.print(f"semantic overall accuracy: {_pct(sem['oAcc'])}", markup=False)
    from rich.table import Table

    table = Table(title="Class-agnostic", title_justify="left")
    for k in ag:
        table.add_column(k, justify="right")
    table.add_row(*(_pct(v) for v in ag.values()))
    stdout.print(table)
    n = result["num_scans"]
    stdout.print(f"{n} scan{'' if n == 1 else 's'}, {len(result['classes'])} classes "
                 "('-': undefined, e.g. a class without ground-truth instances, or none of --min-points points for AP; "
                 "means leave them out)", markup=False)


def evaluate(
    predictions: Annotated[list[Path] | None, typer.Argument(help="Predicted labelled clouds: files, or folders of X.icm3d.* outputs.", show_default=False)] = None,
    gt: Annotated[list[Path] | None, typer.Option("--gt", help="Ground-truth labelled clouds (files or folders); X.icm3d.ply pairs with X.ply (any format).")] = None,
    classes: Annotated[Path | None, typer.Option("--classes", help="Class list: one name per line, line index = class id (default: from the predictions' JSON summaries).")] = None,
    exclude_classes: Annotated[str, typer.Option("--exclude-classes", help="Comma-separated classes that are not instances (e.g. wall,floor): void for every instance metric.")] = "",
    min_points: Annotated[int, typer.Option("--min-points", help="ScanNet AP ignores GT instances and predictions with fewer points.")] = 100,
    fields: Annotated[str | None, typer.Option("--fields", help="Ground-truth label fields: instance=NAME,semantic=NAME.")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write every metric (fractions in [0, 1], null where undefined) to this file; '-' prints JSON on stdout instead of tables.")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace the --json file if it exists.")] = False,
    model: Annotated[str | None, typer.Option("--model", help="Segment --data with this model (folder or shipped name), then evaluate.")] = None,
    data: Annotated[str | None, typer.Option("--data", help="Dataset spec for --model: synthetic:indoor[:N], scannet:PATH, s3dis:PATH, folder:PATH.")] = None,
    split: Annotated[str, typer.Option("--split", help="With --data: all scans, or the train/val side of the default room split.")] = "all",
    synthetic_seed: Annotated[int, typer.Option("--synthetic-seed", help="With synthetic --data: which generated scans (training uses 0 and 1).")] = 9000,
    rooms: Annotated[str, typer.Option("--rooms", help="With --data: only these rooms (comma-separated names or prefixes), e.g. scene0006,scene0007, the ScanNet validation rooms of the model cards.")] = "",
    block_workers: Annotated[int | None, typer.Option("--block-workers", help="With --model: helper processes sharing each scan's blocks, as in segment (default: 1 on a CPU with 2+ cores).", show_default=False)] = None,
    drop_colour: Annotated[bool, typer.Option("--drop-colour", help="With --model: segment every scan as if it had no colours (how much the model leans on them).")] = False,
) -> None:
    """Score predicted instances against ground truth, as the benchmarks compute it.

    Protocols: ScanNet AP (mAP over IoU 0.50:0.05:0.90, AP50, AP25, as the official script), S3DIS
    mCov/mWCov/mPrec/mRec (SGPN/ASIS protocol), semantic IoU and accuracy, and class-agnostic AP and
    coverage for class-free methods. Tables in percent on stdout.
    """
    with report_errors():
        from icm3d_cli.errors import UsageError

        if model or data:
            if not (model and data) or predictions or gt:
                raise UsageError("--model and --data go together, without prediction files or --gt")
            if json_out is not None and str(json_out) != "-":
                from icm3d_cli.io.atomic import check_writable

                check_writable(json_out, overwrite)
            if block_workers is not None and block_workers < 0:
                raise UsageError(f"--block-workers must be at least 0, got {block_workers}")
            from icm3d_cli.cli.console import INFERENCE_THREADS, configure_torch, settings
            from icm3d_cli.pipeline import block_workers as helpers
            from icm3d_cli.pipeline.evaluate import evaluate_model
            from icm3d_cli.pipeline.models import open_model

            configure_torch(default=INFERENCE_THREADS)
            loaded = open_model(model, device=settings.device, option="--model")
            count = int(helpers.usable_cores() >= 2) if block_workers is None else block_workers
            workers = helpers.start_for_command(loaded, count, settings.threads or INFERENCE_THREADS)
            try:
                result = evaluate_model(loaded, data, split, synthetic_seed, [r.strip() for r in rooms.split(",") if r.strip()] or None,
                                        progress=lambda k, n, name: info(f"[{k}/{n}] {name}"), workers=workers,
                                        drop_colour=drop_colour)
            finally:
                if workers is not None:
                    workers.close()
            _output(result, json_out, overwrite)
            return

        if drop_colour:
            raise UsageError("--drop-colour goes with --model and --data (it changes what the model sees)")
        if rooms:
            raise UsageError("--rooms goes with --model and --data (for files, name the ones to score)")
        if not predictions or not gt:
            raise UsageError("give prediction files and --gt ground-truth files")
        if json_out is not None and str(json_out) != "-":
            from icm3d_cli.io.atomic import check_writable

            check_writable(json_out, overwrite)
        from icm3d_cli.metrics.evaluate import evaluate as run_metrics
        from icm3d_cli.pipeline.evaluate import (ground_truth_class_lists, iter_pairs, pair_files, resolve_classes,
                                                 with_ground_truth_classes)

        pairs = pair_files(predictions, gt)
        gt_lists = ground_truth_class_lists(pairs)
        names = with_ground_truth_classes(resolve_classes(pairs, classes, gt_lists), gt_lists)
        excluded = [c.strip() for c in exclude_classes.split(",") if c.strip()]
        info(f"evaluating {len(pairs)} scan{'' if len(pairs) == 1 else 's'}")
        result = run_metrics(iter_pairs(pairs, fields, names, gt_lists), names, excluded, min_points)
        _output(result, json_out, overwrite)


def _output(result: dict[str, Any], json_out: Path | None, overwrite: bool) -> None:
    text = json.dumps(result, indent=2)
    if json_out is not None and str(json_out) == "-":
        stdout.print(text, markup=False)
        return
    present(result)
    if json_out is not None:
        from icm3d_cli.io.atomic import write_bytes_atomic

        write_bytes_atomic(json_out, (text + "\n").encode(), overwrite)
        info(f"wrote {json_out}")
