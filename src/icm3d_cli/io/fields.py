"""Turning a file's named per-point columns into a :class:`~icm3d_cli.scan.Scan`, and back.

Every reader produces an ordered ``{name: 1-D array}`` of the file's columns; every writer consumes
one. The mapping rules live here once: which names are coordinates, colours and labels (with the
aliases that other tools write), how colours are normalised to uint8, and how labels become int32.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.scan import Scan, Segmentation

log = logging.getLogger("icm3d")

LABEL_KINDS = ("instance", "semantic")

# Lower-case aliases, in order of preference. CloudCompare writes scalar fields as "scalar_<Name>".
INSTANCE_ALIASES = (
    "instance", "instance_id", "instanceid", "instance_label", "ins", "ins_label",
    "objectid", "object_id", "scalar_instance", "scalar_instance_id", "scalar_objectid",
)
SEMANTIC_ALIASES = (
    "semantic", "semantic_id", "semantic_label", "sem", "sem_label", "label", "class",
    "class_id", "category_id", "scalar_semantic", "scalar_label", "scalar_class",
)
COLOUR_TRIPLES = (
    ("red", "green", "blue"),
    ("r", "g", "b"),
    ("diffuse_red", "diffuse_green", "diffuse_blue"),
    ("rf", "gf", "bf"),  # CloudCompare's text export of float colours
)
OUTPUT_LABELS = ("instance", "semantic", "score")


@dataclass(frozen=True)
class FieldMap:
    """User overrides of which column holds a label: ``--fields instance=NAME,semantic=NAME``.

    A NAME that is a number means a column index (for NPY and header-less text files).
    """

    instance: str | None = None
    semantic: str | None = None

    @classmethod
    def parse(cls, text: str | None) -> "FieldMap":
        if not text:
            return cls()
        values: dict[str, str] = {}
        for part in text.split(","):
            key, sep, name = part.partition("=")
            key, name = key.strip().lower(), name.strip()
            if not sep or not name:
                raise UsageError(f"--fields: expected KIND=NAME, got {part!r}")
            if key not in LABEL_KINDS:
                raise UsageError(f"--fields: unknown kind {key!r} (use instance= or semantic=)")
            values[key] = name
        return cls(**values)

    def get(self, kind: str) -> str | None:
        return getattr(self, kind)


def column_name(index: int) -> str:
    """Name of an unnamed column (NPY, header-less text): ``c<index>``."""
    return f"c{index}"


def looks_like_colours(values: np.ndarray) -> bool:
    """Columns that can be colours: finite, 0-255 (0-1 floats included)."""
    return bool(values.size == 0 or (np.isfinite(values).all() and values.min() >= 0 and values.max() <= 255))


def looks_like_normals(values: np.ndarray) -> bool:
    """Three columns that are unit vectors in every row, and not only 0s and 1s (a cloud of pure
    primary colours in 0-1 has unit rows too)."""
    if values.size == 0 or not np.isfinite(values).all():
        return False
    lengths = np.sqrt(np.einsum("ij,ij->i", values, values))
    fractional = bool(((values != 0) & (values != 1)).any())
    return bool(np.abs(lengths - 1.0).max() <= NORMAL_LENGTH_TOLERANCE) and fractional


NORMAL_LENGTH_TOLERANCE = 1e-3  # text files round normals to a few digits


def unnamed_columns(table: np.ndarray, intensity_first: bool = False, source: object = None) -> dict[str, np.ndarray]:
    """Columns of an ``(N, k >= 3)`` table without names: x, y, z; then nx, ny, nz when the next
    three columns are unit vectors in every row (:func:`looks_like_normals`: normals of a floor,
    all >= 0, could pass for colours), else red, green, blue when they can be colours (0-255 or
    0-1; anything else is not silently clipped into colours: those columns keep plain names, with
    a warning); then ``c<j>`` for column ``j`` (name labels among them with ``--fields``).
    ``intensity_first`` (Leica PTS, ``x y z intensity r g b``): column 3 is ``intensity``."""
    columns = {"x": table[:, 0], "y": table[:, 1], "z": table[:, 2]}
    start = 3
    if intensity_first and table.shape[1] >= 4:
        columns["intensity"] = table[:, 3]
        start = 4
    if table.shape[1] >= start + 3:
        rgb = table[:, start:start + 3]
        if looks_like_normals(rgb):
            log.info("%s: columns %d-%d are unit vectors: read as normals nx, ny, nz", source or "cloud", start, start + 2)
            columns.update(nx=rgb[:, 0], ny=rgb[:, 1], nz=rgb[:, 2])
            start += 3
        elif looks_like_colours(rgb):
            columns.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
            start += 3
        else:
            names = ", ".join(column_name(j) for j in range(start, start + 3))
            log.warning("%s: columns %d-%d hold values outside 0-255, so they are not read as colours "
                        "(kept as %s)", source or "cloud", start, start + 2, names)
    for j in range(start, table.shape[1]):
        columns[column_name(j)] = table[:, j]
    return columns


def _find(columns: Mapping[str, np.ndarray], names: tuple[str, ...]) -> str | None:
    lower = {k.lower(): k for k in columns}
    for name in names:
        if name in lower:
            return lower[name]
    return None


def _resolve_override(columns: Mapping[str, np.ndarray], name: str, kind: str, path: Path | None) -> str:
    if name in columns:
        return name
    if name.isdigit() and column_name(int(name)) in columns:
        return column_name(int(name))
    lower = {k.lower(): k for k in columns}
    if name.lower() in lower:
        return lower[name.lower()]
    others = ", ".join(columns) or "none besides the coordinates and colours"
    hint = ""
    if name.isdigit() and int(name) < 6:  # an unnamed table's first columns are not label fields
        hint = ("; in a table without a header, columns 0-2 are x y z and 3-5 are read as normals when they are "
                "unit vectors, else as colours when their values fit 0-255, so name a later column, or give the "
                "file a header")
    raise InputError(f"--fields {kind}={name}: no such field (other fields: {others}){hint}", path)


def stored_colours(values: np.ndarray) -> np.ndarray:
    """Colours to keep as the file stored them (``Scan.rgb_stored``), in the narrowest type that
    holds them: whole numbers of 16 bits as uint16 (text files parse them as float64), other
    floats as float32, native byte order."""
    if values.dtype.kind == "f" and values.size and np.isfinite(values).all() and values.min() >= 0 \
            and values.max() <= 65535 and np.array_equal(values, np.floor(values)):
        return values.astype(np.uint16)
    if values.dtype.kind == "f":
        return values.astype(np.float32)
    return values.astype(values.dtype.newbyteorder("="), copy=False)


def to_uint8_colours(rgb: np.ndarray, quiet: bool = False) -> np.ndarray:
    """Colours of any common encoding as uint8 0-255: uint8 as is, 16-bit scaled down (unless all
    values already fit 8 bits; whole-number floats too, as text files hold them), floats in 0-1
    scaled up, other floats clipped to 0-255 (warned, unless ``quiet``: said when read)."""
    if rgb.dtype == np.uint8:
        return rgb
    if np.issubdtype(rgb.dtype, np.integer):
        if rgb.size and rgb.max() > 255:
            return (rgb.astype(np.uint32) >> 8).astype(np.uint8)
        return np.clip(rgb, 0, 255).astype(np.uint8)
    values = rgb.astype(np.float64)
    bad = int((~np.isfinite(values) | (values < 0)).sum())
    if bad:
        if not quiet:
            log.warning("%d colour values are non-finite or negative; they are read as 0", bad)
        values = np.where(np.isfinite(values), values, 0.0)
    top = float(values.max()) if values.size else 0.0
    if top <= 1.0:
        values = values * 255.0
    elif top > 255.0 and top <= 65535.0 and np.array_equal(values, np.floor(values)):  # 16-bit, as text (PDAL's CSV)
        return (np.clip(values, 0, 65535).astype(np.uint32) >> 8).astype(np.uint8)
    elif top > 255.0 and not quiet:
        log.warning("colour values reach %g, beyond 0-255 and not 16-bit whole numbers: clipped to 255", top)
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def to_int32_labels(values: np.ndarray, name: str, path: Path | None) -> np.ndarray:
    """Labels as int32; floats (as CloudCompare stores scalar fields) must hold whole numbers."""
    if np.issubdtype(values.dtype, np.integer):
        if values.dtype.kind == "u" and values.size and values.max() > np.iinfo(np.int32).max:
            wrapped = values == np.iinfo(values.dtype).max  # -1 stored unsigned (PCL's uint32 labels)
            if values[~wrapped].max(initial=0) <= np.iinfo(np.int32).max:
                log.warning("%s: label field %r holds %d values of %d, -1 stored unsigned: read as -1", path or "input",
                            name, int(wrapped.sum()), int(np.iinfo(values.dtype).max))
                return np.where(wrapped, -1, values).astype(np.int32)
        if values.size and (values.max() > np.iinfo(np.int32).max or values.min() < np.iinfo(np.int32).min):
            raise InputError(f"label field {name!r} has values outside int32", path)
        return values.astype(np.int32)
    if np.issubdtype(values.dtype, np.floating):
        if not np.all(np.isfinite(values)) or not np.all(values == np.round(values)):
            raise InputError(f"label field {name!r} holds non-integer values", path)
        return values.astype(np.int32)
    raise InputError(f"label field {name!r} has unsupported type {values.dtype}", path)


_MIXED_IDS_WARNED: set[str] = set()


def scan_from_columns(
    columns: Mapping[str, np.ndarray],
    path: Path | None,
    fields: FieldMap | None = None,
    xyz_names: tuple[str, str, str] = ("x", "y", "z"),
    class_names: list[str] | None = None,
) -> Scan:
    """Build a Scan from a file's named columns (validated: equal lengths, non-empty, xyz present)."""
    fields = fields or FieldMap()
    columns = dict(columns)
    lengths = {name: len(v) for name, v in columns.items()}
    if len(set(lengths.values())) > 1:
        detail = ", ".join(f"{k}={n}" for k, n in lengths.items())
        raise InputError(f"per-point fields have unequal lengths ({detail})", path)
    found = [_find(columns, (n,)) for n in xyz_names]
    if any(n is None for n in found):
        raise InputError(f"no coordinates: expected fields {'/'.join(xyz_names)}, got {', '.join(columns)}", path)
    xyz_cols = [columns.pop(n) for n in found]  # type: ignore[arg-type]
    # float32 holds integers exactly only up to 2**24: wider integer coordinates (millimetre
    # grids of georeferenced data) need float64, like float64 ones
    wide = any((c.dtype.kind == "f" and c.dtype.itemsize > 4) or (c.dtype.kind in "iu" and c.dtype.itemsize > 2)
               for c in xyz_cols)  # by kind and size: a big-endian double (">f8") is double too
    dtype = np.float64 if wide else np.float32
    if not all(np.issubdtype(c.dtype, np.number) for c in xyz_cols):
        raise InputError("coordinates are not numeric", path)
    xyz = np.stack([c.astype(dtype, copy=False) for c in xyz_cols], axis=1)
    if len(xyz) == 0:
        raise InputError("the cloud has no points", path)

    sources: dict[str, str] = {}
    rgb = stored = None
    for triple in COLOUR_TRIPLES:
        names = [_find(columns, (n,)) for n in triple]
        if all(names):
            stored = np.stack([columns.pop(n) for n in names], axis=1)  # type: ignore[arg-type]
            rgb = to_uint8_colours(stored)
            stored = None if stored.dtype == np.uint8 or np.array_equal(rgb, stored) else stored_colours(stored)
            sources["rgb"] = ",".join(names)  # type: ignore[arg-type]
            break

    labels: dict[str, np.ndarray] = {}
    for kind, aliases in (("instance", INSTANCE_ALIASES), ("semantic", SEMANTIC_ALIASES)):
        override = fields.get(kind)
        name = _resolve_override(columns, override, kind, path) if override else _find(columns, aliases)
        if name is not None:
            labels[kind] = to_int32_labels(columns.pop(name), name, path)
            sources[kind] = name
    ids = labels.get("instance")
    if ids is not None and ids.size and ids.min() == -1 and (ids == 0).any() and str(path) not in _MIXED_IDS_WARNED:
        _MIXED_IDS_WARNED.add(str(path))  # once a file: training reads its scans again and again
        log.warning("%s: instance field %r holds both -1 and 0, both read as no instance (icm3d: 0 = none, 1..K "
                    "objects); if 0 is an object here (ASIS-style files number objects from 0, -1 = none), add 1 "
                    "to every id first", path or "input", sources["instance"])

    bad = int((~np.isfinite(xyz).all(axis=1)).sum())
    if bad:
        log.warning(
            "%s: %d of %d points have non-finite coordinates (kept as they are; segment leaves them unlabelled)",
            path or "input", bad, len(xyz),
        )
    return Scan(
        xyz=xyz,
        rgb=rgb,
        rgb_stored=stored,
        semantic=labels.get("semantic"),
        instance=labels.get("instance"),
        extra=columns,
        source=path,
        class_names=class_names,
        field_sources=sources,
    )


