"""``icm3d convert``: one point-cloud file to another format, every field kept."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icm3d_cli.cli.console import info, report_errors


def convert(
    source: Annotated[Path, typer.Argument(help="Input point cloud (PLY, PCD, NPY, NPZ, TXT/XYZ/CSV, LAS/LAZ, E57).", show_default=False)],
    target: Annotated[Path, typer.Argument(help="Output file: .ply, .npz or .pcd.", show_default=False)],
    fmt: Annotated[str | None, typer.Option("--format", help="Read the input as this format instead of by suffix.")] = None,
    fields: Annotated[str | None, typer.Option("--fields", help="Label fields: instance=NAME,semantic=NAME (NAME: a field, or a column number of a table without a header).")] = None,
    scale: Annotated[float | None, typer.Option("--scale", help="Multiply the coordinates by this (0.001: millimetres to metres, as training and segment expect).")] = None,
    ascii: Annotated[bool, typer.Option("--ascii", help="Write ASCII PLY/PCD instead of binary.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace TARGET if it exists.")] = False,
) -> None:
    """Convert a point cloud to PLY, NPZ or PCD.

    Every point is kept, in order, with its colours, labels and extra fields, and the coordinates
    keep their precision (double stays double); --scale multiplies them (the only change).
    """
    with report_errors():
        import math

        from icm3d_cli.errors import UsageError
        from icm3d_cli.io import read_scan, write_scan
        from icm3d_cli.io.atomic import check_writable
        from icm3d_cli.io.registry import writable_format

        if scale is not None and not (math.isfinite(scale) and scale > 0):
            raise UsageError(f"--scale {scale}: must be a positive number")
        if target.is_dir():
            raise UsageError(f"{target} is a folder: give the output file's name (e.g. {target / source.stem}.ply)")
        writable_format(target)  # both before a long read of a large source
        check_writable(target, overwrite)
        scan = read_scan(source, fmt=fmt, fields=fields)
        if scale is not None:
            scan.xyz = scan.xyz * scan.xyz.dtype.type(scale)
        write_scan(target, scan, overwrite=overwrite, ascii=ascii)
        info(f"wrote {target} ({scan.num_points:,} points)")
