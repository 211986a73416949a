"""Semantic IoU / mIoU / overall accuracy, hand-computed."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.metrics.semantic import confusion, semantic_metrics


def test_iou_and_accuracy():
    gt = np.array([0, 0, 1, 1, -1, 2])
    pred = np.array([0, 1, 1, 1, 2, -1])
    iou, acc = semantic_metrics(confusion(gt, pred, 4))
    # class 0: 1 / 2; class 1: 2 / 3; class 2: GT once, predicted only where GT is -1 -> 0 / 1;
    # class 3 occurs nowhere -> NaN
    assert iou[:3] == pytest.approx([0.5, 2 / 3, 0.0])
    assert np.isnan(iou[3])
    assert acc == pytest.approx(3 / 5)  # the -1 GT point is left out; a predicted -1 is wrong


def test_confusion_pools_over_scans():
    a = confusion(np.array([0, 1]), np.array([0, 0]), 2)
    b = confusion(np.array([1]), np.array([1]), 2)
    iou, acc = semantic_metrics(a + b)
    assert iou == pytest.approx([0.5, 0.5])
    assert acc == pytest.approx(2 / 3)


def test_nothing_labelled_is_undefined():
    iou, acc = semantic_metrics(confusion(np.array([-1, -1]), np.array([0, 1]), 2))
    assert np.isnan(iou).all() and np.isnan(acc)
