"""LAS / LAZ through laspy (the optional ``las`` extra: ``pip install 'icm3d[las]'``).

Coordinates are the scaled float64 values (georeferenced data keeps its centimetres). Colours are
16-bit in LAS and become uint8. ``classification`` is kept as an ordinary field (ASPRS codes are
not our class indices); make it the label with ``--fields semantic=classification``. Extra-bytes
dimensions named ``instance``/``semantic`` are read as labels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scan_from_columns
from icm3d_cli.scan import Scan

SKIP = {"X", "Y", "Z", "x", "y", "z"}


def _laspy():
    try:
        import laspy
    except ImportError as e:
        raise InputError(
            "reading LAS/LAZ needs laspy: install the extra with  pip install 'icm3d[las]'"
        ) from e
    return laspy


def read_las(path: Path, fields: FieldMap | None = None) -> Scan:
    laspy = _laspy()
    try:
        las = laspy.read(str(path))
    except Exception as e:  # laspy raises many types for bad files
        raise InputError(f"unreadable LAS/LAZ ({e})", path) from e
    columns: dict[str, np.ndarray] = {
        "x": np.asarray(las.x, dtype=np.float64),
        "y": np.asarray(las.y, dtype=np.float64),
        "z": np.asarray(las.z, dtype=np.float64),
    }
    for name in las.point_format.dimension_names:
        if name in SKIP:
            continue
        values = np.asarray(las[name])
        columns[name] = values.astype(values.dtype.newbyteorder("="), copy=False)
    return scan_from_columns(columns, path, fields)
