"""Atomic output: write to a temporary name beside the target, then rename.

A reader of the target path sees either the old file, nothing, or the complete new file — never a
half-written one, even if the process is killed mid-write.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from icm3d_cli.errors import OutputExistsError, UsageError


def check_out_dir(folder: str | os.PathLike[str], option: str = "-o") -> None:
    """Refuse an output folder that cannot be one: an existing file, or a folder (or, if it does
    not exist yet, its nearest existing parent) this process may not write into."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{option} {folder}: exists and is not a folder")
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{option} {folder}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {folder}: no permission to write in {existing}")


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse an existing target unless ``overwrite``."""
    if path.exists() and not overwrite:
        raise OutputExistsError("exists; pass --overwrite to replace it", path)


@contextmanager
def atomic_path(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path (same folder and suffix as ``path``) to write to; on success it is
    renamed to ``path``, on any exception it is removed and ``path`` is left as it was.

    The suffix is kept because some writers (Open3D) choose the format by it.
    """
    path = Path(path)
    check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise OSError(f"writer produced no file for {path}")
        check_writable(path, overwrite)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, overwrite: bool = False) -> None:
    """Write ``data`` to ``path`` atomically (for JSON summaries and other small files)."""
    with atomic_path(path, overwrite) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
