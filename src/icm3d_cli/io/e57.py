"""E57 (ASTM E2807, the laser scanners' exchange format) through pye57's libE57Format binding (the
optional ``e57`` extra: ``pip install 'icm3d[e57]'``). Read only.

What a scanner's E57 holds and what becomes of it:

- One or more scans (``data3D``: one per station), each with its own points and *pose* (a rotation
  quaternion and a translation into the file's common frame). Every scan is read in file order,
  scan after scan, its points moved by its pose, so a registered multi-station project is one
  cloud; with several scans a ``scan_index`` field (0, 1, ...) says where each point came from.
- Coordinates are float64 metres (the standard's unit, so :attr:`Scan.units` says metres),
  cartesian or spherical (range, azimuth, elevation: ``x = r cos(el) cos(az)``,
  ``y = r cos(el) sin(az)``, ``z = r sin(el)``).
- Points the scanner marked invalid (``cartesianInvalidState`` / ``sphericalInvalidState`` not 0:
  no return, or no direction) have no position: they are left out and counted in a warning, as
  other E57 readers do.
- Colours are scaled from the scan's ``colorLimits`` to 0-255; every other point field
  (``intensity``, ``rowIndex``, ``columnIndex``, ``timeStamp``, ``returnIndex``, the ``is*Invalid``
  flags, extensions) is kept under its E57 name, integers in the smallest type their declared
  limits fit, an extension's ``prefix:name`` as ``prefix_name`` (the normals extension's
  ``nor:normalX/Y/Z`` as ``nx ny nz``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError
from icm3d_cli.io.fields import FieldMap, scan_from_columns
from icm3d_cli.scan import Scan

log = logging.getLogger("icm3d")

SIGNATURE = b"ASTM-E57"
CARTESIAN = ("cartesianX", "cartesianY", "cartesianZ")
SPHERICAL = ("sphericalRange", "sphericalAzimuth", "sphericalElevation")
INVALID = ("cartesianInvalidState", "sphericalInvalidState")
COLOURS = ("colorRed", "colorGreen", "colorBlue")
COLOUR_NAMES = dict(zip(COLOURS, ("red", "green", "blue")))  # as scan_from_columns takes them
NORMALS = ("nor:normalX", "nor:normalY", "nor:normalZ")  # the E57 normals extension's fields
RENAMED = dict(zip(NORMALS, ("nx", "ny", "nz")))
CHUNK = 1 << 20  # points per read: the float64 buffers of a chunk, not of a whole station
INTEGER_TYPES = (np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.int64)


def _pye57():
    try:
        import pye57
    except ImportError as e:
        raise InputError("reading E57 needs pye57: install the extra with  pip install 'icm3d[e57]'") from e
    return pye57


def read_e57(path: Path, fields: FieldMap | None = None) -> Scan:
    pye57 = _pye57()
    with open(path, "rb") as f:
        if f.read(len(SIGNATURE)) != SIGNATURE:
            raise InputError("not an E57 file (it does not start with the ASTM-E57 signature)", path)
    libe57 = pye57.libe57
    try:
        image = libe57.ImageFile(str(path), "r")
    except libe57.E57Exception as e:
        raise InputError(f"unreadable E57 ({_reason(e)})", path) from e
    try:
        data3d = image.root()["data3D"] if image.root().isDefined("data3D") else []
        read = [_read_station(libe57, image, data3d[i], i, path) for i in range(len(data3d))]
    except libe57.E57Exception as e:
        raise InputError(f"unreadable E57 ({_reason(e)})", path) from e
    finally:
        image.close()
    skipped = sum(n for _, n, _ in read)
    if skipped:
        total = sum(n for _, _, n in read)
        log.warning("%s: %d of %d points have no valid position (the scanner's invalid state: no return "
                    "or no direction); left out", path, skipped, total)
    if not read:
        raise InputError("the E57 file holds no scans (no data3D entries)", path)
    if not sum(len(columns["x"]) for columns, _, _ in read):
        raise InputError("the E57 file holds no valid points", path)
    columns = _concatenate([columns for columns, _, _ in read], path)
    scan = scan_from_columns(columns, path, fields)
    scan.units = ("metre", 1.0)
    return scan


def _reason(error: Exception) -> str:
    """libE57Format's message without its debug dump (first line); a length mismatch said as
    what it usually is."""
    first = str(error).strip().splitlines()[0]
    if "ErrorBadFileLength" in first:
        return "truncated or damaged: its length is not the one its header gives"
    return first


def _read_station(libe57, image, station, index: int, path: Path) -> tuple[dict[str, np.ndarray], int, int]:
    """``(columns, points left out, points in the scan)``: the valid points of one scan, in the
    file's common frame, as named columns."""
    points = station["points"]
    prototype = libe57.StructureNode(points.prototype())
    nodes = {}
    for i in range(prototype.childCount()):
        child = prototype.get(i)
        name = child.elementName()
        typed = _terminal(libe57, child)
        if typed is None:
            log.info("%s: scan %d: field %s is not a number; not read", path, index, name)
            continue
        nodes[name] = typed
    if all(n in nodes for n in CARTESIAN):
        coords = CARTESIAN
    elif all(n in nodes for n in SPHERICAL):
        coords = SPHERICAL
    else:
        raise InputError(f"scan {index} has neither cartesian nor spherical coordinates "
                         f"(fields: {', '.join(nodes)})", path)
    state = INVALID[0] if coords == CARTESIAN else INVALID[1]
    invalid = state if state in nodes else None
    wanted = [n for n in nodes if n not in CARTESIAN + SPHERICAL + INVALID or n in coords or n == invalid]
    count = points.childCount()
    buffers = libe57.VectorSourceDestBuffer()
    chunk: dict[str, np.ndarray] = {}
    for name in wanted:
        chunk[name] = np.empty(min(count, CHUNK), _buffer_dtype(libe57, nodes[name]))
        buffers.append(libe57.SourceDestBuffer(image, name, chunk[name], len(chunk[name]), True, True))
    move = _pose(station["pose"]) if station.isDefined("pose") else None
    limits = _colour_limits(station)
    # the outputs, filled chunk by chunk with the valid points (no list of chunks to join)
    xyz = np.empty((count, 3), np.float64)
    kept = [n for n in wanted if n not in coords and n != invalid]
    convert = {n: _colour_converter(libe57, nodes[n], limits.get(n)) if n in COLOURS else _narrower(libe57, nodes[n])
               for n in kept}
    out_fields = {n: np.empty(count, convert[n](chunk[n][:0]).dtype) for n in kept}
    done = skipped = 0
    reader = points.reader(buffers)
    try:
        while got := reader.read():
            keep = np.flatnonzero(chunk[invalid][:got] == 0) if invalid is not None else slice(0, got)
            part = _cartesian({n: chunk[n][keep] for n in coords}, coords)
            if move is not None:
                part = part @ move[0].T + move[1]
            k = len(part)
            xyz[done:done + k] = part
            for n in kept:
                out_fields[n][done:done + k] = convert[n](chunk[n][keep])
            done += k
            skipped += got - k
    finally:
        reader.close()
    if move is not None and all(n in out_fields for n in NORMALS):  # directions turn, without the translation
        turned = np.stack([out_fields[n][:done] for n in NORMALS], axis=1) @ move[0].T
        for i, n in enumerate(NORMALS):
            out_fields[n][:done] = turned[:, i]
    out: dict[str, np.ndarray] = {"x": xyz[:done, 0], "y": xyz[:done, 1], "z": xyz[:done, 2]}
    colours = all(n in out_fields for n in COLOURS)
    for n in kept:
        if n in COLOURS and colours:
            out[COLOUR_NAMES[n]] = out_fields[n][:done]
        else:
            out[RENAMED.get(n, n.replace(":", "_"))] = out_fields[n][:done]
    return out, skipped, count


