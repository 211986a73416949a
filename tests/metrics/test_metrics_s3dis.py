"""S3DIS coverage / weighted coverage / precision / recall (SGPN/ASIS), hand-computed.

Groups are (count, gt_id, gt_cls, pred_id, pred_cls, score); classes are 0 = "a", 1 = "b".
"""

from __future__ import annotations

import pytest

from icm3d_cli.metrics import evaluate
from tests.metrics.builders import scan_of

AB = ["a", "b"]

# scan 1, class a: GT 1 (10 pts) predicted exactly by P1; GT 2 (30 pts) half covered by P2 (IoU
# exactly .5) and a sixth by P3 (5 of its points + 5 unannotated: IoU 5/35).
SCAN1 = scan_of(
    (10, 1, 0, 1, 0, 0.9),
    (15, 2, 0, 2, 0, 0.8),
    (5, 2, 0, 3, 0, 0.7),
    (10, 2, 0, 0, -1, 0.0),
    (5, 0, -1, 3, 0, 0.7),
)
# scan 2: GT 1 (class a, 10 pts) predicted exactly but as class b.
SCAN2 = scan_of((10, 1, 0, 1, 1, 0.9))


def test_per_class_values():
    r = evaluate([SCAN1, SCAN2], AB, min_points=1)["s3dis"]
    a = r["per_class"]["a"]
    assert a["Cov"] == pytest.approx((0.75 + 0.0) / 2)  # scan 1: mean(1, .5); scan 2: no a prediction
    assert a["WCov"] == pytest.approx(((10 * 1 + 30 * 0.5) / 40 + 0.0) / 2)
    assert a["Prec"] == pytest.approx(2 / 3)  # P1, P2 (IoU .5 >= .5) true; P3 false
    assert a["Rec"] == pytest.approx(2 / 3)  # GT 1 and 2 of scan 1 covered; scan 2's GT not
    # class b has predictions but no GT: undefined, and left out of the means
    assert r["per_class"]["b"] == {"Cov": None, "WCov": None, "Prec": None, "Rec": None}
    assert (r["mCov"], r["mWCov"], r["mPrec"], r["mRec"]) == (a["Cov"], a["WCov"], a["Prec"], a["Rec"])


def test_class_agnostic_values():
    r = evaluate([SCAN1, SCAN2], AB, min_points=1)["class_agnostic"]
    assert r["mCov"] == pytest.approx((0.75 + 1.0) / 2)
    assert r["mWCov"] == pytest.approx((0.625 + 1.0) / 2)
    assert r["mPrec"] == pytest.approx(3 / 4)
    assert r["mRec"] == pytest.approx(1.0)


def test_exact_half_split_counts_both_halves_and_the_gt_once():
    r = evaluate([scan_of((10, 1, 0, 1, 0, 0.5), (10, 1, 0, 2, 0, 0.5))], AB, min_points=1)
    a = r["s3dis"]["per_class"]["a"]
    assert a == {"Cov": 0.5, "WCov": 0.5, "Prec": 1.0, "Rec": 1.0}


def test_just_below_half_is_a_miss():
    # IoU 10/21 < .5
    r = evaluate([scan_of((10, 1, 0, 1, 0, 0.5), (11, 1, 0, 0, -1, 0.0))], AB, min_points=1)
    a = r["s3dis"]["per_class"]["a"]
    assert a["Prec"] == 0.0 and a["Rec"] == 0.0
    assert a["Cov"] == pytest.approx(10 / 21)


def test_gt_without_prediction_scores_zero():
    r = evaluate([scan_of((10, 1, 0, 0, -1, 0.0))], AB, min_points=1)
    assert r["s3dis"]["per_class"]["a"] == {"Cov": 0.0, "WCov": 0.0, "Prec": 0.0, "Rec": 0.0}


def test_no_minimum_size():
    # a 2-point GT predicted exactly counts in S3DIS even when ScanNet ignores it
    r = evaluate([scan_of((2, 1, 0, 1, 0, 0.5))], AB, min_points=100)
    assert r["s3dis"]["per_class"]["a"]["Cov"] == 1.0
    assert r["scannet"]["per_class"]["a"]["AP"] is None


def test_prediction_points_on_void_count_in_the_union():
    # 10 GT points + 10 unannotated in the prediction: IoU .5 (no void rule in ASIS)
    r = evaluate([scan_of((10, 1, 0, 1, 0, 0.5), (10, 0, -1, 1, 0, 0.5))], AB, min_points=1)
    assert r["s3dis"]["per_class"]["a"]["Cov"] == 0.5


def test_excluded_class_is_not_evaluated():
    # class b excluded: its GT is gone, and so is the b prediction lying on class a's GT
    scan = scan_of((10, 1, 0, 1, 1, 0.5), (10, 2, 1, 2, 1, 0.5))
    r = evaluate([scan], AB, exclude_classes=["b"], min_points=1)
    assert list(r["s3dis"]["per_class"]) == ["a"]
    assert r["s3dis"]["per_class"]["a"] == {"Cov": 0.0, "WCov": 0.0, "Prec": 0.0, "Rec": 0.0}
    assert r["class_agnostic"]["mCov"] == 0.0  # the b predictions are dropped there too
    assert r["class_agnostic"]["mPrec"] == 0.0
