"""NumPy files.

- NPY: an ``(N, k)`` array, or an organised ``(H, W, k)`` one (kept as ``Scan.organised``); more
  columns than rows (and more than 16) is refused as transposed. Columns 0-2 are x, y, z; with
  k >= 6, columns 3-5 are nx, ny, nz if they are unit vectors, else r, g, b if
  their values can be colours (0-255 or 0-1; else ``c3``-``c5``, with a warning); further
  columns are kept as ``c6``, ``c7``, ... and become labels with
  ``--fields instance=7,semantic=6``.
- NPZ: named arrays: coordinates as ``xyz``/``coord``/``points``/``positions``/``pos`` (N, 3), colours as
  ``rgb``/``color``/``colors`` (N, 3), labels as ``instance``/``semantic`` (and the usual aliases),
  optional ``class_names`` and ``organised`` (width, height; or coordinates as ``(H, W, 3)``);
  every other (N,) or (N, k) array is kept as an extra field ((N, 1) as (N,)); arrays of
  Python objects are left out (never unpickled), with a warning.
"""

from __future__ import annotations

import io
import logging
import zipfile
import zlib
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scan_from_columns, unnamed_columns
from icm3d_cli.scan import Scan

log = logging.getLogger("icm3d")

XYZ_KEYS = ("xyz", "coord", "coords", "points", "positions", "pos")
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
    """An ``(N, k)`` array, or an organised ``(H, W, k)`` one (a depth camera's image), k >= 3."""
    array = _load(path)
    organised = None
    if array.ndim == 3 and array.shape[2] >= 3:
        organised = (array.shape[1], array.shape[0]) if array.shape[0] > 1 else None  # one row: no image
        array = array.reshape(-1, array.shape[2])
    if array.dtype.names:
        raise InputError(f"holds a structured array (fields {', '.join(array.dtype.names)}); save plain "
                         "(N, k) numbers, or an NPZ of named arrays", path)
    if array.ndim != 2 or array.shape[1] < 3:
        raise InputError(f"expected an (N, 3+) or organised (H, W, 3+) array, got shape {array.shape}", path)
    if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise InputError(f"expected a plain array of real numbers, got {array.dtype}", path)
    if array.shape[1] > max(array.shape[0], TRANSPOSED_MIN_COLUMNS):  # a cloud has more points than fields
        raise InputError(f"shape {array.shape}: more columns than rows, a transposed (k, N) array? "
                         "save it as (N, k), one row per point", path)
    scan = scan_from_columns(unnamed_columns(array, source=path), path, fields)
    scan.organised = organised if organised and organised[0] * organised[1] == scan.num_points else None
    return scan


TRANSPOSED_MIN_COLUMNS = 16  # fewer columns than this: a tiny cloud, not a transposed one


def read_npz(path: Path, fields: FieldMap | None = None) -> Scan:
    with _load(path) as archive:
        arrays = {}
        for k in archive.files:
            try:
                arrays[k] = archive[k]
            except ValueError as e:  # an object array: never unpickled; metadata beside the points
                if "pickle" not in str(e):
                    raise InputError(f"unreadable array {k!r} ({e})", path) from None
                log.warning("%s: array %r holds Python objects, which icm3d never loads: left out", path, k)
            except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
                raise InputError(f"array {k!r} is damaged ({e})", path) from None
    named = sorted((k for k in arrays if k.lower() in XYZ_KEYS), key=lambda k: XYZ_KEYS.index(k.lower()))
    key = next((k for k in named if arrays[k].shape[-1:] == (3,)), named[0] if named else None)  # xyz before a (N, 6) points
    if key is None:
        raise InputError(f"NPZ has no coordinates (expected one of {', '.join(XYZ_KEYS)})", path)
    xyz = arrays.pop(key)
    organised = _organised(arrays.pop(ORGANISED_KEY, None))
    if xyz.ndim == 3 and xyz.shape[2] == 3:  # an organised (H, W, 3) cloud: its arrays (H, W, ...)
        height, width = xyz.shape[:2]
        organised = (width, height) if height > 1 else None
        arrays = {k: v.reshape(height * width, *v.shape[2:]) if v.shape[:2] == (height, width) else v
                  for k, v in arrays.items()}
        xyz = xyz.reshape(-1, 3)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise InputError(f"{key!r} must be (N, 3) or (H, W, 3), got {xyz.shape}", path)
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
        if values.ndim == 2 and values.shape[1] == 1:  # (N, 1): a column saved as a matrix (labels, often)
            values = values[:, 0]
        if values.ndim == 1:
            columns[name] = values
        elif len(values) != len(xyz):
            raise InputError(f"array {name!r} has {len(values)} rows for {len(xyz)} points", path)
        else:
            multi[name] = values.reshape(len(values), -1)
    scan = scan_from_columns(columns, path, fields, class_names=class_names)
    scan.extra.update(multi)
    scan.organised = organised if organised and organised[0] * organised[1] == scan.num_points else None
    return scan


ORGANISED_KEY = "organised"  # NPZ: (width, height) of an organised cloud


def _organised(value: np.ndarray | None) -> tuple[int, int] | None:
    if value is None or value.shape != (2,) or not np.issubdtype(value.dtype, np.integer):
        return None
    return int(value[0]), int(value[1])


def write_npz(path: Path, columns: dict[str, np.ndarray], class_names: list[str] | None = None,
              organised: tuple[int, int] | None = None) -> None:
    """Compressed NPZ: ``xyz`` (source precision), ``rgb`` (as stored: uint8, or the source's
    16-bit or float colours), every other column by name, and
    an organised cloud's ``organised`` (width, height)."""
    cols = dict(columns)
    arrays: dict[str, np.ndarray] = {"xyz": np.stack([cols.pop("x"), cols.pop("y"), cols.pop("z")], axis=1)}
    if all(k in cols for k in ("red", "green", "blue")):
        arrays["rgb"] = np.stack([cols.pop("red"), cols.pop("green"), cols.pop("blue")], axis=1)
    arrays.update(cols)
    if class_names is not None:
        arrays["class_names"] = np.array(class_names, dtype=str)
    if organised is not None:
        arrays[ORGANISED_KEY] = np.array(organised, dtype=np.int64)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    path.write_bytes(buffer.getvalue())