def _terminal(libe57, node):
    """``node`` cast to its numeric node type, or None for strings, blobs and structures."""
    kinds = {
        libe57.NodeType.E57_FLOAT: libe57.FloatNode,
        libe57.NodeType.E57_INTEGER: libe57.IntegerNode,
        libe57.NodeType.E57_SCALED_INTEGER: libe57.ScaledIntegerNode,
    }
    kind = kinds.get(node.type())
    return None if kind is None else kind(node)


def _buffer_dtype(libe57, node) -> type:
    """What libE57Format reads a field into: float32 for single floats, float64 for doubles and
    scaled integers (their scaled values), int64 for integers (narrowed afterwards)."""
    if isinstance(node, libe57.FloatNode):
        return np.float32 if node.precision() == libe57.FloatPrecision.E57_SINGLE else np.float64
    if isinstance(node, libe57.ScaledIntegerNode):
        return np.float64
    return np.longlong  # libE57Format's buffers take C long long on every platform


def _narrower(libe57, node):
    """The conversion of a field's values as read to what is kept: integers in the smallest
    type their declared minimum and maximum fit, floats as they are."""
    if isinstance(node, libe57.IntegerNode):
        lo, hi = node.minimum(), node.maximum()
        dtype = next((d for d in INTEGER_TYPES if np.iinfo(d).min <= lo and hi <= np.iinfo(d).max), np.int64)
        return lambda values: values.astype(dtype)
    return lambda values: values


