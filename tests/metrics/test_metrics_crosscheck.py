"""The production metrics agree with the plain reference on many random scans (to 1e-9)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tests.metrics.metrics_random import random_scan
from tests.metrics.metrics_reference import reference_evaluate

from icm3d_cli.metrics import evaluate

CLASSES = ["wall", "chair", "table", "sofa", "lamp", "bed"]


def assert_same(a, b, path="result"):
    """Same structure, None in the same places, floats equal to 1e-9."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{path}: keys {a.keys()} != {b.keys()}"
        for k in a:
            assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert a == b, f"{path}: {a} != {b}"
    elif a is None or b is None:
        assert a is None and b is None, f"{path}: {a} vs {b}"
    else:
        assert math.isfinite(a) and abs(a - b) <= 1e-9, f"{path}: {a} != {b}"


@pytest.mark.parametrize("seed", range(120))
def test_random_scans_match_reference(seed):
    rng = np.random.default_rng(seed)
    min_points = int(rng.choice([1, 10, 20]))
    names = CLASSES if seed % 10 else CLASSES[:2]  # sometimes few classes: more same-class overlaps
    exclude = [] if seed % 3 == 0 else ["wall"] if seed % 3 == 1 else [0, names[-1]]
    scans = [random_scan(rng, len(names), min_points) for _ in range(int(rng.integers(1, 6)))]
    got = evaluate(scans, names, exclude_classes=exclude, min_points=min_points)
    want = reference_evaluate(scans, names, exclude_classes=exclude, min_points=min_points)
    assert_same(got, want)


def test_the_generator_makes_the_hard_cases():
    """The random scans do contain what the cross-check is meant to catch."""
    from icm3d_cli.metrics.overlap import InstanceTables, summarise_scan

    rng = np.random.default_rng(0)
    scans = [random_scan(rng, len(CLASSES), 20) for _ in range(60)]
    t = InstanceTables.concat([summarise_scan(s, len(CLASSES), np.ones(len(CLASSES), bool)) for s in scans])
    iou = t.pair_inter / (t.gt_size[t.pair_gt] + t.pred_size[t.pair_pred] - t.pair_inter)
    assert np.any(iou == 0.5)  # exact ties with the S3DIS threshold
    assert np.any(np.bincount(t.pair_pred[iou > 0.25]) >= 2)  # one prediction above .25 with two GT
    assert np.any(np.bincount(t.pair_gt[iou > 0.25]) >= 2)  # two predictions above .25 with one GT
    assert np.any(t.gt_size < 20) and np.any(t.pred_size < 20)  # small instances
    assert np.any(t.pred_void == t.pred_size) and np.any(t.gt_class == -1) and np.any(t.pred_class == -1)
    assert len(np.unique(t.pred_score)) < len(t.pred_score)  # tied scores
