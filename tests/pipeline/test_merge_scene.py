"""A realistic check: a room of boxes cut into overlapping 1 m columns, every block predicting
its ground truth with shuffled local ids and label noise; merging must recover every object."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.pipeline.merge import merge_blocks

from .builders import box_scene, predict, tile_columns

NUM_CLASSES = 6


def best_match(gt: np.ndarray, pred: np.ndarray) -> dict[int, tuple[int, float]]:
    """For every GT instance, the predicted id that overlaps it most and their IoU."""
    out = {}
    for g in np.unique(gt[gt > 0]):
        mask = gt == g
        ids, counts = np.unique(pred[mask & (pred > 0)], return_counts=True)
        if len(ids) == 0:
            out[int(g)] = (0, 0.0)
            continue
        p = int(ids[counts.argmax()])
        out[int(g)] = (p, float(counts.max() / np.sum(mask | (pred == p))))
    return out


# Measured over 20 random rooms each (3% noise, these densities): boxes 5 cm apart 20/20 pass,
# touching boxes 18/20, touching boxes + floor as an instance 13/20 -- the misses are objects
# first seen as separate pieces (a floor cut by boxes, a box cut by block borders) that keep two
# ids: the greedy recipe never joins existing ids. The strict xfail is one such room.
@pytest.mark.parametrize(("seed", "gap", "floor"), [
    (0, 0.05, False), (1, 0.05, False), (1, 0.0, False), (2, 0.0, True),
    pytest.param(3, 0.0, True, marks=pytest.mark.xfail(strict=True, reason="floor pieces keep two ids")),
])
def test_merging_recovers_every_object_of_a_tiled_room(seed: int, gap: float, floor: bool) -> None:
    # 3000 points per square metre of surface and 4096-point samples: several points per voxel
    # and sample, as in a real scan (sparser samples make the ownership rule weaker)
    rng = np.random.default_rng(seed)
    xyz, gt, sem = box_scene(rng, room=(4.0, 3.0), boxes=10, density=3000.0, num_classes=NUM_CLASSES,
                             gap=gap, floor_instance=floor)
    tiles = tile_columns(xyz, rng, block=1.0, stride=0.5, sample=4096)
    blocks = [predict(idx, gt, sem, NUM_CLASSES, rng, noise=0.03) for idx in tiles]
    seg = merge_blocks(xyz, blocks, NUM_CLASSES)
    match = best_match(gt, seg.instance)
    assert min(iou for _, iou in match.values()) >= 0.9, match
    assert len({p for p, _ in match.values()}) == len(match)  # no two objects share an id
    # what else is left are a few noisy rows that only one block saw (at the room's edges)
    others = [i.num_points for i in seg.instances if i.id not in {p for p, _ in match.values()}]
    assert sum(others) < 0.002 * len(xyz), others
    assert (seg.semantic == sem).mean() > 0.98  # 3% noisy rows; edge points have 1-2 blocks
    classes = {i.id: i.class_id for i in seg.instances}
    for g, (p, _) in match.items():
        assert classes[p] == sem[gt == g][0]


def test_block_order_changes_nothing_on_a_clean_room() -> None:
    rng = np.random.default_rng(7)
    xyz, gt, sem = box_scene(rng, room=(3.0, 3.0), boxes=6, density=600.0, num_classes=NUM_CLASSES)
    blocks = [predict(idx, gt, sem, NUM_CLASSES, rng, noise=0.0) for idx in tile_columns(xyz, rng, sample=1024)]
    a = merge_blocks(xyz, blocks, NUM_CLASSES)
    b = merge_blocks(xyz, blocks[::-1], NUM_CLASSES)
    np.testing.assert_array_equal(a.instance, b.instance)
    assert [(i.id, i.class_id, i.num_points) for i in a.instances] == [(i.id, i.class_id, i.num_points) for i in b.instances]
    # and the clean room is recovered exactly (up to the numbering)
    assert len(a.instances) == gt.max()
    pairs = np.unique(np.c_[gt, a.instance], axis=0)
    assert len(pairs) == gt.max() + 1  # the floor (0) and one id per box
