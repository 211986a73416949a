"""PLY (ascii, binary little/big endian) through plyfile. Meshes: the vertices are the points."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scalar_columns, scan_from_columns, storable
from icm3d_cli.scan import Scan

log = logging.getLogger("icm3d")

# numpy kinds PLY can store; 64-bit integers and bools are narrowed on write.
_PLY_SAFE = {np.dtype(t) for t in ("i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8")}


def read_ply(path: Path, fields: FieldMap | None = None) -> Scan:
    from plyfile import PlyData, PlyParseError

    try:
        with open(path, "rb") as f:
            if f.read(4).rstrip(b"\r\n") != b"ply":
                raise InputError("not a PLY file (it does not start with 'ply')", path)
            f.seek(0)
            ply = PlyData.read(f)
    except PlyParseError as e:
        raise InputError(f"malformed PLY ({e})", path) from e
    except (ValueError, EOFError, IndexError, UnicodeDecodeError, KeyError) as e:
        raise InputError(f"truncated or malformed PLY ({e})", path) from e
    if "vertex" not in ply:
        raise InputError("PLY has no vertex element", path)
    vertex = ply["vertex"]
    columns: dict[str, np.ndarray] = {}
    dropped = []
    for prop in vertex.properties:
        values = vertex.data[prop.name]
        if values.dtype == object:  # list property: not per-point scalar data
            dropped.append(f"list property {prop.name!r}")
            continue
        columns[prop.name] = np.ascontiguousarray(values).astype(values.dtype.newbyteorder("="), copy=False)
    dropped += [f"element {e.name!r}" for e in ply.elements if e.name != "vertex"]
    if dropped:
        log.warning("%s: %s not read (only the vertices' scalar properties are)", path, ", ".join(dropped))
    scan = scan_from_columns(columns, path, fields)
    scan.organised = organised_from_comments(ply.comments, scan.num_points)
    return scan


ORGANISED_COMMENT = "icm3d organised"  # "icm3d organised W H": the cloud's (width, height)


def organised_from_comments(comments: list[str], n: int) -> tuple[int, int] | None:
    for comment in comments:
        words = comment.split()
        if " ".join(words[:2]) == ORGANISED_COMMENT and len(words) == 4 and all(w.isdigit() for w in words[2:]):
            width, height = int(words[2]), int(words[3])
            if width * height == n:
                return width, height
    return None


def _ply_dtype(values: np.ndarray, name: str = "") -> np.ndarray:
    """Values in a type PLY can hold (int64 -> int32 when it fits, else float64; bool -> uint8;
    half floats -> float32; text and other non-numbers an input error)."""
    if values.dtype in _PLY_SAFE:
        return values
    values = storable(values, name, "PLY")
    if values.dtype in _PLY_SAFE:
        return values
    if np.issubdtype(values.dtype, np.integer):
        info = np.iinfo(np.int32)
        if values.size == 0 or (values.min() >= info.min and values.max() <= info.max):
            return values.astype(np.int32)
        return values.astype(np.float64)
    if np.issubdtype(values.dtype, np.floating):
        return values.astype(np.float32 if values.dtype.itemsize <= 4 else np.float64)
    raise TypeError(f"cannot store {values.dtype} in PLY")


def write_ply(path: Path, columns: dict[str, np.ndarray], ascii: bool = False,
              organised: tuple[int, int] | None = None) -> None:
    """Binary little-endian (or ``ascii``) PLY of the columns; an organised cloud's width and
    height go into a comment (``icm3d organised W H``), which PLY has no field for."""
    from plyfile import PlyData, PlyElement

    converted = {name: _ply_dtype(np.asarray(v), name) for name, v in scalar_columns(columns).items()}
    n = len(next(iter(converted.values())))
    record = np.empty(n, dtype=[(name, v.dtype.newbyteorder("<")) for name, v in converted.items()])
    for name, values in converted.items():
        record[name] = values
    element = PlyElement.describe(record, "vertex")
    comments = ["written by icm3d"] + ([f"{ORGANISED_COMMENT} {organised[0]} {organised[1]}"] if organised else [])
    PlyData([element], text=ascii, byte_order="<", comments=comments).write(str(path))
