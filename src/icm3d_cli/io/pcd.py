"""PCD: written here (binary or ascii), ascii and binary read here, binary_compressed (LZF)
read through Open3D's tensor I/O; every attribute kept, an organised cloud's WIDTH x HEIGHT too.

Reading follows PCL's layouts: padding fields ``_`` skipped, a field of COUNT k as k columns, a
packed ``rgb``/``rgba`` (TYPE F or U; PCL's ASCII writer prints a float-typed one as its bits'
integer) as ``red green blue``. Open3D groups some fields (``normal_x/y/z`` -> ``normals``,
``rgb`` -> ``colors``); they are split back into scalar columns so other formats can hold them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scalar_columns, scan_from_columns, storable, to_uint8_colours
from icm3d_cli.io.numbers import number_rows, whole_numbers, write_rows
from icm3d_cli.scan import Scan

log = logging.getLogger("icm3d")

NORMAL_NAMES = ("normal_x", "normal_y", "normal_z")


def _open3d():
    from icm3d_cli.open3d_import import import_open3d

    o3d = import_open3d()

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


@dataclass(frozen=True)
class PcdHeader:
    """What a PCD header declares. ``offset``: where the data starts. ``types``: NumPy dtypes."""

    fields: tuple[str, ...]
    types: tuple[np.dtype, ...]
    counts: tuple[int, ...]
    width: int
    height: int
    points: int
    viewpoint: tuple[float, ...]
    data: str
    offset: int

    def record(self) -> np.dtype:
        """One binary point: every field (padding ``_`` fields too) packed in order, little-endian."""
        return np.dtype({"names": [f"f{j}" for j in range(len(self.fields))],
                         "formats": [(t, (c,)) if c > 1 else t for t, c in zip(self.types, self.counts)]})


def _pcd_header(data: bytes) -> tuple[dict[str, list[str]], int]:
    """The header's entries (keyword -> values) and the offset of the data after the DATA line."""
    entries: dict[str, list[str]] = {}
    offset = 0
    for raw in data.splitlines(keepends=True):
        offset += len(raw)
        line = raw.decode("utf-8", errors="replace").split("#", 1)[0].split()
        if line:
            entries[line[0].upper()] = line[1:]
            if line[0].upper() == "DATA":
                break
    return entries, offset


def read_header(path: Path) -> PcdHeader:
    """The header, checked here first for a useful message (Open3D returned an empty cloud, with
    a C++ warning, for anything it could not parse)."""
    with open(path, "rb") as f:
        entries, offset = _pcd_header(f.read(65536))
    if "FIELDS" not in entries or "DATA" not in entries:
        raise InputError("not a PCD file (no FIELDS/DATA header)", path)
    fields = entries.get("FIELDS", [])
    n = len(fields)
    try:
        sizes = [int(v) for v in entries.get("SIZE", [])]
        counts = [int(v) for v in entries.get("COUNT", ["1"] * n)]
        if "WIDTH" in entries:
            width, height = int(entries["WIDTH"][0]), int(entries.get("HEIGHT", ["1"])[0])
            points = int(entries["POINTS"][0]) if "POINTS" in entries else width * height
        else:  # PCD 0.5/0.6 may have POINTS only: one row, as PCL reads it
            points = int(entries["POINTS"][0])
            width, height = points, 1
    except (KeyError, IndexError, ValueError):
        raise InputError("PCD header without a valid POINTS (or WIDTH/HEIGHT), SIZE or COUNT", path) from None
    try:
        viewpoint = tuple(float(v) for v in entries.get("VIEWPOINT", []))
    except ValueError:
        viewpoint = ()
    if len(viewpoint) != 7:
        viewpoint = IDENTITY_VIEWPOINT  # absent or malformed: nothing that could be applied anyway
    types = [v.upper() for v in entries.get("TYPE", [])]
    if not n or len(sizes) != n or len(types) != n or len(counts) != n or min(counts) < 1:
        raise InputError(f"PCD header: FIELDS, SIZE, TYPE and COUNT disagree ({n} fields, {len(sizes)} sizes, "
                         f"{len(types)} types, {len(counts)} counts)", path)
    try:
        dtypes = tuple(np.dtype(PCD_TYPES[(t, s)]) for t, s in zip(types, sizes))
    except KeyError:
        bad = next(f"{t} {s}" for t, s in zip(types, sizes) if (t, s) not in PCD_TYPES)
        raise InputError(f"PCD header: a field of TYPE/SIZE {bad}, which PCD does not define", path) from None
    if points < 0 or points != width * height:
        raise InputError(f"PCD header: POINTS {points} is not WIDTH x HEIGHT ({width} x {height})", path)
    data = " ".join(entries.get("DATA", [])).lower()
    if data not in ("ascii", "binary", "binary_compressed"):
        raise InputError(f"PCD header: DATA {data!r} (known: ascii, binary, binary_compressed)", path)
    for axis in "xyz":
        if axis not in fields and fields.count(axis.upper()) == 1:
            fields[fields.index(axis.upper())] = axis  # X Y Z, as PLY and text files may spell them too
        if axis not in fields:
            raise InputError(f"PCD has no {axis} field (fields: {' '.join(fields)})", path)
    return PcdHeader(tuple(fields), dtypes, tuple(counts), width, height, points, viewpoint, data, offset)


