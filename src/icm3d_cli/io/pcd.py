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


def _pcd_header(data: bytes) -> tuple[dict[str, list[str]], int]:
    """The header's entries (keyword -> values) and the offset of the data after the DATA line."""
    entries: dict[str, list[str]] = {}
    offset = 0
    for raw in data.splitlines(keepends=True):
        offset += len(raw)
        line = raw.decode("ascii", errors="replace").split("#", 1)[0].split()
        if line:
            entries[line[0].upper()] = line[1:]
            if line[0].upper() == "DATA":
                break
    return entries, offset


def _check_ascii_body(path: Path, chunk: int = 100_000) -> None:
    """Open3D reads an ASCII PCD with missing or unparsable rows as if they were there (zeros or
    whatever memory held), so the rows are counted and parsed here first, ``chunk`` lines at a
    time (memory stays small for large files): a cut-off or corrupt file is refused instead of
    segmented into nonsense."""
    import itertools

    with open(path, "rb") as f:
        header, offset = _pcd_header(f.read(65536))  # a binary file is not read on here
        if [v.lower() for v in header.get("DATA", [])] != ["ascii"]:
            return
        try:
            declared = int(header["POINTS"][0]) if "POINTS" in header else int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
            width = sum(int(c) for c in header["COUNT"]) if "COUNT" in header else len(header.get("FIELDS", []))
        except (KeyError, IndexError, ValueError):
            raise InputError("PCD header without a valid POINTS (or WIDTH/HEIGHT) and FIELDS/COUNT", path) from None
        f.seek(offset)
        rows = 0
        while raw := list(itertools.islice(f, chunk)):
            text = b"".join(raw)
            counts = _values_per_line(text)
            counts = counts[counts > 0]  # blank lines are no rows
            wrong = np.flatnonzero(counts != width)
            if len(wrong):
                raise InputError(f"data row {rows + int(wrong[0]) + 1} holds {int(counts[wrong[0]])} values, the "
                                 f"header's fields {width} (truncated or malformed)", path)
            try:
                np.fromstring(text.decode("ascii", errors="replace"), dtype=np.float64, sep=" ")  # C parser
            except ValueError:
                block = [line for line in raw if line.strip()]
                bad = next(i for i, line in enumerate(block) if not all(_is_number(v) for v in line.split()))
                shown = block[bad].decode("ascii", errors="replace").strip()[:60]
                raise InputError(f"data row {rows + bad + 1} holds a value that is not a number: {shown!r}", path) from None
            rows += len(counts)
    if rows != declared:
        raise InputError(f"the header declares {declared:,} points but the file holds {rows:,} data rows "
                         "(truncated or malformed)", path)


def _values_per_line(text: bytes) -> np.ndarray:
    """Whitespace-separated values on each line of ``text`` (``\\n`` ends a line), counted at once."""
    data = np.frombuffer(text, np.uint8)
    newline = data == ord("\n")
    blank = newline | np.isin(data, np.frombuffer(b" \t\r\v\f", np.uint8))
    starts = ~blank & np.concatenate(([True], blank[:-1]))  # the first byte of each value
    line = np.cumsum(newline) - newline  # each byte's line (a newline ends its own)
    return np.bincount(line[starts], minlength=int(newline.sum()) + 1)


def _is_number(text: bytes) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_pcd(path: Path, fields: FieldMap | None = None) -> Scan:
    _looks_like_pcd(path)
    _check_ascii_body(path)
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
    """Binary PCD through Open3D by default; ``ascii``: text, written here, as Open3D's writer
    keeps 10 significant digits (a UTM coordinate would lose half a millimetre)."""
    if ascii:
        write_ascii_pcd(path, columns)
        return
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


def _pcd_type(values: np.ndarray) -> tuple[str, int, str]:
    """PCD ``(TYPE, SIZE, printf format)`` of a column: floats with the digits that give them back
    exactly (9 for float32, 17 for float64), integers as integers."""
    kind, size = values.dtype.kind, values.dtype.itemsize
    if kind == "f":
        return "F", size, "%.17g" if size > 4 else "%.9g"
    return ("U" if kind in "ub" else "I"), size, "%d"


def write_ascii_pcd(path: Path, columns: dict[str, np.ndarray], chunk: int = 200_000) -> None:
    """ASCII PCD (v0.7) laid out as Open3D writes it: x y z, normals, colours packed into one
    uint32 ``rgb``, then the other fields in their order; every value printed exactly."""
    cols = scalar_columns(columns)
    out: dict[str, np.ndarray] = {k: cols.pop(k) for k in ("x", "y", "z")}
    if all(k in cols for k in NORMAL_NAMES):
        out.update({k: cols.pop(k) for k in NORMAL_NAMES})
    if all(k in cols for k in ("red", "green", "blue")):
        r, g, b = (np.clip(cols.pop(k), 0, 255).astype(np.uint32) for k in ("red", "green", "blue"))
        out["rgb"] = (r << 16) | (g << 8) | b
    out.update({k: v.astype(np.uint8) if v.dtype == np.bool_ else v for k, v in cols.items()})
    types = [_pcd_type(v) for v in out.values()]
    n = len(out["x"])
    header = "\n".join([
        "# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7",
        "FIELDS " + " ".join(out), "SIZE " + " ".join(str(t[1]) for t in types),
        "TYPE " + " ".join(t[0] for t in types), "COUNT " + " ".join("1" for _ in types),
        f"WIDTH {n}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {n}", "DATA ascii"]) + "\n"
    line = " ".join(t[2] for t in types) + "\n"
    values = list(out.values())
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(header)
        for start in range(0, n, chunk):
            rows = zip(*(v[start:start + chunk].tolist() for v in values))
            f.write("".join(line % row for row in rows))