def _cartesian(values: dict[str, np.ndarray], coords: tuple[str, str, str]) -> np.ndarray:
    a, b, c = (values[n].astype(np.float64) for n in coords)
    if coords == CARTESIAN:
        return np.stack([a, b, c], axis=1)
    across = a * np.cos(c)  # range, azimuth, elevation
    return np.stack([across * np.cos(b), across * np.sin(b), a * np.sin(c)], axis=1)


def rotation_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """The rotation of the quaternion ``w + xi + yj + zk`` (normalised first)."""
    q = np.array([w, x, y, z], dtype=np.float64)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError(f"a pose rotation quaternion of length {norm}")
    w, x, y, z = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _pose(pose) -> tuple[np.ndarray, np.ndarray]:
    """``(rotation (3, 3), translation (3,))`` of a scan's pose: ``p -> R p + t``."""
    rotation, translation = np.eye(3), np.zeros(3)
    if pose.isDefined("rotation"):
        r = pose["rotation"]
        rotation = rotation_matrix(*(r[k].value() for k in ("w", "x", "y", "z")))
    if pose.isDefined("translation"):
        t = pose["translation"]
        translation = np.array([t[k].value() for k in ("x", "y", "z")], dtype=np.float64)
    return rotation, translation


def _colour_limits(station) -> dict[str, tuple[float, float]]:
    """``colorRed -> (minimum, maximum)`` as the scan's ``colorLimits`` declare them."""
    if not station.isDefined("colorLimits"):
        return {}
    limits = station["colorLimits"]
    out = {}
    for name in COLOURS:
        lo, hi = f"{name}Minimum", f"{name}Maximum"
        if limits.isDefined(lo) and limits.isDefined(hi):
            out[name] = (float(limits[lo].value()), float(limits[hi].value()))
    return out


def _colour_converter(libe57, node, limits: tuple[float, float] | None):
    """A colour channel's conversion to uint8, scaled from the scan's colour limits; without
    them, an integer field from its declared range where that is wider than 0-255 (16-bit
    colours), a float field kept as it is (the colour rules of :mod:`.fields` then read 0-1 or
    0-255 from its values)."""
    if limits is None and not isinstance(node, libe57.IntegerNode):
        return lambda values: values
    if limits is None:
        limits = (float(node.minimum()), float(node.maximum())) if node.maximum() > 255 else (0.0, 255.0)
    lo, hi = limits
    if lo == 0 and hi == 255 or hi <= lo:
        return lambda values: np.clip(np.rint(values), 0, 255).astype(np.uint8)
    return lambda values: np.clip(np.rint((values.astype(np.float64) - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)


def _concatenate(scans: list[dict[str, np.ndarray]], path: Path) -> dict[str, np.ndarray]:
    """One column set: every scan's points in turn, ``scan_index`` when there are several; a
    field some scans lack is 0 in those (warned)."""
    if len(scans) == 1:
        return scans[0]
    names: list[str] = []
    for s in scans:
        names += [n for n in s if n not in names]
    out: dict[str, np.ndarray] = {}
    for name in names:
        present = [s[name] for s in scans if name in s]
        dtype = np.result_type(*present)
        missing = [i for i, s in enumerate(scans) if name not in s]
        if missing:
            log.warning("%s: field %s is missing from scan%s %s; 0 there", path, name,
                        "s" if len(missing) > 1 else "", ", ".join(map(str, missing)))
        out[name] = np.concatenate([s[name].astype(dtype, copy=False) if name in s
                                    else np.zeros(len(s["x"]), dtype) for s in scans])
    sizes = [len(s["x"]) for s in scans]
    out["scan_index"] = np.repeat(np.arange(len(scans), dtype=np.min_scalar_type(len(scans) - 1)), sizes)
    return out
