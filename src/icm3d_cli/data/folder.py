"""A folder of the user's own labelled scans: ``.ply`` files with ``instance`` / ``semantic``
vertex properties, ``.npz`` files with ``instance`` / ``semantic`` arrays, ``.pcd`` files with
such fields, or ``.las`` / ``.laz`` files with such extra-bytes dimensions (as ``icm3d export
--to las`` writes them; the project's file contract: instance 0 = none, semantic = index into
the class list, -1 = ignored), found recursively and read with :func:`icm3d_cli.io.read_scan`.

The class list comes from ``classes.txt`` in the folder (one name per line, in index order;
blank lines and ``#`` comments skipped), else from the ``class_names`` the first file carries
(NPZ files written by ``icm3d export --to npz`` do).

icm3d's own outputs in the folder (``X.icm3d.ply`` beside ``X.ply``, written by ``segment``) are
skipped, with a warning: their labels are predictions, not ground truth.

Rooms (for train/val splits): a file in a subfolder belongs to the room named by that subfolder
(``data/office_3/scan_a.ply`` -> ``office_3``); a file at the top belongs to its own room, except
that ScanNet-style names ``sceneXXXX_YY`` group by ``sceneXXXX``.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from icm3d_cli.data.scannet import room_of as scannet_room_of
from icm3d_cli.errors import InputError
from icm3d_cli.io.class_list import CLASS_LIST_NAME, read_class_list
from icm3d_cli.pipeline.batch import is_own_output
from icm3d_cli.scan import Scan

log = logging.getLogger("icm3d")

SUFFIXES = (".ply", ".npz", ".pcd", ".las", ".laz")


def scan_files(folder: Path) -> list[Path]:
    """The labelled scans under ``folder``, sorted; icm3d's outputs left out (with a warning)."""
    found = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in SUFFIXES)
    outputs = [p for p in found if is_own_output(p)]
    if outputs:
        log.warning("%s: %d icm3d output file(s) skipped, their labels are predictions (e.g. %s); "
                    "segment with -o OUT_DIR to keep them out of a data folder", folder, len(outputs),
                    outputs[0].relative_to(folder))
    return [p for p in found if not is_own_output(p)]


def room_of(folder: Path, path: Path) -> str:
    rel = path.relative_to(folder)
    if len(rel.parts) > 1:
        return rel.parent.as_posix()
    return scannet_room_of(path.stem)


def _read(path: Path) -> Scan:
    from icm3d_cli.io import read_scan  # lazily: io pulls in plyfile and friends

    return read_scan(path)


def class_names(folder: Path, files: list[Path]) -> list[str]:
    if (folder / CLASS_LIST_NAME).is_file():
        return read_class_list(folder / CLASS_LIST_NAME)
    if files:
        names = _read(files[0]).class_names
        if names:
            return list(names)
    raise InputError(f"no {CLASS_LIST_NAME} (one class name per line) and the files carry no class names", folder)


def load_labelled(path: Path, names: list[str]) -> Scan:
    """Read one file and check its labels against the class list."""
    scan = _read(path)
    if scan.instance is None or scan.semantic is None:
        missing = " and ".join(n for n, a in (("instance", scan.instance), ("semantic", scan.semantic)) if a is None)
        fields = ", ".join(scan.extra) or "none"
        raise InputError(f"has no {missing} labels (needed for training and evaluation; its other fields: {fields}; "
                         "rename them with icm3d convert --fields instance=NAME,semantic=NAME)", path)
    if scan.class_names and list(scan.class_names) != list(names):
        raise InputError(f"its class list {scan.class_names} differs from the folder's {names}", path)
    sem = scan.semantic.astype(np.int32)
    bad = (sem < -1) | (sem >= len(names))
    if bad.any():
        raise InputError(f"semantic label {int(sem[bad][0])} is outside 0..{len(names) - 1} (and -1 for ignored)", path)
    if (scan.instance < 0).any():
        raise InputError("negative instance ids (0 = no instance, 1..K)", path)
    scan.semantic, scan.instance = sem, scan.instance.astype(np.int32)
    scan.class_names = list(names)
    return scan
