"""ScanNet v2 scans, in two layouts, labelled with the 20 benchmark classes (SCANNET20_CLASSES:
wall, floor + the 18 instance classes; any other NYU40 class and unannotated points -> -1).

- Preprocessed (VoteNet-style, as in ``shared/data/scannet50k/``): ``<scene>_vert.npy`` float32
  ``(N, 6)`` x y z r g b (0-255), ``<scene>_ins_label.npy`` (0 = unannotated, else ScanNet
  objectId + 1, kept as is) and ``<scene>_sem_label.npy`` (NYU40 ids) side by side.
- Original release: ``<scene>/<scene>_vh_clean_2.ply`` (vertices with colours),
  ``<scene>_vh_clean_2.0.010000.segs.json`` (over-segment id per vertex),
  ``<scene>.aggregation.json`` (objects: id, raw label, segments) and ``<scene>.txt``
  (``axisAlignment``, applied so z is up and walls are axis-aligned), with
  ``scannetv2-labels.combined.tsv`` (raw label -> NYU40 id) in the dataset folder or above it.
  Instance = objectId + 1; vertices in no object: instance 0, semantic -1.

Walls and floors keep their instance ids (ScanNet annotates them as objects; its benchmark does
not score them: ``SCANNET_STUFF``). Instances of non-benchmark classes (lamps, boxes ...) keep
their ids too, with semantic -1.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from icm3d_cli.data.classes import SCANNET20_CLASSES, nyu40_to_scannet20
from icm3d_cli.errors import InputError
from icm3d_cli.scan import Scan

LABEL_TABLE = "scannetv2-labels.combined.tsv"
_SCENE = re.compile(r"^(scene\d{4})_\d{2}$")


def room_of(scene: str) -> str:
    """``scene0000_01`` -> ``scene0000``: scans of one room share the first part of the name."""
    m = _SCENE.match(scene)
    return m.group(1) if m else scene


def _semantic_from_nyu40(nyu: np.ndarray) -> np.ndarray:
    lut = nyu40_to_scannet20()
    nyu = nyu.astype(np.int64)
    return np.where((nyu >= 0) & (nyu < len(lut)), lut[np.clip(nyu, 0, len(lut) - 1)], -1).astype(np.int32)


def _rgb(values: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def preprocessed_scenes(folder: Path) -> list[str]:
    return sorted(p.name[: -len("_vert.npy")] for p in folder.glob("*_vert.npy"))


def load_preprocessed(folder: Path, scene: str) -> Scan:
    """One scan of the ``*_vert.npy`` layout."""
    paths = {k: folder / f"{scene}_{k}.npy" for k in ("vert", "ins_label", "sem_label")}
    for path in paths.values():
        if not path.is_file():
            raise InputError("missing (the preprocessed ScanNet layout needs _vert, _ins_label and _sem_label .npy)", path)
    try:
        vert = np.load(paths["vert"])
        inst = np.load(paths["ins_label"])
        sem = np.load(paths["sem_label"])
    except (OSError, ValueError) as e:
        raise InputError(f"cannot read ({e})", folder / scene) from e
    if vert.ndim != 2 or vert.shape[1] not in (3, 6) or len(inst) != len(vert) or len(sem) != len(vert):
        raise InputError(f"inconsistent arrays: vert {vert.shape}, ins_label {inst.shape}, sem_label {sem.shape}", paths["vert"])
    return Scan(
        xyz=np.ascontiguousarray(vert[:, :3], dtype=np.float32),
        rgb=_rgb(vert[:, 3:6]) if vert.shape[1] == 6 else None,
        semantic=_semantic_from_nyu40(sem),
        instance=inst.astype(np.int32),
        source=paths["vert"],
        class_names=list(SCANNET20_CLASSES),
    )


def find_label_table(folder: Path) -> Path | None:
    for base in (folder, *folder.parents[:2]):
        if (base / LABEL_TABLE).is_file():
            return base / LABEL_TABLE
    return None


def read_label_table(path: Path) -> dict[str, int]:
    """Raw ScanNet category -> NYU40 id."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return {row["raw_category"]: int(row["nyu40id"]) for row in csv.DictReader(f, delimiter="\t") if row.get("nyu40id")}
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"not a ScanNet label table ({e})", path) from e


