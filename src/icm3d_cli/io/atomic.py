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


def _folder_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot take output (an existing file; a folder, or if it does not exist yet
    its nearest existing parent, this process may not write into), or None."""
    if folder.exists() and not folder.is_dir():
        return "exists and is not a folder"
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"{existing} is not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"no permission to write in {existing}"
    return None


def check_out_dir(folder: str | os.PathLike[str], option: str = "-o") -> None:
    """Refuse an output folder that cannot be one (see :func:`_folder_problem`)."""
    problem = _folder_problem(Path(folder))
    if problem:
        raise UsageError(f"{option} {folder}: {problem}")


def check_writable(path: str | os.PathLike[str], overwrite: bool) -> None:
    """Refuse a target that is a folder, an existing one unless ``overwrite``, and one whose
    folder cannot be made or written in: before any work, with a one-line reason."""
    path = Path(path)
    if path.is_dir():
        raise UsageError("is a folder; name the file to write", path)
    if path.exists() and not overwrite:
        raise OutputExistsError("exists; pass --overwrite to replace it", path)
    if path.parent.exists() and not path.parent.is_dir():
        raise UsageError(f"cannot write here: {path.parent} is not a folder", path)
    problem = _folder_problem(path.parent)
    if problem:
        raise UsageError(f"cannot write here: {problem}", path)


NAME_MAX = 255  # bytes in one file name on the common file systems (ext4, APFS, NTFS in UTF-16 units)


def temporary_name(path: Path) -> str:
    """``.{stem}.{8 hex}.tmp{suffix}`` beside ``path``; shortened to ``.icm3d.{8 hex}.tmp{suffix}``
    where that would not fit a file name although ``path``'s own name does."""
    token = secrets.token_hex(4)
    name = f".{path.stem}.{token}.tmp{path.suffix}"
    if len(name.encode("utf-8")) > NAME_MAX:
        name = f".icm3d.{token}.tmp{path.suffix}"
    return name


@contextmanager
def atomic_path(path: str | os.PathLike[str], overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path (same folder and suffix as ``path``) to write to; on success it is
    renamed to ``path``, on any exception it is removed and ``path`` is left as it was.

    The suffix is kept because some writers (Open3D) choose the format by it.
    """
    path = Path(path)
    check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(temporary_name(path))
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
