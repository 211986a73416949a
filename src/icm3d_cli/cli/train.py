"""``icm3d train``: labelled scans in, a model folder out."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import not_built, report_errors


def train(
    data: Annotated[str, typer.Option("--data", help="Dataset spec: synthetic:indoor, scannet:PATH, s3dis:PATH, folder:PATH.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Run folder (config, checkpoints, metrics).")],
    config: Annotated[Path | None, typer.Option("-c", "--config", help="TOML config file.")] = None,
) -> None:
    """Train an ICM-3D model on labelled scans."""
    with report_errors():
        not_built("train", "needs the ICM-3D core and the data loaders")
