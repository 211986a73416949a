"""merge_blocks agrees exactly with the naive reference on random, noisy block sets."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.pipeline.merge import BlockPrediction, merge_blocks
from icm3d_cli.scan import Segmentation

from .builders import box_scene, predict, tile_columns
from .merge_reference import reference_merge

NUM_CLASSES = 5


def random_blocks(seed: int) -> tuple[np.ndarray, list[BlockPrediction], dict]:
    """A small room of boxes, overlapping columns of random size and stride, noisy predictions,
    random padding, a few non-finite points, and random merge settings."""
    rng = np.random.default_rng(seed)
    xyz, gt_inst, gt_sem = box_scene(rng, room=(2.5, 2.0), boxes=int(rng.integers(3, 7)), density=400.0,
                                     num_classes=NUM_CLASSES, gap=float(rng.choice([0.0, 0.05])))
    bad = rng.random(len(xyz)) < 0.01
    block = float(rng.uniform(0.6, 1.2))
    tiles = tile_columns(xyz, rng, block=block, stride=block * float(rng.uniform(0.4, 0.8)),
                         sample=int(rng.choice([150, 400])))
    probs = bool(seed % 2)
    blocks = [predict(idx, gt_inst, gt_sem, NUM_CLASSES, rng, noise=float(rng.uniform(0.0, 0.25)), probs=probs)
              for idx in tiles]
    blocks = [b if rng.random() < 0.7 else scramble_padding(b, rng) for b in blocks]
    xyz[bad] = np.nan
    settings = dict(voxel_size=float(rng.choice([0.05, 0.1, 0.2])),
                    overlap_threshold=float(rng.choice([0.1, 0.25, 0.5])),
                    min_points=int(rng.choice([1, 5, 15])))
    if seed % 3 == 0:  # the whole-scan minimum apart from the blocks' one, where it drops ids
        settings["scan_min_points"] = scan_minimum_that_matters(xyz, blocks, settings)
    return xyz, blocks, settings


def scan_minimum_that_matters(xyz: np.ndarray, blocks: list[BlockPrediction], settings: dict) -> int:
    """A ``scan_min_points`` above a third of the ids that the same merge without one gives, so
    that rule 8's own minimum changes the result (a fixed value may drop no id at all)."""
    sizes = sorted(i.num_points for i in merge_blocks(xyz, blocks, NUM_CLASSES, **settings).instances)
    return sizes[len(sizes) // 3] + 1


def scramble_padding(b: BlockPrediction, rng: np.random.Generator) -> BlockPrediction:
    """Give repeated rows random instances and classes (only first rows may count)."""
    _, first = np.unique(b.point_index, return_index=True)
    repeat = np.ones(len(b.point_index), bool)
    repeat[first] = False
    inst = b.instance.copy()
    inst[repeat] = rng.integers(0, b.num_instances + 1, repeat.sum())
    sem = b.semantic.copy()
    sem[repeat] = rng.permutation(sem[repeat]) if sem.ndim == 1 else sem[repeat][:, ::-1]
    return BlockPrediction(b.point_index, inst, sem, b.instance_score, b.instance_class)


def assert_same(a: Segmentation, b: Segmentation) -> None:
    np.testing.assert_array_equal(a.instance, b.instance)
    np.testing.assert_array_equal(a.semantic, b.semantic)
    np.testing.assert_allclose(a.score, b.score, rtol=1e-6)
    assert [(i.id, i.class_id, i.num_points) for i in a.instances] == [(i.id, i.class_id, i.num_points) for i in b.instances]
    np.testing.assert_allclose([i.score for i in a.instances], [i.score for i in b.instances], rtol=1e-6)


@pytest.mark.parametrize("seed", range(16))
def test_merge_matches_the_reference(seed: int) -> None:
    xyz, blocks, settings = random_blocks(seed)
    got = merge_blocks(xyz, blocks, NUM_CLASSES, **settings)
    want = reference_merge(xyz, blocks, NUM_CLASSES, **settings)
    assert_same(got, want)
    if "scan_min_points" in settings:  # it did drop ids: fewer than without it, none below it
        plain = {k: v for k, v in settings.items() if k != "scan_min_points"}
        assert len(got.instances) < len(merge_blocks(xyz, blocks, NUM_CLASSES, **plain).instances)
        assert min(i.num_points for i in got.instances) >= settings["scan_min_points"]
    # the sets are not trivial: several ids, some points unlabelled, non-finite points among them
    assert len(got.instances) >= 2 and (got.instance == 0).any()
    assert np.isnan(xyz[:, 0]).any() and (got.instance[np.isnan(xyz[:, 0])] == 0).all()
