"""S3DIS (Stanford 3D Indoor Spaces): ``Area_N/<room>/Annotations/<class>_<k>.txt``, one file per
object, lines ``x y z r g b``. Classes: the 13 of S3DIS_CLASSES; ``stairs`` counts as clutter.
Every annotation file is one instance (walls, floor, ceiling included, as S3DIS scores them),
numbered 1..K in file-name order. A room is one scan; rooms are named ``Area_N/<room>``.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from icm3d_cli.data.classes import S3DIS_ALIASES, S3DIS_CLASSES
from icm3d_cli.errors import InputError
from icm3d_cli.scan import Scan

_NOT_NUMERIC = re.compile(rb"[^0-9eE+\-.\s]")


def rooms(folder: Path) -> dict[str, Path]:
    """``Area_N/room`` -> room folder, for ``folder`` holding Area_* folders (or being one)."""
    areas = sorted(folder.glob("Area_*")) if not folder.name.startswith("Area_") else [folder]
    out = {}
    for area in areas:
        for room in sorted(p for p in area.iterdir() if (p / "Annotations").is_dir()):
            out[f"{area.name}/{room.name}"] = room
    return out


def class_of(path: Path) -> int:
    name = path.stem.rsplit("_", 1)[0]
    name = S3DIS_ALIASES.get(name, name)
    if name not in S3DIS_CLASSES:
        raise InputError(f"unknown S3DIS class {name!r} (known: {', '.join(S3DIS_CLASSES)}, stairs)", path)
    return S3DIS_CLASSES.index(name)


def read_points(path: Path) -> np.ndarray:
    """``(M, 6)`` float64 x y z r g b; tolerates the stray bytes some S3DIS files contain."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror or e})", path) from e
    data = _NOT_NUMERIC.sub(b" ", data)
    values = np.array(data.split(), dtype=np.float64) if data.strip() else np.zeros(0)
    if values.size % 6:
        raise InputError(f"expected 6 numbers per line (x y z r g b), got {values.size} numbers", path)
    return values.reshape(-1, 6)


def load_room(room_dir: Path) -> Scan:
    files = sorted((room_dir / "Annotations").glob("*.txt"))
    if not files:
        raise InputError("no annotation files (<class>_<k>.txt) in Annotations/", room_dir)
    parts, sem, inst = [], [], []
    for k, path in enumerate(files, start=1):
        pts = read_points(path)
        parts.append(pts)
        sem.append(np.full(len(pts), class_of(path), np.int32))
        inst.append(np.full(len(pts), k, np.int32))
    pts = np.concatenate(parts)
    return Scan(
        xyz=pts[:, :3].astype(np.float32),
        rgb=np.clip(np.rint(pts[:, 3:6]), 0, 255).astype(np.uint8),
        semantic=np.concatenate(sem),
        instance=np.concatenate(inst),
        source=room_dir,
        class_names=list(S3DIS_CLASSES),
    )