def original_scenes(folder: Path) -> dict[str, Path]:
    """Scene name -> its folder, for folders ``<scene>/<scene>_vh_clean_2.ply`` in ``folder`` or ``folder/scans``."""
    out = {}
    for base in (folder, folder / "scans"):
        for ply in base.glob("*/*_vh_clean_2.ply"):
            if ply.name == f"{ply.parent.name}_vh_clean_2.ply":
                out[ply.parent.name] = ply.parent
    return dict(sorted(out.items()))


def _axis_alignment(meta: Path) -> np.ndarray | None:
    if not meta.is_file():
        return None
    for line in meta.read_text(errors="replace").splitlines():
        if line.strip().startswith("axisAlignment"):
            values = [float(v) for v in line.split("=", 1)[1].split()]
            if len(values) != 16:
                raise InputError("axisAlignment needs 16 numbers", meta)
            return np.array(values).reshape(4, 4)
    return None


def load_original(scene_dir: Path, labels: dict[str, int], align: bool = True) -> Scan:
    """One scan of the original release layout (see the module docstring)."""
    from plyfile import PlyData

    scene = scene_dir.name
    ply_path = scene_dir / f"{scene}_vh_clean_2.ply"
    segs_path = scene_dir / f"{scene}_vh_clean_2.0.010000.segs.json"
    agg_path = scene_dir / f"{scene}.aggregation.json"
    if not agg_path.is_file():
        agg_path = scene_dir / f"{scene}_vh_clean.aggregation.json"
    for path in (ply_path, segs_path, agg_path):
        if not path.is_file():
            raise InputError("missing (a ScanNet scene needs _vh_clean_2.ply, .segs.json and .aggregation.json)", path)
    try:
        vertex = PlyData.read(str(ply_path))["vertex"]
        xyz = np.stack([vertex[c] for c in ("x", "y", "z")], axis=1).astype(np.float64)
        names = vertex.data.dtype.names
        rgb = _rgb(np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1)) if "red" in names else None
        segs = np.asarray(json.loads(segs_path.read_text(encoding="utf-8"))["segIndices"], dtype=np.int64)
        groups = json.loads(agg_path.read_text(encoding="utf-8"))["segGroups"]
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"cannot read ScanNet scene ({e})", scene_dir) from e
    if len(segs) != len(xyz):
        raise InputError(f"segIndices has {len(segs)} entries for {len(xyz)} vertices", segs_path)
    if align:
        m = _axis_alignment(scene_dir / f"{scene}.txt")
        if m is not None:
            xyz = xyz @ m[:3, :3].T + m[:3, 3]
    seg_ids, seg_of_vertex = np.unique(segs, return_inverse=True)
    seg_instance = np.zeros(len(seg_ids), dtype=np.int32)
    seg_nyu = np.zeros(len(seg_ids), dtype=np.int64)
    for g in groups:
        segments = np.asarray(g["segments"], dtype=np.int64)
        pos = np.searchsorted(seg_ids, segments)
        ok = pos < len(seg_ids)
        ok[ok] = seg_ids[pos[ok]] == segments[ok]  # segments no vertex has are skipped
        where = pos[ok]
        seg_instance[where] = int(g["objectId"]) + 1
        seg_nyu[where] = labels.get(g["label"], 0)
    instance = seg_instance[seg_of_vertex]
    return Scan(
        xyz=xyz.astype(np.float32),
        rgb=rgb,
        semantic=np.where(instance > 0, _semantic_from_nyu40(seg_nyu[seg_of_vertex]), -1).astype(np.int32),
        instance=instance,
        source=ply_path,
        class_names=list(SCANNET20_CLASSES),
    )
