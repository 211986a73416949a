"""The classical baseline: planes away, DBSCAN clusters become instances, labels on every point."""

from __future__ import annotations

import numpy as np

from icm3d_cli.baselines.classical import ClassicalSettings, remove_planes, segment_classical


def room_with_boxes(seed: int = 0):
    """A 4 m x 4 m floor and a wall, two boxes standing apart; duplicates test the voxel carry-back."""
    rng = np.random.default_rng(seed)
    floor = np.c_[rng.uniform(0, 4, (20000, 2)), np.zeros(20000)]
    wall = np.c_[rng.uniform(0, 4, 8000), np.zeros(8000), rng.uniform(0, 2.5, 8000)]
    boxes, labels = [], []
    for k, (x, y) in enumerate([(1.0, 1.5), (3.0, 2.5)], start=1):
        pts = np.c_[rng.uniform(x - 0.2, x + 0.2, 3000), rng.uniform(y - 0.2, y + 0.2, 3000), rng.uniform(0.1, 0.6, 3000)]
        boxes.append(pts)
        labels.append(np.full(3000, k))
    xyz = np.concatenate([floor, wall, *boxes])
    truth = np.concatenate([np.zeros(28000, int), *labels])
    perm = rng.permutation(len(xyz))
    return xyz[perm], truth[perm]


def test_planes_are_removed_and_boxes_found():
    xyz, truth = room_with_boxes()
    instance, score = segment_classical(xyz, ClassicalSettings(eps=0.06, min_points=5))
    assert instance.shape == (len(xyz),) and score.shape == (len(xyz),)
    for k in (1, 2):
        got = np.bincount(instance[truth == k])
        best = got.argmax()
        assert best > 0 and got[best] / (truth == k).sum() > 0.9  # the box is one instance ...
        assert ((instance == best) & (truth != k)).sum() / (instance == best).sum() < 0.1  # ... and little else
    assert (instance[truth == 0] == 0).mean() > 0.95  # floor and wall: no instance
    per_instance = [score[instance == k][0] for k in range(1, instance.max() + 1)]
    assert per_instance[0] == 1.0 and per_instance == sorted(per_instance, reverse=True)  # largest first


def test_repeatable_and_non_finite_points_unlabelled():
    xyz, _ = room_with_boxes(seed=1)
    xyz[5] = np.nan
    a, sa = segment_classical(xyz)
    b, sb = segment_classical(xyz)
    assert np.array_equal(a, b) and np.array_equal(sa, sb)
    assert a[5] == 0 and sa[5] == 0


def test_small_planes_stay():
    xyz, _ = room_with_boxes()
    on_plane = remove_planes(xyz, ClassicalSettings(plane_min_fraction=0.7))
    assert not on_plane.any()  # no plane holds 70 % of the points
