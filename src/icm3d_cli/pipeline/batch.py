"""Turning command-line inputs (files, folders, globs) into the list of point-cloud files to process."""

from __future__ import annotations

import glob
from collections.abc import Sequence
from pathlib import Path

from icm3d_cli.errors import InputError
from icm3d_cli.io import is_point_cloud
from icm3d_cli.io.class_list import CLASS_LIST_NAME

OUTPUT_MARKER = ".icm3d."


def is_own_output(path: Path) -> bool:
    """``scan.icm3d.ply`` and friends are icm3d's outputs, not inputs to process again."""
    return OUTPUT_MARKER in path.name


def expand_inputs(inputs: Sequence[str | Path], recursive: bool = False, include_outputs: bool = False) -> list[Path]:
    """Files as given (any suffix: the reader judges them), folders expanded to the point-cloud
    files they hold (sorted; subfolders with ``recursive``; hidden files and folders, ``classes.txt`` and,
    unless ``include_outputs``, icm3d outputs skipped), globs expanded. A name that matches
    nothing raises :class:`InputError`."""
    found: list[Path] = []
    for item in inputs:
        text = str(item)
        if any(ch in text for ch in "*?[") and not Path(text).exists():
            matches = sorted(glob.glob(text, recursive=recursive))
            if not matches:
                raise InputError("no file matches this pattern", text)
            paths = [Path(m) for m in matches]
        else:
            paths = [Path(text)]
        for path in paths:
            if path.is_dir():
                pattern = "**/*" if recursive else "*"
                found.extend(
                    p for p in sorted(path.glob(pattern))
                    if p.is_file() and is_point_cloud(p) and (include_outputs or not is_own_output(p))
                    and not any(part.startswith(".") for part in p.relative_to(path).parts)  # hidden files, folders
                    and p.name != CLASS_LIST_NAME
                )
            else:
                found.append(path)
    unique: dict[Path, None] = {}
    for p in found:
        unique.setdefault(p, None)
    return list(unique)
