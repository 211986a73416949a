"""ScanNet instance AP, matching ``evaluate_semantic_instance.py`` (ScanNet BenchmarkScripts) rule
for rule, with the distance thresholds at infinity (the benchmark's setting).

Per class and IoU threshold ``t`` (all scans pooled):

- GT instances with fewer than ``min_points`` points, and predictions with fewer, are left out;
  the small GT still matter below (their overlap is "ignored" area);
- greedy matching in GT order (scan, ascending id): each GT walks its overlapping same-class
  predictions in prediction order; the first one not yet taken with IoU > t (strictly) becomes its
  match and is marked taken; every later untaken one with IoU > t is a false positive scored with
  the lower of the two confidences while the GT keeps the higher (so the TP carries the best score,
  but the *first* prediction is the one marked taken, and a duplicate stays free to match another
  GT: possible only for t < 0.5, where one prediction can exceed t with two GT);
- a GT without a match is a false negative;
- a prediction with IoU > t against no same-class GT at all (small GT included) is a false
  positive, unless its void points plus its overlap with small same-class GT, divided by its size,
  exceed ``t`` (then it is ignored); a prediction whose only IoU > t is with a small GT counts for
  nothing;
- AP integrates the precision/recall points of the unique scores (precision not made monotone)
  plus an artificial point (recall 0, precision 1), with the script's central-difference step
  widths; a class with GT but no prediction scores 0, a class with no (large enough) GT is NaN
  and left out of the means. Where the script would crash (GT and predictions exist but every
  prediction was ignored), the AP is 0: every GT is missed.
"""

from __future__ import annotations

import numpy as np

from icm3d_cli.metrics.overlap import InstanceTables

#: The benchmark's IoU thresholds, as the same float values: 0.50, 0.55, ..., 0.90, then 0.25.
THRESHOLDS: np.ndarray = np.append(np.arange(0.5, 0.95, 0.05), 0.25)
MAP_THRESHOLDS = slice(0, 9)  # the nine thresholds averaged into mAP
AP50_INDEX, AP25_INDEX = 0, 9


def average_precision(is_true: np.ndarray, score: np.ndarray, num_gt: int) -> float:
    """Area under the precision/recall curve of scored detections, as the benchmark computes it.

    ``num_gt`` counts every GT (matched or not), so recall = TP above a threshold / ``num_gt``.
    """
    if len(score) == 0 or num_gt == 0:
        return 0.0
    order = np.argsort(score, kind="stable")
    s, t = score[order], is_true[order].astype(np.float64)
    start = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])  # first index of each unique score
    true_below = np.r_[0.0, np.cumsum(t)][start]
    tp = t.sum() - true_below
    precision = np.r_[tp / (len(s) - start), 1.0]
    recall = np.r_[tp / num_gt, 0.0]
    padded = np.r_[recall[0], recall, 0.0]
    steps = (padded[:-2] - padded[2:]) / 2.0
    return float(np.dot(precision, steps))


def _match(
    pg: np.ndarray, pp: np.ndarray, score: np.ndarray, num_pred: int
) -> tuple[list[float], list[float]]:
    """Greedy GT-ordered matching over candidate pairs (IoU above the threshold, large GT only),
    given sorted by (GT, prediction). Returns the TP scores and the duplicate FP scores."""
    taken = np.zeros(num_pred, dtype=bool)
    best: dict[int, float] = {}
    duplicates: list[float] = []
    for g, p in zip(pg.tolist(), pp.tolist()):
        if taken[p]:
            continue
        s = float(score[p])
        if g in best:
            duplicates.append(min(best[g], s))
            best[g] = max(best[g], s)
        else:
            best[g] = s
            taken[p] = True
    return list(best.values()), duplicates


def class_ap(
    gt_size: np.ndarray,
    pred_size: np.ndarray,
    pred_score: np.ndarray,
    pred_void: np.ndarray,
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray],
    min_points: int,
    thresholds: np.ndarray = THRESHOLDS,
) -> np.ndarray:
    """AP per threshold of one class, from its GT and its (already size-filtered) predictions.

    ``pairs`` = (GT index, prediction index, intersection), sorted by (GT, prediction), for every
    GT of the class (small ones included) and every kept prediction of the class.
    """
    large = gt_size >= min_points
    num_gt = int(large.sum())
    if num_gt == 0:
        return np.full(len(thresholds), np.nan)
    if len(pred_size) == 0:
        return np.zeros(len(thresholds))
    pg, pp, inter = pairs
    iou = inter / (gt_size[pg] + pred_size[pp] - inter)
    pair_large = large[pg]
    small_overlap = np.bincount(pp[~pair_large], weights=inter[~pair_large], minlength=len(pred_size))
    ignored_fraction = (pred_void + small_overlap) / pred_size
    out = np.empty(len(thresholds))
    for ti, t in enumerate(thresholds):
        cand = iou > t
        tp, dup = _match(pg[cand & pair_large], pp[cand & pair_large], pred_score, len(pred_size))
        has_cand = np.zeros(len(pred_size), dtype=bool)
        has_cand[pp[cand]] = True
        lone = ~has_cand & (ignored_fraction <= t)
        scores = np.concatenate([np.asarray(tp, float), np.asarray(dup, float), pred_score[lone]])
        is_true = np.zeros(len(scores), dtype=bool)
        is_true[: len(tp)] = True
        out[ti] = average_precision(is_true, scores, num_gt)
    return out


def scannet_ap(
    tables: InstanceTables,
    gt_cls: np.ndarray,
    pred_cls: np.ndarray,
    num_classes: int,
    min_points: int,
    thresholds: np.ndarray = THRESHOLDS,
) -> np.ndarray:
    """``(num_classes, len(thresholds))`` AP, NaN for classes without GT. ``gt_cls``/``pred_cls``
    give each instance's evaluation class (``-1``: not evaluated), so one function serves the
    per-class and the class-agnostic view."""
    pred_keep = (pred_cls >= 0) & (tables.pred_size >= min_points)
    pair_class = gt_cls[tables.pair_gt]
    pair_ok = (pair_class >= 0) & (pair_class == pred_cls[tables.pair_pred]) & pred_keep[tables.pair_pred]
    out = np.full((num_classes, len(thresholds)), np.nan)
    for c in range(num_classes):
        g_sel = np.flatnonzero(gt_cls == c)
        p_sel = np.flatnonzero(pred_keep & (pred_cls == c))
        g_local = np.full(len(gt_cls), -1, np.int64)
        g_local[g_sel] = np.arange(len(g_sel))
        p_local = np.full(len(pred_cls), -1, np.int64)
        p_local[p_sel] = np.arange(len(p_sel))
        m = pair_ok & (pair_class == c)
        pairs = (g_local[tables.pair_gt[m]], p_local[tables.pair_pred[m]], tables.pair_inter[m].astype(np.float64))
        out[c] = class_ap(
            tables.gt_size[g_sel],
            tables.pred_size[p_sel],
            tables.pred_score[p_sel],
            tables.pred_void[p_sel].astype(np.float64),
            pairs,
            min_points,
            thresholds,
        )
    return out
