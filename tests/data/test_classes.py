"""Class lists and the mappings between them."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.data.classes import (
    INDOOR_CLASSES, INDOOR_TO_S3DIS, INDOOR_TO_SCANNET20, S3DIS_CLASSES, SCANNET20_CLASSES,
    SCANNET20_NYU40_IDS, SCANNET_INSTANCE_CLASSES, TABLETOP_CLASSES, class_mapping, nyu40_to_scannet20, remap_classes,
)
from icm3d_cli.scan import Scan


def test_scannet_lists():
    assert len(SCANNET20_CLASSES) == len(SCANNET20_NYU40_IDS) == 20 and len(SCANNET_INSTANCE_CLASSES) == 18
    lut = nyu40_to_scannet20()
    assert lut[0] == -1 and lut[1] == 0 and lut[39] == SCANNET20_CLASSES.index("otherfurniture")
    assert lut[22] == -1  # ceiling is not a ScanNet benchmark class
    assert (lut >= 0).sum() == 20


@pytest.mark.parametrize(("mapping", "target"), [(INDOOR_TO_SCANNET20, SCANNET20_CLASSES), (INDOOR_TO_S3DIS, S3DIS_CLASSES)])
def test_indoor_mappings_cover_every_class(mapping, target):
    assert set(mapping) == set(INDOOR_CLASSES)
    assert {v for v in mapping.values() if v is not None} <= set(target)


def test_remap_classes():
    names = list(INDOOR_CLASSES)
    sem = np.array([names.index(n) for n in ("wall", "desk", "lamp", "ceiling")] + [-1], dtype=np.int32)
    scan = Scan(xyz=np.zeros((5, 3), np.float32), semantic=sem, instance=np.array([1, 2, 3, 4, 0], np.int32), class_names=names)
    to_scannet = remap_classes(scan, INDOOR_TO_SCANNET20, SCANNET20_CLASSES, drop_instances=True)
    np.testing.assert_array_equal(to_scannet.semantic, [0, SCANNET20_CLASSES.index("desk"), -1, -1, -1])
    np.testing.assert_array_equal(to_scannet.instance, [1, 2, 0, 0, 0])
    to_s3dis = remap_classes(scan, INDOOR_TO_S3DIS, S3DIS_CLASSES)
    idx = S3DIS_CLASSES.index
    np.testing.assert_array_equal(to_s3dis.semantic, [idx("wall"), idx("table"), idx("clutter"), idx("ceiling"), -1])
    np.testing.assert_array_equal(to_s3dis.instance, scan.instance)
    assert to_s3dis.class_names == list(S3DIS_CLASSES)


def test_class_mapping_uses_the_tables_for_synthetic_rooms_and_names_otherwise():
    assert class_mapping(INDOOR_CLASSES, SCANNET20_CLASSES) == dict(INDOOR_TO_SCANNET20)
    assert class_mapping(INDOOR_CLASSES, S3DIS_CLASSES) == dict(INDOOR_TO_S3DIS)
    onto_indoor = class_mapping(TABLETOP_CLASSES, INDOOR_CLASSES)
    assert onto_indoor == {"floor": "floor", "table": "table", "box": "box", "cylinder": None, "bowl": None, "bottle": None}
    assert class_mapping(SCANNET20_CLASSES, SCANNET20_CLASSES) == {c: c for c in SCANNET20_CLASSES}
