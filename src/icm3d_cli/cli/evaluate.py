"""``icm3d evaluate``: predictions against ground truth with the benchmarks' own metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import not_built, report_errors


def evaluate(
    predictions: Annotated[list[Path], typer.Argument(help="Predicted labelled clouds (files or folders).", show_default=False)],
    gt: Annotated[list[Path], typer.Option("--gt", help="Ground-truth labelled clouds (files or folders).")],
) -> None:
    """Score predicted instances against ground truth (ScanNet AP, S3DIS coverage, semantic IoU)."""
    with report_errors():
        not_built("evaluate", "the metrics are not built yet")
