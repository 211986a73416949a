"""ScanNet AP: the rules of evaluate_semantic_instance.py, each on a hand-computed case.

Groups are (count, gt_id, gt_cls, pred_id, pred_cls, score); classes are 0 = "a", 1 = "b".
"""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.metrics import evaluate
from icm3d_cli.metrics.scannet import THRESHOLDS, average_precision
from tests.metrics.builders import scan_of

AB = ["a", "b"]


def ap_of(result, name="a"):
    return result["scannet"]["per_class"][name]


# ---------------------------------------------------------------------- the curve on its own


@pytest.mark.parametrize(
    "is_true, score, num_gt, expected",
    [
        ([1], [0.9], 1, 1.0),
        ([1], [0.9], 2, 0.5),  # half the GT missed
        ([0], [0.9], 1, 0.0),
        ([], [], 3, 0.0),  # nothing scored: every GT missed
        ([1, 0], [0.5, 0.4], 1, 1.0),  # the FP ranks below the TP
        ([1, 0], [0.5, 0.6], 1, 0.25),  # the FP ranks above: p=(.5, 0, 1), r=(1, 0, 0)
        ([1, 0], [0.5, 0.5], 1, 0.75),  # tied: one threshold, p=.5, then the artificial point
        ([1, 0, 1], [0.8, 0.3, 0.1], 2, 19 / 24),  # not made monotone: p=(2/3, 1/2, 1, 1)
        ([0, 0, 1], [0.3, 0.8, 0.1], 2, 1 / 12),
    ],
)
def test_average_precision(is_true, score, num_gt, expected):
    got = average_precision(np.array(is_true, bool), np.array(score, float), num_gt)
    assert got == pytest.approx(expected, abs=1e-12)


def test_thresholds_are_the_benchmarks():
    assert len(THRESHOLDS) == 10
    assert np.allclose(THRESHOLDS, [0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.25])


# ---------------------------------------------------------------------------- matching rules


def test_perfect_prediction():
    r = evaluate([scan_of((10, 1, 0, 1, 0, 0.9))], AB, min_points=1)
    assert ap_of(r) == {"AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    assert r["scannet"]["mAP"] == 1.0  # "b" has no GT: left out of the mean
    assert ap_of(r, "b") == {"AP": None, "AP50": None, "AP25": None}


def test_match_needs_iou_strictly_above_threshold():
    # IoU exactly 0.5: no match at 0.5 (the prediction is then a false positive), a match at 0.25
    r = evaluate([scan_of((5, 1, 0, 1, 0, 0.9), (5, 1, 0, 0, 0, 0.0))], AB, min_points=1)
    assert ap_of(r) == {"AP": 0.0, "AP50": 0.0, "AP25": 1.0}
    # IoU exactly 0.75 = 3/4: matched at 0.50 ... 0.70 (five of nine thresholds), not at 0.75
    r = evaluate([scan_of((3, 1, 0, 1, 0, 0.9), (1, 1, 0, 0, 0, 0.0))], AB, min_points=1)
    assert ap_of(r)["AP"] == pytest.approx(5 / 9)


def test_duplicate_is_a_false_positive_with_the_lower_score():
    # GT 1 (20 pts) split in two halves by predictions 1 (score .3) and 2 (score .8): IoU .5 each.
    # GT 2 matched exactly by prediction 3 (score .1).
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.3),
        (10, 1, 0, 2, 0, 0.8),
        (10, 2, 0, 3, 0, 0.1),
    )
    r = evaluate([scan], AB, min_points=1)
    # at .25: TP .8 (the GT keeps the max), FP .3 (the duplicate), TP .1 -> 19/24
    assert ap_of(r)["AP25"] == pytest.approx(19 / 24)
    # at .5: both halves unmatched false positives (.3, .8), TP .1 -> 1/12
    assert ap_of(r)["AP50"] == pytest.approx(1 / 12)


@pytest.mark.parametrize("head_first, expected_ap25", [(True, 11 / 12), (False, 0.5)])
def test_first_prediction_is_marked_taken_so_the_duplicate_may_match_another_gt(head_first, expected_ap25):
    # GT 1: 100 pts, GT 2: 40 pts, one class. "head" = the first 50 pts of GT 1 (IoU .5, score .9);
    # "tail" = the other 50 pts of GT 1 + all of GT 2 (IoU 50/140 with GT 1, 40/90 with GT 2, score .4).
    head, tail = (1, 2) if head_first else (2, 1)
    scan = scan_of(
        (50, 1, 0, head, 0, 0.9),
        (50, 1, 0, tail, 0, 0.4),
        (40, 2, 0, tail, 0, 0.4),
    )
    r = evaluate([scan], AB, min_points=1)
    # head first: GT 1 takes head (TP .9), tail is a duplicate FP (.4) and stays free, so it then
    # matches GT 2 (TP .4) -> 11/12. Tail first: GT 1 takes tail (kept score .9), head is the FP (.4),
    # and GT 2 finds tail taken: missed -> 1/2.
    assert ap_of(r)["AP25"] == pytest.approx(expected_ap25)
    assert ap_of(r)["AP50"] == 0.0  # nothing above .5: two false positives


def test_unmatched_prediction_on_void_is_ignored():
    # GT 1 (class a) predicted exactly (score .5); prediction 2 (class a, score .9) has 10 pts:
    # 4 unannotated + 6 of GT 2 (class b, no prediction). Void fraction .4: a false positive at
    # thresholds >= .5 (.4 <= t), ignored at .25 (.4 > .25).
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.5),
        (4, 0, -1, 2, 0, 0.9),
        (6, 2, 1, 2, 0, 0.9),
        (4, 2, 1, 0, 1, 0.0),
    )
    r = evaluate([scan], AB, min_points=1)
    assert ap_of(r) == {"AP": pytest.approx(0.25), "AP50": pytest.approx(0.25), "AP25": 1.0}
    assert ap_of(r, "b") == {"AP": 0.0, "AP50": 0.0, "AP25": 0.0}  # GT but no prediction


