"""``icm3d export``: labelled clouds to other tools' formats, or a model to ONNX/TorchScript."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import not_built, report_errors


def export(
    inputs: Annotated[list[Path] | None, typer.Argument(help="Labelled clouds to export.", show_default=False)] = None,
    to: Annotated[str, typer.Option("--to", help="instances, scannet, s3dis, las, pcd, npz, csv, colored-ply, onnx, torchscript.")] = "",
) -> None:
    """Export labelled clouds (or a model) for the next tool."""
    with report_errors():
        not_built("export", "the exporters are not built yet")