def label_output_name(scan: Scan, kind: str) -> str:
    """The name a scan's own ``kind`` label ("instance" / "semantic") is written under: its source
    name when reading recognises that name again (``label``, ``objectId``, ...), else ``kind``
    itself -- a field named with ``--fields`` (``seg_id``, an NPY column) is written as
    ``instance`` / ``semantic``, so the written file is read back with its labels."""
    source = scan.field_sources.get(kind, kind)
    aliases = INSTANCE_ALIASES if kind == "instance" else SEMANTIC_ALIASES
    return source if source.lower() in aliases else kind


def output_columns(scan: Scan, segmentation: Segmentation | None = None) -> dict[str, np.ndarray]:
    """The ordered 1-D columns to write: x, y, z (source precision), red/green/blue (as the source
    stored them: ``Scan.rgb_stored`` where it is there, 16-bit say, else uint8), the
    scan's own labels (under :func:`label_output_name`), its extra fields, then — with a segmentation —
    ``instance`` (int32), ``semantic`` (int32), ``score`` (float32).

    When a segmentation is added, input fields whose names collide with the three output labels
    are renamed: labels to ``gt_<name>``, other fields to ``input_<name>``. Multi-column extras
    stay ``(N, k)`` here; formats with scalar fields only split them with :func:`scalar_columns`.
    """
    taken = set(OUTPUT_LABELS) if segmentation is not None else set()
    out: dict[str, np.ndarray] = {}

    def put(name: str, values: np.ndarray, prefix: str) -> None:
        while name.lower() in taken or name in out:
            name = f"{prefix}{name}"
        out[name] = values

    out["x"], out["y"], out["z"] = scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2]
    if scan.rgb is not None:
        stored = scan.rgb_stored
        if stored is not None and not np.array_equal(to_uint8_colours(stored, quiet=True), scan.rgb):
            stored = None  # rgb was replaced (a caller's recolouring): its colours are the ones to write
        colours = scan.rgb if stored is None else stored
        out["red"], out["green"], out["blue"] = (colours[:, i] if stored is not None
                                                 else colours[:, i].astype(np.uint8) for i in range(3))
    for kind in LABEL_KINDS:
        values = getattr(scan, kind)
        if values is not None:
            put(label_output_name(scan, kind), values.astype(np.int32), "gt_")
    for name, values in scan.extra.items():
        put(name, values, "input_")
    if segmentation is not None:
        n = scan.num_points
        if len(segmentation.instance) != n:
            raise ValueError(f"segmentation has {len(segmentation.instance)} points, scan has {n}")
        out["instance"] = segmentation.instance.astype(np.int32)
        out["semantic"] = segmentation.semantic.astype(np.int32)
        out["score"] = segmentation.score.astype(np.float32)
    return out


def storable(values: np.ndarray, name: str, fmt: str) -> np.ndarray:
    """``values`` in a type a PLY or PCD field holds: bools as uint8, half floats as float32;
    other non-numeric types (text, complex, objects) are an input error naming the field."""
    if values.dtype == np.bool_:
        return values.astype(np.uint8)
    if values.dtype.kind == "f" and values.dtype.itemsize < 4:
        return values.astype(np.float32)
    if values.dtype.kind == "f" and values.dtype.itemsize > 8:
        return values.astype(np.float64)
    if values.dtype.kind not in "iuf":
        raise InputError(f"field {name!r} holds {values.dtype} values, which {fmt} cannot store (NPZ can)")
    return values


def scalar_columns(columns: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Split ``(N, k)`` columns into ``<name>_0 .. <name>_{k-1}`` for formats of scalar fields."""
    out: dict[str, np.ndarray] = {}
    for name, values in columns.items():
        if values.ndim == 1:
            out[name] = values
        else:
            for j in range(values.shape[1]):
                out[f"{name}_{j}"] = values[:, j]
    return out
