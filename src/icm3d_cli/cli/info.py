"""``icm3d info``: what a point-cloud file holds (points, precision, extent, colours, labels, fields)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer

from icm3d_cli.cli.console import error_line, report_errors, stdout


def describe(path: Path, fmt: str | None, fields: str | None) -> dict[str, Any]:
    import numpy as np

    from icm3d_cli.io import read_scan

    scan = read_scan(path, fmt=fmt, fields=fields)
    finite = scan.finite_mask()
    pts = scan.xyz[finite]
    row: dict[str, Any] = {
        "file": str(path),
        "points": scan.num_points,
        "non_finite": int((~finite).sum()),
        "organised": list(scan.organised) if scan.organised else None,  # [width, height] of a depth image
        "units": {"name": scan.units[0], "metres": scan.units[1]} if scan.units else None,  # as the file declares
        "precision": str(scan.xyz.dtype),
        "bbox_min": pts.min(axis=0).tolist() if len(pts) else None,
        "bbox_max": pts.max(axis=0).tolist() if len(pts) else None,
        "colours": scan.rgb is not None,
        "instances": int(len(np.unique(scan.instance[scan.instance > 0]))) if scan.instance is not None else None,
        "semantic_classes": int(len(np.unique(scan.semantic[scan.semantic >= 0]))) if scan.semantic is not None else None,
        "label_fields": dict(scan.field_sources),
        "extra_fields": {k: str(v.dtype) for k, v in scan.extra.items()},
    }
    return row


def _files_of(path: Path) -> list[Path]:
    """The file itself, or the point-cloud files of a folder or glob (an empty folder is an error)."""
    from icm3d_cli.errors import InputError
    from icm3d_cli.pipeline.batch import expand_inputs

    files = expand_inputs([path], include_outputs=True)
    if not files:
        raise InputError("holds no point-cloud files (.ply, .pcd, .npy, .npz, .txt, .xyz, .pts, .csv, .las, .laz)", path)
    return files


TABLE_FIELDS = 6  # other fields named per file in the table (--json lists every one)


def _field_list(names: list[str]) -> str:
    """The table's "other fields" cell: the first few names, then how many more."""
    if not names:
        return "-"
    more = len(names) - TABLE_FIELDS
    return ", ".join(names[:TABLE_FIELDS]) + (f" +{more} more (--json lists them)" if more > 0 else "")


def info(
    inputs: Annotated[list[Path], typer.Argument(help="Point-cloud files (PLY, PCD, NPY, NPZ, TXT/XYZ/CSV, LAS/LAZ, E57), folders of them, or globs.", show_default=False)],
    fmt: Annotated[str | None, typer.Option("--format", help="Read every input as this format (ply, pcd, npy, npz, txt, las, e57) instead of by suffix.")] = None,
    fields: Annotated[str | None, typer.Option("--fields", help="Label fields: instance=NAME,semantic=NAME (NAME may be a column number for NPY/TXT).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object per file on stdout instead of a table.")] = False,
) -> None:
    """Describe point-cloud files: points, coordinate precision, extent, colours, labels and fields.

    A folder stands for the point-cloud files in it (icm3d's own outputs included). A file
    that cannot be read is reported and skipped; the others are still described.
    """
    rows, failures, last_code, files = [], 0, 0, 0
    for path in inputs:
        try:
            with report_errors():
                paths = _files_of(path)
        except typer.Exit as e:
            failures, last_code, files = failures + 1, e.exit_code, files + 1
            continue
        for file in paths:
            files += 1
            try:
                with report_errors():
                    rows.append(describe(file, fmt, fields))
            except typer.Exit as e:
                failures, last_code = failures + 1, e.exit_code
    if as_json:
        for row in rows:
            stdout.print(json.dumps(row), markup=False)
    elif rows:
        from rich.table import Table

        table = Table()
        table.add_column("file", overflow="fold", min_width=12)
        table.add_column("points", overflow="fold")  # may wrap: its notes (organised, non-finite) are words
        for name in ("type", "extent (m)", "rgb", "inst.", "classes"):
            table.add_column(name, no_wrap=True)
        table.add_column("other fields", overflow="fold", min_width=8)
        for r in rows:
            extent = "-" if r["bbox_min"] is None else "x".join(f"{b - a:.1f}" for a, b in zip(r["bbox_min"], r["bbox_max"]))
            table.add_row(
                r["file"], "\n".join([f"{r['points']:,}"]
                                      + ([f"{r['organised'][0]} x {r['organised'][1]}"] if r["organised"] else [])
                                      + ([f"{r['non_finite']:,} non-finite"] if r["non_finite"] else [])),
                r["precision"].replace("float", "f"), extent, "yes" if r["colours"] else "no",
                "-" if r["instances"] is None else str(r["instances"]),
                "-" if r["semantic_classes"] is None else str(r["semantic_classes"]),
                _field_list(list(r["extra_fields"])),
            )
        stdout.print(table)
    if failures:
        if rows:
            error_line(f"{failures} of {files} files could not be read")
            raise typer.Exit(1)
        raise typer.Exit(last_code)