PCD_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
             ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
PACKED_COLOURS = ("rgb", "rgba")
IDENTITY_VIEWPOINT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _ascii_table(path: Path, header: PcdHeader, chunk: int = 100_000) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """The rows of an ASCII PCD as float64 ``(points, values per point)``, parsed ``chunk`` lines
    at a time with NumPy's C parser, and the fields of 8-byte integers (beyond float64's 2^53)
    parsed exactly, by field index. A missing, short or unparsable row is an input error (Open3D
    read such files as zeros or whatever memory held)."""
    import itertools

    width = sum(header.counts)
    starts = np.cumsum((0,) + header.counts[:-1])
    wide = [j for j, t in enumerate(header.types) if t.kind in "iu" and t.itemsize == 8]
    parts: list[np.ndarray] = []
    exact: dict[int, list[np.ndarray]] = {j: [] for j in wide}
    rows = 0
    with open(path, "rb") as f:
        f.seek(header.offset)
        while raw := list(itertools.islice(f, chunk)):
            block = number_rows(raw, width, rows, path)  # blank lines are no rows
            parts.append(block)
            if wide:
                tokens = np.array(b"".join(raw).split()).reshape(-1, width)
                for j in wide:
                    try:
                        exact[j].append(tokens[:, starts[j]:starts[j] + header.counts[j]].astype(header.types[j]))
                    except (ValueError, OverflowError):
                        raise InputError(f"field {header.fields[j]} ({header.types[j]}) holds a value that is not a "
                                         "whole number of its type", path) from None
            rows += len(block)
    if rows != header.points:
        raise InputError(f"the header declares {header.points:,} points but the file holds {rows:,} data rows "
                         "(truncated or malformed)", path)
    table = np.concatenate(parts) if parts else np.zeros((0, width))
    return table, {j: np.concatenate(v) if v else np.zeros((0, header.counts[j]), header.types[j]) for j, v in exact.items()}


