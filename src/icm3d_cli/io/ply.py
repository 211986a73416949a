"""PLY (ascii, binary little/big endian). Meshes: the vertices are the points.

Binary files go through plyfile. ASCII files whose first element is the vertices, with scalar
properties only (what point-cloud tools write), are read and written here a chunk of lines at a
time (plyfile's text path took 14 s to read and 47 s to write a million points); others through
plyfile.
"""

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

    with open(path, "rb") as f:
        if f.read(4).rstrip(b"\r\n") != b"ply":
            raise InputError("not a PLY file (it does not start with 'ply')", path)
    fast = _read_ascii_vertices(path)
    if fast is not None:
        columns, comments, others = fast
        if others:
            log.warning("%s: %s not read (only the vertices' scalar properties are)", path,
                        ", ".join(f"element {e!r}" for e in others))
        scan = scan_from_columns(columns, path, fields)
        scan.organised = organised_from_comments(comments, scan.num_points)
        return scan
    try:
        with open(path, "rb") as f:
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


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
             "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
             "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
PLY_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
             "f4": "float", "f8": "double"}


def _read_ascii_vertices(path: Path, chunk: int = 100_000) -> tuple[dict[str, np.ndarray], list[str], list[str]] | None:
    """``(columns, comments, other elements)`` of an ASCII PLY whose first element is ``vertex``
    with scalar properties only, parsed here; None for any other PLY (plyfile reads it)."""
    import itertools

    from icm3d_cli.io.numbers import number_rows, whole_numbers

    with open(path, "rb") as f:
        lines = []
        for raw in itertools.islice(f, 10_000):
            if not raw.isascii():
                return None  # plyfile's rules for names that are not ASCII
            lines.append(raw.decode("ascii").strip())
            if lines[-1] == "end_header":
                break
        else:
            return None
        words = [line.split() for line in lines]
        if len(words) < 2 or words[1] != ["format", "ascii", "1.0"]:
            return None
        comments = [w[1] if len(w) > 1 else "" for w in (line.split(None, 1) for line in lines) if w[:1] == ["comment"]]
        elements: list[tuple[str, int, list[tuple[str, str]]]] = []
        for w in words[2:-1]:
            if w[:1] == ["element"] and len(w) == 3 and w[2].isdigit():
                elements.append((w[1], int(w[2]), []))
            elif w[:1] == ["property"]:
                if not elements:
                    return None  # a property before any element: plyfile refuses it
                if len(elements) > 1:
                    continue  # the later elements' are not read
                if len(w) != 3 or w[1] not in PLY_TYPES:
                    return None  # a list property of the vertices (or an unknown type): plyfile's work
                elements[-1][2].append((w[2], PLY_TYPES[w[1]]))
            elif w[:1] not in (["comment"], ["obj_info"], []):
                return None  # anything else: plyfile decides
        if not elements or elements[0][0] != "vertex" or not elements[0][2]:
            return None
        _, count, props = elements[0]
        if len({name for name, _ in props}) != len(props):
            return None  # a property named twice: plyfile refuses it
        width = len(props)
        parts, rows = [], 0
        while rows < count and (raw := list(itertools.islice(f, min(chunk, count - rows)))):
            if any(not line.strip() for line in raw):
                return None  # blank lines inside the vertices: plyfile decides
            parts.append(number_rows(raw, width, rows, path, "vertex"))
            rows += len(raw)
        later = sum(c for _, c, _ in elements[1:])
        if rows == count and later and sum(1 for line in f if line.strip()) < later:
            raise InputError(f"the header declares {count:,} vertices and {later:,} more rows (faces...) than the "
                             "file holds (truncated)", path)
        if rows == count and not later and (extra := sum(1 for line in f if line.strip())):
            log.warning("%s: it holds %d more rows than the %s vertices its header declares; they are not read",
                        path, extra, f"{count:,}")
    if rows != count:
        raise InputError(f"the header declares {count:,} vertices but the file holds {rows:,} (truncated)", path)
    table = np.concatenate(parts) if parts else np.zeros((0, width))
    columns: dict[str, np.ndarray] = {}
    for j, (name, dtype) in enumerate(props):
        native = np.dtype(dtype).newbyteorder("=")
        columns[name] = whole_numbers(table[:, j], native, name, path) if native.kind in "iu" else table[:, j].astype(native)
    return columns, comments, [e[0] for e in elements[1:] if e[1] > 0]


def _write_ascii_ply(path: Path, columns: dict[str, np.ndarray], comments: list[str]) -> None:
    from icm3d_cli.io.numbers import write_rows

    n = len(next(iter(columns.values())))
    header = ["ply", "format ascii 1.0", *(f"comment {c}" for c in comments), f"element vertex {n}",
              *(f"property {PLY_NAMES[v.dtype.str.lstrip('<>|=')]} {name}" for name, v in columns.items()), "end_header"]
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        write_rows(f, list(columns.values()))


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


def ply_names(columns: dict[str, np.ndarray], path: Path) -> dict[str, np.ndarray]:
    """The columns under names PLY can hold (one word of ASCII: LAS extra bytes, NPZ keys and E57
    fields may have spaces or other letters): others with ``_`` for each space or non-ASCII
    letter (``my label`` -> ``my_label``; ``_`` in front while the name is taken), warned."""
    out: dict[str, np.ndarray] = {}
    renamed = []
    for name, values in columns.items():
        if name.isascii() and len(name.split()) == 1 and name.strip() == name:
            out[name] = values
            continue
        new = "".join(c if c.isascii() and not c.isspace() else "_" for c in name) or "_"
        while new in out or new in columns:
            new = "_" + new
        out[new] = values
        renamed.append(f"{name!r} as {new}")
    if renamed:
        log.warning("%s: fields whose names PLY cannot hold (one word of ASCII) are written as: %s", path.name,
                    ", ".join(renamed))
    return out


def write_ply(path: Path, columns: dict[str, np.ndarray], ascii: bool = False,
              organised: tuple[int, int] | None = None, target: Path | None = None) -> None:
    """Binary little-endian (or ``ascii``) PLY of the columns; an organised cloud's width and
    height go into a comment (``icm3d organised W H``), which PLY has no field for. ``target``:
    the name warnings give (``path`` may be a temporary one)."""
    from plyfile import PlyData, PlyElement

    converted = ply_names({name: _ply_dtype(np.asarray(v), name) for name, v in scalar_columns(columns).items()},
                          target or path)
    comments = ["written by icm3d"] + ([f"{ORGANISED_COMMENT} {organised[0]} {organised[1]}"] if organised else [])
    if ascii:
        _write_ascii_ply(path, converted, comments)
        return
    n = len(next(iter(converted.values())))
    record = np.empty(n, dtype=[(name, v.dtype.newbyteorder("<")) for name, v in converted.items()])
    for name, values in converted.items():
        record[name] = values
    element = PlyElement.describe(record, "vertex")
    PlyData([element], text=ascii, byte_order="<", comments=comments).write(str(path))
