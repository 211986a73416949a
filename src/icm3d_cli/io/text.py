"""Delimited text: TXT / XYZ / PTS / CSV, whitespace- or comma-separated columns.

An optional header line names the columns (``x,y,z,red,green,blue,instance``; ``//X Y Z`` and
``# x y z`` as other tools write them). Without one, columns are x, y, z, then nx, ny, nz when
the next three are unit vectors in every row, else r, g, b when there are at least six whose
values can be colours (S3DIS's ``x y z r g b``), then ``c6``, ``c7``, ... (use ``--fields``)
(:func:`~icm3d_cli.io.fields.unnamed_columns`); a ``.pts`` file of 4 or 7 columns is Leica's ``x y z intensity [r g b]``. A
first line holding a single integer (a point count, as in PTS files) is skipped. Coordinates are read as
float64: text carries any precision. UTF-8, with or without a byte-order mark.
"""

from __future__ import annotations

import warnings

from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scan_from_columns, unnamed_columns
from icm3d_cli.scan import Scan


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t.strip() for t in line.split(delimiter)] if delimiter else line.split()


def read_text(path: Path, fields: FieldMap | None = None) -> Scan:
    try:
        with open(path, encoding="utf-8-sig", errors="strict") as f:  # -sig: Excel's "CSV UTF-8" starts with a BOM
            lines = [f.readline() for _ in range(3)]
    except UnicodeDecodeError as e:
        raise InputError("not a text point cloud (binary content)", path) from e
    lines = [ln for ln in lines if ln.strip()]
    if not lines:
        raise InputError("the cloud has no points", path)
    delimiter = "," if "," in lines[-1] else None
    skip = 0
    names: list[str] | None = None
    first = lines[0].strip().lstrip("/#").strip()
    tokens = _split(first, delimiter)
    if len(tokens) == 1 and tokens[0].isdigit() and len(lines) > 1:
        skip = 1  # point count line
    elif not all(_is_number(t) for t in tokens):
        names = [t.strip().strip('"') for t in tokens]
        skip = 1
    try:
        with warnings.catch_warnings():  # "input contained no data": reported below as our own error
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(path, delimiter=delimiter, skiprows=skip, dtype=np.float64, ndmin=2, comments=None,
                               encoding="utf-8-sig")
    except ValueError as e:
        reason = str(e).split("; use `usecols`")[0]  # NumPy's advice names its own API
        raise InputError(f"malformed text cloud ({reason})", path) from e
    if table.shape[0] == 0:
        raise InputError("the cloud has no points", path)
    if names is not None:
        if len(names) != table.shape[1]:
            raise InputError(f"header names {len(names)} columns, rows have {table.shape[1]}", path)
        columns = {name: table[:, j] for j, name in enumerate(names)}
        return scan_from_columns(columns, path, fields, xyz_names=("x", "y", "z"))
    if table.shape[1] < 3:
        raise InputError(f"expected at least 3 columns (x y z), got {table.shape[1]}", path)
    # Leica PTS: x y z intensity [r g b]
    pts = path.suffix.lower() == ".pts" and table.shape[1] in (4, 7)
    return scan_from_columns(unnamed_columns(table, intensity_first=pts, source=path), path, fields)
