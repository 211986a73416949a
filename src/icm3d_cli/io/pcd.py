"""PCD (ascii, binary, binary_compressed) through Open3D's tensor I/O; every attribute kept.

Open3D groups some PCD fields: ``normal_x/y/z`` become ``normals`` and ``rgb``/``rgba`` become
``colors``. We split them back to scalar columns (``normal_x``...) so other formats can hold them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scalar_columns, scan_from_columns
from icm3d_cli.scan import Scan

NORMAL_NAMES = ("normal_x", "normal_y", "normal_z")


def _open3d():
    from icm3d_cli.open3d_import import import_open3d

    o3d = import_open3d()

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


def _looks_like_pcd(path: Path) -> None:
    """Open3D returns an empty cloud (with a C++ warning) for anything it cannot parse, so check
    the header ourselves first to give a useful message."""
    with open(path, "rb") as f:
        head = f.read(4096)
    text = head.decode("ascii", errors="replace")
    if "FIELDS" not in text or "DATA" not in text:
        raise InputError("not a PCD file (no FIELDS/DATA header)", path)


def read_pcd(path: Path, fields: FieldMap | None = None) -> Scan:
    _looks_like_pcd(path)
    o3d = _open3d()
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point or len(cloud.point.positions) == 0:
        raise InputError("PCD could not be read or has no points (truncated or malformed?)", path)
    columns: dict[str, np.ndarray] = {}
    for name, tensor in cloud.point.items():
        values = tensor.numpy()
        if name == "positions":
            columns["x"], columns["y"], columns["z"] = values.T.copy()
        elif name == "colors":
            columns["red"], columns["green"], columns["blue"] = values[:, :3].T.copy()
        elif name == "normals":
            for axis, col in zip(NORMAL_NAMES, values.T):
                columns[axis] = col.copy()
        elif values.ndim == 2 and values.shape[1] == 1:
            columns[name] = values[:, 0].copy()
        elif values.ndim == 1:
            columns[name] = values.copy()
        else:
            for j in range(values.shape[1]):
                columns[f"{name}_{j}"] = values[:, j].copy()
    return scan_from_columns(columns, path, fields)


def write_pcd(path: Path, columns: dict[str, np.ndarray], ascii: bool = False) -> None:
    """Binary PCD by default (``ascii`` for text); Open3D picks the format from the suffix."""
    o3d = _open3d()
    cols = scalar_columns(columns)
    cloud = o3d.t.geometry.PointCloud()
    xyz = np.stack([cols.pop("x"), cols.pop("y"), cols.pop("z")], axis=1)
    cloud.point.positions = o3d.core.Tensor(np.ascontiguousarray(xyz))
    if all(k in cols for k in ("red", "green", "blue")):
        rgb = np.stack([cols.pop("red"), cols.pop("green"), cols.pop("blue")], axis=1)
        cloud.point.colors = o3d.core.Tensor(np.ascontiguousarray(rgb.astype(np.uint8)))
    if all(k in cols for k in NORMAL_NAMES):
        normals = np.stack([cols.pop(k) for k in NORMAL_NAMES], axis=1)
        cloud.point.normals = o3d.core.Tensor(np.ascontiguousarray(normals))
    for name, values in cols.items():
        if values.dtype == np.bool_:
            values = values.astype(np.uint8)
        setattr(cloud.point, name, o3d.core.Tensor(np.ascontiguousarray(values.reshape(-1, 1))))
    if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=ascii):
        raise OSError(f"Open3D could not write {path}")
