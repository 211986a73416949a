"""``icm3d segment``: scans in, instance-labelled clouds and JSON summaries out."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import not_built, report_errors


def segment(
    inputs: Annotated[list[Path], typer.Argument(help="Point-cloud files, folders or globs.", show_default=False)],
    model: Annotated[str, typer.Option("-m", "--model", help="Model folder or shipped model name.")] = "indoor-synthetic",
    out_dir: Annotated[Path | None, typer.Option("-o", "--out-dir", help="Output folder (default: beside each input).")] = None,
    recursive: Annotated[bool, typer.Option("--recursive", help="Look into subfolders of folder inputs.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Redo files whose outputs exist.")] = False,
) -> None:
    """Segment scans into object instances.

    For each input X writes X.icm3d.ply (every input point, in input order, with instance, semantic
    and score added) and X.icm3d.json (the objects found).
    """
    with report_errors():
        not_built("segment", "needs the ICM-3D core and a trained model")
