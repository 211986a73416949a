"""The aggregate: result shape, None for undefined metrics, empty inputs, exclusions, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.metrics import EvalScan, evaluate
from tests.metrics.builders import scan_of

NAMES = ["wall", "chair", "table"]


def all_leaves(d):
    for v in d.values():
        if isinstance(v, dict):
            yield from all_leaves(v)
        else:
            yield v


def test_shape_and_json():
    scan = scan_of((20, 1, 1, 1, 1, 0.9), (30, 2, 0, 2, 0, 0.8), (5, 0, -1, 0, 2, 0.0))
    r = evaluate([scan], NAMES, exclude_classes=["wall"], min_points=1)
    assert set(r) == {"scannet", "s3dis", "semantic", "class_agnostic", "num_scans", "classes"}
    assert set(r["scannet"]) == {"mAP", "AP50", "AP25", "per_class"}
    assert set(r["s3dis"]) == {"mCov", "mWCov", "mPrec", "mRec", "per_class"}
    assert set(r["semantic"]) == {"mIoU", "oAcc", "per_class"}
    assert set(r["class_agnostic"]) == {"AP", "AP50", "AP25", "mCov", "mWCov", "mPrec", "mRec"}
    assert list(r["scannet"]["per_class"]) == ["chair", "table"]  # excluded classes: no instance rows
    assert list(r["semantic"]["per_class"]) == NAMES  # ... but semantic rows
    assert set(r["scannet"]["per_class"]["chair"]) == {"AP", "AP50", "AP25"}
    assert set(r["s3dis"]["per_class"]["chair"]) == {"Cov", "WCov", "Prec", "Rec"}
    assert r["num_scans"] == 1 and r["classes"] == NAMES
    for v in all_leaves({k: r[k] for k in ("scannet", "s3dis", "semantic", "class_agnostic")}):
        assert v is None or (type(v) is float and 0.0 <= v <= 1.0)
    json.dumps(r, allow_nan=False)
    assert r["scannet"]["per_class"]["chair"]["AP"] == 1.0
    assert r["semantic"]["per_class"]["wall"]["IoU"] == 1.0  # semantic keeps excluded classes
    assert r["semantic"]["per_class"]["table"]["IoU"] is None  # occurs nowhere among labelled points
    assert r["semantic"]["oAcc"] == 1.0


def test_no_scans():
    r = evaluate([], NAMES)
    assert r["num_scans"] == 0
    assert all(v is None for v in all_leaves({k: r[k] for k in ("scannet", "s3dis", "semantic", "class_agnostic")}))


def test_no_predictions():
    scan = scan_of((20, 1, 1, 0, 1, 0.0), (30, 2, 2, 0, 2, 0.0))
    r = evaluate([scan], NAMES, min_points=1)
    assert r["scannet"]["mAP"] == 0.0 and r["scannet"]["AP25"] == 0.0
    assert r["scannet"]["per_class"]["wall"]["AP"] is None
    assert (r["s3dis"]["mCov"], r["s3dis"]["mPrec"], r["s3dis"]["mRec"]) == (0.0, 0.0, 0.0)
    assert r["class_agnostic"]["AP"] == 0.0 and r["class_agnostic"]["mPrec"] == 0.0
    assert r["semantic"]["mIoU"] == 1.0


def test_no_ground_truth():
    scan = scan_of((20, 0, 1, 1, 1, 0.9), (30, 0, -1, 2, 2, 0.8))
    r = evaluate([scan], NAMES, min_points=1)
    for part in ("scannet", "s3dis", "class_agnostic"):
        assert all(v is None for v in all_leaves(r[part])), part
    assert r["semantic"]["oAcc"] == 1.0


def test_excluded_class_predictions_are_dropped_everywhere():
    # a wall prediction over the chair: with wall excluded it is no prediction at all
    scan = scan_of((20, 1, 1, 1, 0, 0.9))
    r = evaluate([scan], NAMES, exclude_classes=["wall"], min_points=1)
    assert r["scannet"]["per_class"]["chair"]["AP"] == 0.0
    assert r["class_agnostic"]["AP"] == 0.0
    r = evaluate([scan], NAMES, exclude_classes=[], min_points=1)
    assert r["class_agnostic"]["AP"] == 1.0
    assert r["scannet"]["per_class"]["wall"]["AP"] is None  # predictions, no GT


def test_class_free_predictions_count_in_class_agnostic_only():
    scan = scan_of((20, 1, 1, 1, -1, 0.9))
    r = evaluate([scan], NAMES, exclude_classes=["wall"], min_points=1)
    assert r["scannet"]["per_class"]["chair"]["AP"] == 0.0
    assert r["class_agnostic"]["AP"] == 1.0 and r["class_agnostic"]["mCov"] == 1.0


def test_exclusions_by_index_and_iterables_of_scans():
    scans = (scan_of((20, 1, 1, 1, 1, 0.9)) for _ in range(3))  # a generator is consumed once
    r = evaluate(scans, NAMES, exclude_classes=[0], min_points=1)
    assert r["num_scans"] == 3 and "wall" not in r["s3dis"]["per_class"]


def test_scores_may_be_missing():
    scan = EvalScan(np.array([1, 1]), np.array([0, 0]), np.array([1, 1]), np.array([0, 0]))
    assert scan.pred_score.tolist() == [1.0, 1.0]
    assert evaluate([scan], ["a"], min_points=1)["scannet"]["mAP"] == 1.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"exclude_classes": ["door"]},
        {"exclude_classes": [3]},
        {"min_points": -1},
    ],
)
def test_usage_errors(kwargs):
    with pytest.raises(UsageError):
        evaluate([], NAMES, **kwargs)


def test_class_list_must_be_usable():
    with pytest.raises(UsageError):
        evaluate([], [])
    with pytest.raises(UsageError):
        evaluate([], ["a", "a"])


def test_input_errors():
    ok = dict(gt_instance=[1, 1], gt_semantic=[0, 0], pred_instance=[1, 1], pred_semantic=[0, 0], pred_score=[1, 1])
    with pytest.raises(InputError, match="pred_semantic has 1 values for 2 points"):
        EvalScan(**{**ok, "pred_semantic": [0]})
    with pytest.raises(InputError, match="integers"):
        EvalScan(**{**ok, "gt_instance": [0.5, 1.0]})
    with pytest.raises(InputError, match="1-D"):
        EvalScan(**{**ok, "gt_semantic": [[0, 0]]})
    with pytest.raises(InputError, match="non-finite"):
        EvalScan(**{**ok, "pred_score": [1.0, float("nan")]})
    assert EvalScan(**{**ok, "gt_instance": [1.0, 1.0]}).gt_instance.dtype == np.int64
    bad = EvalScan(**{**ok, "gt_semantic": [0, 3]}, name="scan7")
    with pytest.raises(InputError, match="scan7: gt_semantic holds labels outside -1..2"):
        evaluate([bad], NAMES)
    assert InputError("x").exit_code == 3


def test_scan_without_points():
    empty = EvalScan([], [], [], [], [])
    r = evaluate([empty, scan_of((20, 1, 1, 1, 1, 0.9))], NAMES, min_points=1)
    assert r["num_scans"] == 2 and r["scannet"]["mAP"] == 1.0 and r["s3dis"]["mCov"] == 1.0
