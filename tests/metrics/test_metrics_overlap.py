"""Per-scan instance tables: id compaction, majority class, overlap counts, void, scores."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.metrics.overlap import compact_ids, majority_label, pair_counts, summarise_scan
from tests.metrics.builders import scan_of


@pytest.mark.parametrize("lut_limit", [1 << 22, 0])  # lookup table / sorting
def test_compact_ids_in_ascending_order(lut_limit):
    index, k = compact_ids(np.array([7, 0, 3, 7, -1, 12]), lut_limit=lut_limit)
    assert k == 3
    assert index.tolist() == [1, -1, 0, 1, -1, 2]
    index, k = compact_ids(np.array([0, -1]), lut_limit=lut_limit)
    assert k == 0 and index.tolist() == [-1, -1]


@pytest.mark.parametrize("dense_limit", [1 << 22, 0])  # histogram / sorting
def test_majority_ties_go_to_the_smallest_class_and_minus_one_does_not_vote(dense_limit):
    index = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, -1])
    labels = np.array([2, 2, 1, 1, -1, -1, -1, 3, -1, -1, 0])
    got = majority_label(index, labels, 4, num_classes=5, dense_limit=dense_limit)
    assert got.tolist() == [1, 3, -1, -1]  # instance 3 has no point at all


@pytest.mark.parametrize("dense_limit", [1 << 22, 0])
def test_pair_counts(dense_limit):
    a = np.array([0, 0, 1, 2, 0, 2])
    b = np.array([1, 1, 0, 1, 0, 1])
    pg, pp, n = pair_counts(a, b, 3, 2, dense_limit=dense_limit)
    assert list(zip(pg.tolist(), pp.tolist(), n.tolist())) == [(0, 0, 1), (0, 1, 2), (1, 0, 1), (2, 1, 2)]


def test_summarise_scan():
    # (count, gt_id, gt_cls, pred_id, pred_cls, score); class 2 is not evaluated as instances
    scan = scan_of(
        (4, 5, 0, 9, 1, 0.5),
        (2, 5, 0, 0, -1, 0.0),
        (3, 0, -1, 9, 1, 0.5),  # unannotated: void
        (2, 8, 2, 9, 1, 0.5),  # an instance of the excluded class: void
        (1, 8, 2, 4, 1, 0.25),
        (1, 8, 2, 4, 1, 0.75),  # a score varying inside an instance: the mean
    )
    t = summarise_scan(scan, 3, np.array([True, True, False]))
    assert t.gt_size.tolist() == [6, 4] and t.gt_class.tolist() == [0, 2]
    assert t.pred_size.tolist() == [2, 9] and t.pred_class.tolist() == [1, 1]  # ids 4, 9
    assert t.pred_score.tolist() == [0.5, 0.5]
    assert t.pred_void.tolist() == [2, 5]
    assert list(zip(t.pair_gt.tolist(), t.pair_pred.tolist(), t.pair_inter.tolist())) == [
        (0, 1, 4),
        (1, 0, 2),
        (1, 1, 2),
    ]


def test_constant_scores_are_kept_exactly():
    # a mean of 0.1 over 10 points would not be exactly 0.1; ties must survive
    scan = scan_of((10, 1, 0, 1, 0, 0.1), (3, 0, -1, 2, 0, 0.1))
    t = summarise_scan(scan, 1, np.array([True]))
    assert t.pred_score.tolist() == [0.1, 0.1]


def test_huge_ids():
    scan = scan_of((3, 10**12, 0, 2**40, 0, 0.5), (2, 7, 0, 2**40, 0, 0.5))
    t = summarise_scan(scan, 1, np.array([True]))
    assert t.gt_size.tolist() == [2, 3] and t.pred_size.tolist() == [5]
