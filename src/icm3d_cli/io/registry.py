"""Suffix -> reader / writer, and the two functions the rest of icm3d calls: :func:`read_scan`
and :func:`write_scan`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.io.atomic import atomic_path, check_writable
from icm3d_cli.io.fields import FieldMap, output_columns
from icm3d_cli.scan import Scan, Segmentation

# format name -> suffixes; the first suffix is the one written.
FORMATS: dict[str, tuple[str, ...]] = {
    "ply": (".ply",),
    "pcd": (".pcd",),
    "npy": (".npy",),
    "npz": (".npz",),
    "txt": (".txt", ".xyz", ".pts", ".csv"),
    "las": (".las", ".laz"),
    "e57": (".e57",),
}
WRITABLE = ("ply", "npz", "pcd")


def _reader(fmt: str) -> Callable[[Path, FieldMap | None], Scan]:
    if fmt == "ply":
        from icm3d_cli.io.ply import read_ply as reader
    elif fmt == "pcd":
        from icm3d_cli.io.pcd import read_pcd as reader
    elif fmt == "npy":
        from icm3d_cli.io.arrays import read_npy as reader
    elif fmt == "npz":
        from icm3d_cli.io.arrays import read_npz as reader
    elif fmt == "txt":
        from icm3d_cli.io.text import read_text as reader
    elif fmt == "las":
        from icm3d_cli.io.las import read_las as reader
    elif fmt == "e57":
        from icm3d_cli.io.e57 import read_e57 as reader
    else:
        raise UsageError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    return reader


def known_format(fmt: str) -> str:
    """``fmt`` (``--format``) as a format name, lower case; a usage error if it names none."""
    if fmt.lower() not in FORMATS:
        raise UsageError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    return fmt.lower()


def format_of(path: Path, fmt: str | None = None) -> str:
    """The format name for ``path``: ``fmt`` if given, else by suffix (case-insensitive)."""
    if fmt:
        return known_format(fmt)
    suffix = path.suffix.lower()
    for name, suffixes in FORMATS.items():
        if suffix in suffixes:
            return name
    known = ", ".join(s for sfx in FORMATS.values() for s in sfx)
    raise InputError(f"unknown file type {suffix or '(none)'!r} (known: {known}; or pass --format)", path)


def writable_format(path: Path, fmt: str | None = None) -> str:
    """The format ``write_scan`` would write ``path`` in; a usage error (the command line names
    the target) if it cannot write that format or the suffix names none."""
    try:
        fmt = format_of(Path(path), fmt)
    except InputError:
        raise UsageError(f"{path}: cannot tell the format to write from its suffix "
                         f"(writable: {', '.join('.' + w for w in WRITABLE)})") from None
    if fmt not in WRITABLE:
        labelled = " (labelled clouds go to LAS/LAZ with icm3d export --to las)" if fmt in ("las", "laz") else ""
        raise UsageError(f"cannot write {fmt.upper()} (writable: {', '.join(WRITABLE)}){labelled}")
    return fmt


def is_point_cloud(path: Path) -> bool:
    """Whether ``path`` has a suffix icm3d reads (for expanding folders)."""
    return any(path.suffix.lower() in s for s in FORMATS.values())


def read_scan(path: str | Path, fmt: str | None = None, fields: FieldMap | str | None = None) -> Scan:
    """Read one point cloud. Raises :class:`InputError` (exit 3) for anything unreadable."""
    path = Path(path)
    if not path.exists():  # before the suffix: a missing file is missing, whatever its name
        raise InputError("no such file", path)
    if path.is_dir():
        raise InputError("is a folder, not a point-cloud file", path)
    fmt = format_of(path, fmt)
    if isinstance(fields, str) or fields is None:
        fields = FieldMap.parse(fields)
    if path.stat().st_size == 0:
        raise InputError("the file is empty", path)
    try:
        return _reader(fmt)(path, fields)
    except (InputError, UsageError):
        raise
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror or e})", path) from e
    except (ValueError, TypeError, IndexError, KeyError) as e:
        raise InputError(f"malformed {fmt.upper()} file ({e})", path) from e


def write_scan(
    path: str | Path,
    scan: Scan,
    segmentation: Segmentation | None = None,
    overwrite: bool = False,
    ascii: bool = False,
    fmt: str | None = None,
) -> Path:
    """Write ``scan`` (with the labels of ``segmentation`` added, if given) atomically.

    PLY (binary little-endian, or ``ascii``), NPZ or PCD, by suffix or ``fmt``. An existing file
    is replaced only with ``overwrite``.
    """
    path = Path(path)
    fmt = writable_format(path, fmt)
    check_writable(path, overwrite)
    columns = output_columns(scan, segmentation)
    try:
        _write(path, fmt, scan, columns, overwrite, ascii)
    except InputError as e:  # a field the format cannot store: name the file being written
        raise e if e.path else InputError(f"cannot write it: {e}", path) from None
    return path


def _write(path: Path, fmt: str, scan: Scan, columns: dict, overwrite: bool, ascii: bool) -> None:
    with atomic_path(path, overwrite) as tmp:
        if fmt == "ply":
            from icm3d_cli.io.ply import write_ply

            write_ply(tmp, columns, ascii=ascii, organised=scan.organised, target=path)
        elif fmt == "npz":
            from icm3d_cli.io.arrays import write_npz

            write_npz(tmp, columns, scan.class_names, organised=scan.organised)
        else:
            from icm3d_cli.io.pcd import write_pcd

            write_pcd(tmp, columns, ascii=ascii, organised=scan.organised, target=path)
