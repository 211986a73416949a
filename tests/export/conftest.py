"""The labelled cloud the export tests share."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icm3d_cli.data.classes import INDOOR_CLASSES
from icm3d_cli.io import write_scan
from icm3d_cli.scan import Scan, Segmentation

CHAIR, DESK, CEILING = INDOOR_CLASSES.index("chair"), INDOOR_CLASSES.index("desk"), INDOOR_CLASSES.index("ceiling")


@pytest.fixture
def labelled(tmp_path) -> tuple[Path, Scan, Segmentation]:
    """``room.icm3d.ply`` as segment writes it (float64 xyz, colours, an extra field) with its
    JSON summary: instances 1 (chair, 2 pieces of class), 2 (desk), 3 (ceiling), and unlabelled points."""
    rng = np.random.default_rng(0)
    n = 600
    xyz = rng.random((n, 3)) * [4.0, 3.0, 2.5] + [1000.0, 2000.0, 0.0]
    instance = np.repeat(np.array([0, 1, 2, 3], np.int32), n // 4)
    semantic = np.select([instance == 1, instance == 2, instance == 3], [CHAIR, DESK, CEILING], -1).astype(np.int32)
    semantic[150:155] = DESK  # a few stray votes: the instance's class is still its majority
    score = np.select([instance == 1, instance == 2, instance == 3], [0.9, 0.7, 0.5], 0.0).astype(np.float32)
    scan = Scan(xyz=xyz, rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8), extra={"intensity": rng.random(n).astype(np.float32)})
    seg = Segmentation(instance, semantic, score)
    path = tmp_path / "room.icm3d.ply"
    write_scan(path, scan, seg)
    (tmp_path / "room.icm3d.json").write_text(json.dumps({"classes": list(INDOOR_CLASSES)}))
    return path, scan, seg
