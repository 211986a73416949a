"""Semantic segmentation metrics from a pooled confusion matrix.

Points whose GT label is -1 are left out. A predicted -1 (or a point left unlabelled) at a labelled
point is simply wrong: it counts against the GT class and for no class. A class's IoU is defined
when it occurs among the counted points, in GT or in prediction (ScanNet/S3DIS practice: classes
absent from both are NaN and left out of mIoU).
"""

from __future__ import annotations

import numpy as np


def confusion(gt: np.ndarray, pred: np.ndarray, num_classes: int) -> np.ndarray:
    """``(C, C + 1)`` counts: row = GT class, column = predicted class, last column = predicted -1."""
    keep = gt >= 0
    p = np.where(pred[keep] >= 0, pred[keep], num_classes)
    counts = np.bincount(gt[keep] * (num_classes + 1) + p, minlength=num_classes * (num_classes + 1))
    return counts.reshape(num_classes, num_classes + 1)


def semantic_metrics(conf: np.ndarray) -> tuple[np.ndarray, float]:
    """Per-class IoU (NaN where the class occurs nowhere) and overall accuracy (NaN if no point)."""
    num_classes = conf.shape[0]
    inter = np.diag(conf[:, :num_classes]).astype(np.float64)
    union = conf.sum(axis=1) + conf[:, :num_classes].sum(axis=0) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, np.nan)
    total = conf.sum()
    acc = float(inter.sum() / total) if total > 0 else float("nan")
    return iou, acc
