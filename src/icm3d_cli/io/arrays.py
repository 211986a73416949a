"""NumPy files.

- NPY: an ``(N, k)`` array. Columns 0-2 are x, y, z; with k >= 6, columns 3-5 are r, g, b if
  their values can be colours (0-255 or 0-1; else ``c3``-``c5``, with a warning); further
  columns are kept as ``c6``, ``c7``, ... and become labels with
  ``--fields instance=7,semantic=6``.
- NPZ: named arrays: coordinates as ``xyz``/``coord``/``points``/``positions`` (N, 3), colours as
  ``rgb``/``color``/``colors`` (N, 3), labels as ``instance``/``semantic`` (and the usual aliases),
  optional ``class_names``; every other (N,) or (N, k) array is kept as an extra field.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scan_from_columns, unnamed_columns
from icm3d_cli.scan import Scan

XYZ_KEYS = ("xyz", "coord", "coords", "points", "positions")
RGB_KEYS = ("rgb", "color", "colors")


def _load(path: Path, **kw):
    try:
        return np.load(path, allow_pickle=False, **kw)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        if "pickle" in str(e):  # NumPy takes any file that is not .npy/.npz for a pickle, and says so
            with open(path, "rb") as f:
                magic = f.read(6)
            what = ("holds pickled Python objects, which icm3d never loads (save plain numeric arrays)"
                    if magic == b"\x93NUMPY" else "is not a NumPy .npy or .npz file")
            raise InputError(what, path) from None
        raise InputError(f"unreadable NumPy file ({e})", path) from e


def read_npy(path: Path, fields: FieldMap | None = None) -> Scan:
    array = _load(path)
    if array.ndim != 2 or array.shape[1] < 3:
        raise InputError(f"expected an (N, 3+) array, got shape {array.shape}", path)
    if array.dtype.names or not np.issubdtype(array.dtype, np.number):
        raise InputError(f"expected a plain numeric array, got {array.dtype}", path)
    return scan_from_columns(unnamed_columns(array, source=path), path, fields)


def read_npz(path: Path, fields: FieldMap | None = None) -> Scan:
    with _load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    key = next((k for k in arrays if k.lower() in XYZ_KEYS), None)
    if key is None:
        raise InputError(f"NPZ has no coordinates (expected one of {', '.join(XYZ_KEYS)})", path)
    xyz = arrays.pop(key)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"{key!r} must be (N, 3), got {xyz.shape}", path)
    class_names = None
    if "class_names" in arrays:
        class_names = [str(c) for c in arrays.pop("class_names").tolist()]
    columns: dict[str, np.ndarray] = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
    rgb_key = next((k for k in arrays if k.lower() in RGB_KEYS), None)
    if rgb_key is not None:
        rgb = arrays.pop(rgb_key)
        if rgb.ndim != 2 or rgb.shape[1] < 3:
            raise InputError(f"{rgb_key!r} must be (N, 3), got {rgb.shape}", path)
        columns.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    multi: dict[str, np.ndarray] = {}
    for name, values in arrays.items():
        if values.ndim == 0:
            continue  # scalar metadata
        if values.ndim == 1:
            columns[name] = values
        elif len(values) != len(xyz):
            raise InputError(f"array {name!r} has {len(values)} rows for {len(xyz)} points", path)
        else:
            multi[name] = values.reshape(len(values), -1)
    scan = scan_from_columns(columns, path, fields, class_names=class_names)
    scan.extra.update(multi)
    return scan


def write_npz(path: Path, columns: dict[str, np.ndarray], class_names: list[str] | None = None) -> None:
    """Compressed NPZ: ``xyz`` (source precision), ``rgb`` uint8, and every other column by name."""
    cols = dict(columns)
    arrays: dict[str, np.ndarray] = {"xyz": np.stack([cols.pop("x"), cols.pop("y"), cols.pop("z")], axis=1)}
    if all(k in cols for k in ("red", "green", "blue")):
        arrays["rgb"] = np.stack([cols.pop("red"), cols.pop("green"), cols.pop("blue")], axis=1)
    arrays.update(cols)
    if class_names is not None:
        arrays["class_names"] = np.array(class_names, dtype=str)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    path.write_bytes(buffer.getvalue())
