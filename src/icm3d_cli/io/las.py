"""LAS / LAZ through laspy (the optional ``las`` extra: ``pip install 'icm3d[las]'``).

Coordinates are the scaled float64 values (georeferenced data keeps its centimetres). Colours are
16-bit in LAS: the network takes them as uint8, and the 16-bit values are kept
(``Scan.rgb_stored``) for the outputs. ``classification`` is kept as an ordinary field (ASPRS codes are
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
        raise InputError(_why_unreadable(laspy, path, e), path) from e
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
    scan = scan_from_columns(columns, path, fields)
    scan.units = crs_units(las.header)
    return scan


def _why_unreadable(laspy, path: Path, error: Exception) -> str:
    """A truncated file said as such (its header declares more points than it holds), else
    laspy's own words."""
    try:
        with laspy.open(str(path)) as reader:
            header = reader.header
    except Exception:  # noqa: BLE001 (no readable header either)
        return f"unreadable LAS/LAZ ({error})"
    size = path.stat().st_size
    if header.are_points_compressed:
        return f"truncated or damaged LAZ: its header declares {header.point_count:,} points ({error})"
    need = header.offset_to_point_data + header.point_count * header.point_format.size
    if size < need:
        held = max(size - header.offset_to_point_data, 0) // header.point_format.size
        return f"truncated: its header declares {header.point_count:,} points but the file holds {held:,}"
    return f"unreadable LAS/LAZ ({error})"


def _projected_section(wkt: str) -> str | None:
    """The projected CRS of a WKT (1 or 2; inside a compound or bound CRS too), brackets and all;
    None when there is none (a geographic CRS: its coordinates are angles)."""
    import re

    found = re.search(r"\b(PROJCS|PROJCRS|PROJECTEDCRS)\s*[\[(]", wkt)
    if found is None:
        return None
    depth = 0
    for i in range(found.end() - 1, len(wkt)):
        depth += wkt[i] in "[("
        depth -= wkt[i] in "])"
        if depth == 0:
            return wkt[found.start():i + 1]
    return wkt[found.start():]


# GeoTIFF's ProjLinearUnitsGeoKey (3076) codes (EPSG units)
GEOTIFF_UNITS = {9001: ("metre", 1.0), 9002: ("foot", 0.3048), 9003: ("US survey foot", 1200 / 3937),
                 9036: ("kilometre", 1000.0)}
ANGULAR = ("degree", "grad", "radian", "arc")


def crs_units(header) -> tuple[str, float] | None:
    """``(name, metres per unit)`` of the horizontal coordinates as the file's coordinate system
    declares them: the projected CRS's last linear UNIT in WKT, or GeoTIFF's linear units key;
    None where it says nothing (or the coordinates are angles)."""
    import re

    for vlr in list(header.vlrs) + list(getattr(header, "evlrs", None) or []):
        kind = type(vlr).__name__
        if kind == "WktCoordinateSystemVlr":
            projected = _projected_section(str(getattr(vlr, "string", "")))
            if projected is None:
                return None  # geographic (degrees) or no CRS the coordinates could be metres in
            found = re.findall(r'(?<![A-Z])(?:LENGTH)?UNIT\[\s*"([^"]+)"\s*,\s*([0-9.eE+-]+)', projected)
            linear = [(name, float(f)) for name, f in found if not any(a in name.lower() for a in ANGULAR)]
            if linear:
                return linear[-1]  # the projected CRS's own (after its base CRS's ellipsoid and angles)
        if kind == "GeoKeyDirectoryVlr":
            for key in getattr(vlr, "geo_keys", []):
                if key.id == 3076 and key.tiff_tag_location == 0 and key.value_offset in GEOTIFF_UNITS:
                    return GEOTIFF_UNITS[key.value_offset]
    return None
