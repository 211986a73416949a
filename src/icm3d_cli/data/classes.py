"""Class lists of every data source and the mappings between them.

- ``SCANNET20_CLASSES``: ScanNet v2's 20 benchmark classes (wall, floor + the 18 instance classes),
  indexed 0..19; ``SCANNET20_NYU40_IDS`` gives the NYU40 id of each. Any other NYU40 id maps to -1.
  ``SCANNET_STUFF`` (wall, floor) are labelled as instances in ScanNet but not scored.
- ``S3DIS_CLASSES``: the 13 S3DIS classes; the ``stairs`` annotation maps to clutter.
- ``INDOOR_CLASSES``: what the synthetic room generator labels. Names shared with ScanNet keep
  ScanNet's spelling; ``INDOOR_TO_SCANNET20`` and ``INDOOR_TO_S3DIS`` map every indoor class to a
  class of those lists (None = ignored there, i.e. semantic -1):

  ==============  ==============  ===========
  indoor          ScanNet-20      S3DIS-13
  ==============  ==============  ===========
  wall            wall            wall
  floor           floor           floor
  ceiling         (ignored)       ceiling
  door            door            door
  window          window          window
  table           table           table
  desk            desk            table
  chair           chair           chair
  sofa            sofa            sofa
  bed             bed             clutter
  cabinet         cabinet         bookcase
  bookshelf       bookshelf       bookcase
  picture         picture         board
  box             (ignored)       clutter
  bin             otherfurniture  clutter
  lamp            (ignored)       clutter
  object          (ignored)       clutter
  counter         counter         clutter
  curtain         curtain         clutter
  refrigerator    refrigerator    clutter
  toilet          toilet          clutter
  sink            sink            clutter
  bathtub         bathtub         clutter
  ==============  ==============  ===========

  Every ScanNet instance class but "shower curtain" has a synthetic counterpart.

  (ScanNet's label table maps boxes to NYU40 "box", lamps to "lamp" and small items to
  "otherprop", none of which is a benchmark class; trash cans map to "otherfurniture".)
- ``TABLETOP_CLASSES``: the synthetic tabletop generator's classes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from icm3d_cli.scan import Scan

SCANNET20_CLASSES: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "desk", "curtain", "refrigerator", "shower curtain", "toilet", "sink",
    "bathtub", "otherfurniture",
)
SCANNET20_NYU40_IDS: tuple[int, ...] = (
    1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39,
)
SCANNET_STUFF: frozenset[str] = frozenset({"wall", "floor"})
SCANNET_INSTANCE_CLASSES: tuple[str, ...] = SCANNET20_CLASSES[2:]

S3DIS_CLASSES: tuple[str, ...] = (
    "ceiling", "floor", "wall", "beam", "column", "window", "door", "table", "chair", "sofa",
    "bookcase", "board", "clutter",
)
S3DIS_ALIASES: Mapping[str, str] = {"stairs": "clutter"}

INDOOR_CLASSES: tuple[str, ...] = (
    "wall", "floor", "ceiling", "door", "window", "table", "desk", "chair", "sofa", "bed",
    "cabinet", "bookshelf", "picture", "box", "bin", "lamp", "object", "counter", "curtain",
    "refrigerator", "toilet", "sink", "bathtub",
)
INDOOR_STUFF: frozenset[str] = frozenset({"wall", "floor", "ceiling"})
INDOOR_TO_SCANNET20: Mapping[str, str | None] = {
    "wall": "wall", "floor": "floor", "ceiling": None, "door": "door", "window": "window",
    "table": "table", "desk": "desk", "chair": "chair", "sofa": "sofa", "bed": "bed",
    "cabinet": "cabinet", "bookshelf": "bookshelf", "picture": "picture", "box": None,
    "bin": "otherfurniture", "lamp": None, "object": None, "counter": "counter", "curtain": "curtain",
    "refrigerator": "refrigerator", "toilet": "toilet", "sink": "sink", "bathtub": "bathtub",
}
INDOOR_TO_S3DIS: Mapping[str, str | None] = {
    "wall": "wall", "floor": "floor", "ceiling": "ceiling", "door": "door", "window": "window",
    "table": "table", "desk": "table", "chair": "chair", "sofa": "sofa", "bed": "clutter",
    "cabinet": "bookcase", "bookshelf": "bookcase", "picture": "board", "box": "clutter",
    "bin": "clutter", "lamp": "clutter", "object": "clutter", "counter": "clutter", "curtain": "clutter",
    "refrigerator": "clutter", "toilet": "clutter", "sink": "clutter", "bathtub": "clutter",
}

TABLETOP_CLASSES: tuple[str, ...] = ("floor", "table", "box", "cylinder", "bowl", "bottle")
TABLETOP_STUFF: frozenset[str] = frozenset({"floor", "table"})


def class_mapping(source: Sequence[str], target: Sequence[str]) -> dict[str, str | None]:
    """Which class of ``target`` each class of ``source`` becomes (None: ignored, semantic -1).

    The synthetic indoor classes go onto ScanNet-20 and S3DIS-13 by the tables above; any other
    pair by name, a class that ``target`` lacks being ignored.
    """
    known = {(INDOOR_CLASSES, SCANNET20_CLASSES): INDOOR_TO_SCANNET20, (INDOOR_CLASSES, S3DIS_CLASSES): INDOOR_TO_S3DIS}
    table = known.get((tuple(source), tuple(target)))
    if table is not None:
        return dict(table)
    names = set(target)
    return {name: (name if name in names else None) for name in source}


def nyu40_to_scannet20() -> np.ndarray:
    """Lookup table ``(41,) int32``: NYU40 id (0 = unannotated) -> index in SCANNET20_CLASSES or -1."""
    table = np.full(41, -1, dtype=np.int32)
    table[list(SCANNET20_NYU40_IDS)] = np.arange(len(SCANNET20_NYU40_IDS), dtype=np.int32)
    return table


def remap_classes(
    scan: Scan, mapping: Mapping[str, str | None], target: Sequence[str], drop_instances: bool = False
) -> Scan:
    """The scan with its semantic labels moved onto the class list ``target``.

    ``mapping`` names the target class of each of the scan's classes (None: ignored, -1). With
    ``drop_instances`` the points whose class becomes ignored also lose their instance (0).
    """
    if scan.class_names is None or scan.semantic is None:
        raise ValueError("remap_classes needs a scan with semantic labels and class names")
    index = {name: i for i, name in enumerate(target)}
    lut = np.full(len(scan.class_names) + 1, -1, dtype=np.int32)  # last entry: -1 stays -1
    for i, name in enumerate(scan.class_names):
        dest = mapping[name]
        lut[i] = -1 if dest is None else index[dest]
    semantic = lut[scan.semantic]
    instance = scan.instance
    if drop_instances and instance is not None:
        instance = np.where(semantic < 0, 0, instance).astype(np.int32)
    return replace(scan, semantic=semantic, instance=instance, class_names=list(target))