def _field_values(path: Path, header: PcdHeader) -> list[np.ndarray]:
    """Each field's values, ``(points, count)``, in its declared type (ascii or binary data)."""
    if header.data == "ascii":
        table, exact = _ascii_table(path, header)
        out, start = [], 0
        for j, (name, dtype, count) in enumerate(zip(header.fields, header.types, header.counts)):
            values = table[:, start:start + count]
            start += count
            if j in exact:
                out.append(exact[j])
                continue
            if name.lower() in PACKED_COLOURS and dtype.kind == "f":
                values = np.where(np.isfinite(values), values, 0)  # an organised cloud's NaN rows: black
            if name.lower() in PACKED_COLOURS and dtype.kind == "f" and _integral(values):
                dtype = np.dtype("<u4")  # PCL prints a float-typed packed colour as its 32 bits' integer
            elif name.lower() in PACKED_COLOURS and dtype.kind == "f":
                values = values.astype("<f4").view("<u4")  # the float itself, printed as a float
                dtype = np.dtype("<u4")
            elif dtype.kind in "iu":
                out.append(whole_numbers(values, dtype, name, path))
                continue
            out.append(values.astype(dtype))
        return out
    record = header.record()
    need = header.points * record.itemsize
    size = path.stat().st_size - header.offset
    if size < need:
        raise InputError(f"the header declares {header.points:,} points ({need:,} bytes of data) but the file holds "
                         f"{max(size, 0):,} bytes after its header (truncated)", path)
    if size >= need + record.itemsize:  # whole points beyond POINTS (a byte or two of padding is no news)
        log.warning("%s: it holds %d more points' bytes than the %s points its header declares; they are not read",
                    path, (size - need) // record.itemsize, f"{header.points:,}")
    with open(path, "rb") as f:
        f.seek(header.offset)
        records = np.frombuffer(f.read(need), dtype=record, count=header.points)
    return [records[f"f{j}"].reshape(header.points, c) for j, c in enumerate(header.counts)]


def _integral(values: np.ndarray) -> bool:
    finite = values[np.isfinite(values)]
    return bool(finite.size and (finite >= 0).all() and (finite < 2**32).all() and (finite == np.round(finite)).all()
                and finite.max() >= 1)


def pcd_columns(header: PcdHeader, values: list[np.ndarray]) -> dict[str, np.ndarray]:
    """Named 1-D columns: a packed ``rgb``/``rgba`` as ``red green blue`` (uint8), a field of
    COUNT k as ``<name>_0 .. <name>_{k-1}``; PCL's padding fields ``_`` are left out."""
    columns: dict[str, np.ndarray] = {}
    for name, dtype, data in zip(header.fields, header.types, values):
        if name == "_":
            continue
        if name.lower() in PACKED_COLOURS and data.shape[1] == 1:
            bits = data[:, 0].view("<u4") if data.dtype.itemsize == 4 else data[:, 0].astype("<u4")
            for shift, channel in ((16, "red"), (8, "green"), (0, "blue")):
                columns[channel] = ((bits >> shift) & 0xFF).astype(np.uint8)
        elif data.shape[1] == 1:
            columns[name] = np.ascontiguousarray(data[:, 0])
        else:
            for j in range(data.shape[1]):
                columns[f"{name}_{j}"] = np.ascontiguousarray(data[:, j])
    return columns


def _open3d_columns(path: Path, header: PcdHeader) -> dict[str, np.ndarray]:
    """binary_compressed data (LZF), through Open3D: which crashes the process on PCL's padding
    fields and keeps one value of a multi-value field, so those are refused or named first."""
    if "_" in header.fields:
        raise InputError("binary_compressed PCD with padding fields '_', which Open3D (that reads this variant "
                         "for icm3d) cannot read; save it as binary or ascii (PCL: pcl_convert_pcd_ascii_binary)", path)
    for name, count in zip(header.fields, header.counts):
        if count > 1:
            log.warning("%s: field %s holds %d values per point; a binary_compressed PCD keeps only its first here "
                        "(save it as binary to keep them all)", path, name, count)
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
    return columns


def read_pcd(path: Path, fields: FieldMap | None = None) -> Scan:
    """ascii and binary data are read here (PCL's layouts: padding fields, multi-value fields,
    colours packed as float or uint32); binary_compressed through Open3D."""
    header = read_header(path)
    if header.data == "binary_compressed":
        columns = _open3d_columns(path, header)
    else:
        columns = pcd_columns(header, _field_values(path, header))
    if not np.allclose(header.viewpoint, IDENTITY_VIEWPOINT):
        log.warning("%s: its VIEWPOINT %s is not applied: the points are read as stored", path,
                    " ".join(f"{v:g}" for v in header.viewpoint))
    scan = scan_from_columns(columns, path, fields)
    if header.height > 1 and scan.num_points == header.points:
        scan.organised = (header.width, header.height)
    return scan


def write_pcd(path: Path, columns: dict[str, np.ndarray], ascii: bool = False,
              organised: tuple[int, int] | None = None, target: Path | None = None) -> None:
    """PCD v0.7, binary (or ``ascii``), written here in Open3D's layout (:func:`pcd_layout`);
    ``organised`` (width, height) sets WIDTH and HEIGHT, else the cloud is one row. ASCII values
    carry the digits that give them back exactly (Open3D's writer kept 10: half a millimetre off
    on UTM coordinates). ``target``: the name warnings give (``path`` may be a temporary one)."""
    out = pcd_layout(columns)
    n = len(out["x"])
    if out["x"].dtype.itemsize > 4:
        log.warning("%s: its coordinates are written as doubles (the precision they were read in), which PCL's point "
                    "types and Open3D's legacy reader read as zeros; open3d.t.io reads them", (target or path).name)
    width, height = organised if organised and organised[0] * organised[1] == n else (n, 1)
    types = [_pcd_type(v) for v in out.values()]
    header = "\n".join([
        "# .PCD v0.7 - Point Cloud Data file format", "VERSION 0.7",
        "FIELDS " + " ".join(out), "SIZE " + " ".join(str(t[1]) for t in types),
        "TYPE " + " ".join(t[0] for t in types), "COUNT " + " ".join("1" for _ in types),
        f"WIDTH {width}", f"HEIGHT {height}", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {n}",
        "DATA " + ("ascii" if ascii else "binary")]) + "\n"
    values = list(out.values())
    with open(path, "wb") as f:
        f.write(header.encode("utf-8"))
        if not ascii:
            record = np.dtype({"names": [f"f{j}" for j in range(len(values))],
                               "formats": [v.dtype.newbyteorder("<") for v in values]})
            rows = np.empty(n, record)
            for j, v in enumerate(values):
                rows[f"f{j}"] = v
            f.write(rows.tobytes())
            return
        write_rows(f, values)


def pcd_layout(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The PCD fields of a scan's columns, as Open3D lays them out: x y z, the normals, the
    colours packed into one uint32 ``rgb``, then the other fields in their order (bools as uint8)."""
    cols = {_field_name(k): storable(v, k, "PCD") for k, v in scalar_columns(columns).items()}
    out: dict[str, np.ndarray] = {k: cols.pop(k) for k in ("x", "y", "z")}
    if all(k in cols for k in NORMAL_NAMES):
        out.update({k: cols.pop(k) for k in NORMAL_NAMES})
    if all(k in cols for k in ("red", "green", "blue")):
        rgb = np.stack([cols.pop(k) for k in ("red", "green", "blue")], axis=1)
        r, g, b = to_uint8_colours(rgb, quiet=True).astype(np.uint32).T  # PCL packs 8 bits a channel (16-bit scaled down)
        out["rgb"] = (r << 16) | (g << 8) | b
    out.update(cols)
    return out


def _field_name(name: str) -> str:
    """A PCD field name: one word (the header is split on whitespace)."""
    return "_".join(name.split()) or "_"


def _pcd_type(values: np.ndarray) -> tuple[str, int]:
    """PCD ``(TYPE, SIZE)`` of a column."""
    kind, size = values.dtype.kind, values.dtype.itemsize
    return ("F" if kind == "f" else "U" if kind in "ub" else "I"), size