def test_ignore_needs_the_void_fraction_strictly_above_threshold():
    # void fraction exactly .5: counted false at .5 (.5 <= .5) and at .55, ignored at .25
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.5),
        (5, 0, -1, 2, 0, 0.9),
        (5, 2, 1, 2, 0, 0.9),
    )
    r = evaluate([scan], AB, min_points=1)
    assert ap_of(r)["AP50"] == pytest.approx(0.25)
    assert ap_of(r)["AP25"] == 1.0


def test_points_of_excluded_and_unlabelled_gt_are_void():
    # prediction 2 (class a) lies on a GT instance of class b; with b excluded those points are void
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.5),
        (10, 2, 1, 2, 0, 0.9),
    )
    assert ap_of(evaluate([scan], AB, min_points=1))["AP50"] == pytest.approx(0.25)
    r = evaluate([scan], AB, exclude_classes=["b"], min_points=1)
    assert ap_of(r)["AP50"] == 1.0
    assert "b" not in r["scannet"]["per_class"]
    # a GT instance whose points are all -1 has no class: its points are void too
    scan = scan_of((10, 1, 0, 1, 0, 0.5), (10, 2, -1, 2, 0, 0.9))
    assert ap_of(evaluate([scan], AB, min_points=1))["AP50"] == 1.0


def test_small_gt_are_not_counted_and_their_overlap_is_ignored():
    # min_points 5. GT 2 has 3 pts (too small); prediction 2 = those 3 + 3 unannotated (6 pts).
    # At .25 it "matches" the small GT (IoU .5): neither TP nor FP. At >= .5 it is unmatched and
    # its ignored fraction (3 void + 3 small-GT) / 6 = 1 > t: ignored. GT 2 is no false negative.
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.5),
        (3, 2, 0, 2, 0, 0.9),
        (3, 0, -1, 2, 0, 0.9),
    )
    assert ap_of(evaluate([scan], AB, min_points=5)) == {"AP": 1.0, "AP50": 1.0, "AP25": 1.0}
    # without the size rule GT 2 counts, and prediction 2 matches it at .25 only
    r = evaluate([scan], AB, min_points=1)
    # prediction 2 ranks first and is a false positive at >= .5 (3 void of 6 is not > .5), then
    # prediction 1 finds GT 1 of the two: the script's curve gives 0.125 at every threshold >= .5
    assert ap_of(r) == {"AP": 0.125, "AP50": 0.125, "AP25": 1.0}


def test_small_overlap_counts_as_ignored_only_for_the_same_class():
    # the small GT is of class b: prediction 2 (class a) is not excused by it: 3 void of 6 = .5
    scan = scan_of(
        (10, 1, 0, 1, 0, 0.5),
        (3, 2, 1, 2, 0, 0.9),
        (3, 0, -1, 2, 0, 0.9),
    )
    r = evaluate([scan], AB, min_points=5)
    assert ap_of(r)["AP50"] == pytest.approx(0.25)  # .5 <= .5: a false positive
    assert ap_of(r)["AP25"] == 1.0  # .5 > .25: ignored


def test_small_predictions_are_dropped():
    # a 4-point prediction with the top score on nothing: dropped at min_points 5, an FP at 1
    scan = scan_of((10, 1, 0, 1, 0, 0.5), (4, 2, 1, 2, 0, 0.9))
    assert ap_of(evaluate([scan], AB, min_points=5))["AP50"] == 1.0
    assert ap_of(evaluate([scan], AB, min_points=1))["AP50"] == pytest.approx(0.25)


def test_class_with_only_small_gt_is_undefined():
    scan = scan_of((3, 1, 0, 1, 0, 0.5), (10, 2, 1, 2, 1, 0.5))
    r = evaluate([scan], AB, min_points=5)
    assert ap_of(r) == {"AP": None, "AP50": None, "AP25": None}
    assert r["scannet"]["mAP"] == 1.0  # only b counts


def test_predictions_match_only_their_own_class():
    # a perfect mask with the wrong class: class a misses its GT, class b has a prediction, no GT
    r = evaluate([scan_of((10, 1, 0, 1, 1, 0.9))], AB, min_points=1)
    assert ap_of(r) == {"AP": 0.0, "AP50": 0.0, "AP25": 0.0}
    assert ap_of(r, "b") == {"AP": None, "AP50": None, "AP25": None}
    assert r["scannet"] == {
        "mAP": 0.0,
        "AP50": 0.0,
        "AP25": 0.0,
        "per_class": {"a": ap_of(r), "b": ap_of(r, "b")},
    }
    # class-agnostic: it is a match
    assert r["class_agnostic"]["AP"] == 1.0


def test_tied_scores_share_one_threshold():
    scan = scan_of((10, 1, 0, 1, 0, 0.5), (10, 0, -1, 0, -1, 0.0), (10, 2, 1, 2, 0, 0.5))
    assert ap_of(evaluate([scan], AB, min_points=1))["AP50"] == pytest.approx(0.75)


def test_scans_are_pooled():
    hit = scan_of((10, 1, 0, 1, 0, 0.9))
    miss = scan_of((10, 1, 0, 0, -1, 0.0))
    r = evaluate([hit, miss], AB, min_points=1)
    assert ap_of(r)["AP50"] == pytest.approx(0.5)  # one TP, two GT
    assert r["num_scans"] == 2
