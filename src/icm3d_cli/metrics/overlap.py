"""Per-scan instance tables: sizes, classes, scores and the sparse GT x prediction overlap counts.

Everything the instance metrics need is a function of these small tables, so a scan's points are
touched once, with ``np.bincount`` on compacted ids (no Python loop over points), and the scans'
tables are then concatenated into :class:`InstanceTables` for the whole evaluation.

Rules fixed here (shared by every instance metric):

- instance ids ``<= 0`` are "no instance"; instances are ordered by ascending id (the ScanNet
  script's ``np.unique`` order for ground truth, and our order for predictions);
- an instance's class is the most frequent label ``>= 0`` among its points; a tie goes to the
  smallest class index (``scipy.stats.mode``'s rule, which ASIS uses); an instance whose points are
  all ``-1`` has class ``-1``;
- a prediction's confidence is its points' score when constant (the contract), else their mean;
- a point is *void* unless it belongs to a GT instance of an evaluated class (ScanNet:
  ``gt_ids // 1000`` not in the valid class ids), so unannotated points, points of excluded-class
  instances and of all-ignored instances are void.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icm3d_cli.metrics.inputs import EvalScan

_LUT_LIMIT = 1 << 22  # ids up to this are compacted with a lookup table, larger ones by sorting
_DENSE_LIMIT = 1 << 20  # dense bincount histograms up to this many cells, sparse (np.unique) beyond


def compact_ids(ids: np.ndarray, lut_limit: int = _LUT_LIMIT) -> tuple[np.ndarray, int]:
    """Map positive ids to ``0..K-1`` in ascending id order; ``-1`` for ids ``<= 0``."""
    pos = ids > 0
    index = np.full(len(ids), -1, dtype=np.int64)
    if not pos.any():
        return index, 0
    top = int(ids.max())
    if top <= lut_limit:
        present = np.zeros(top + 1, dtype=bool)
        present[ids[pos]] = True
        rank = np.cumsum(present) - 1
        index[pos] = rank[ids[pos]]
        return index, int(present.sum())
    uniq, inverse = np.unique(ids[pos], return_inverse=True)
    index[pos] = inverse
    return index, len(uniq)


def majority_label(
    index: np.ndarray, labels: np.ndarray, count: int, num_classes: int, dense_limit: int = _DENSE_LIMIT
) -> np.ndarray:
    """Per instance, the most frequent label ``>= 0`` (ties: smallest label; none: ``-1``)."""
    out = np.full(count, -1, dtype=np.int64)
    ok = (index >= 0) & (labels >= 0)
    if count == 0 or not ok.any():
        return out
    keys = index[ok] * num_classes + labels[ok]
    if count * num_classes <= dense_limit:
        hist = np.bincount(keys, minlength=count * num_classes).reshape(count, num_classes)
        best = hist.argmax(axis=1)  # first maximum = smallest label
        has = hist[np.arange(count), best] > 0
        out[has] = best[has]
        return out
    uniq, freq = np.unique(keys, return_counts=True)
    inst, lab = uniq // num_classes, uniq % num_classes
    order = np.lexsort((lab, -freq, inst))
    inst, lab = inst[order], lab[order]
    first = np.ones(len(inst), dtype=bool)
    first[1:] = inst[1:] != inst[:-1]
    out[inst[first]] = lab[first]
    return out


def pair_counts(
    a: np.ndarray, b: np.ndarray, na: int, nb: int, dense_limit: int = _DENSE_LIMIT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counts of each co-occurring ``(a, b)`` pair (both ``>= 0``), sorted by ``(a, b)``."""
    keys = a * nb + b
    if na * nb <= dense_limit:
        counts = np.bincount(keys, minlength=na * nb)
        nz = np.flatnonzero(counts)
        return nz // nb, nz % nb, counts[nz]
    uniq, counts = np.unique(keys, return_counts=True)
    return uniq // nb, uniq % nb, counts


@dataclass
class InstanceTables:
    """Instances of one or many scans. GT and predictions are indexed ``0..G-1`` / ``0..P-1`` in
    (scan, ascending id) order; ``pair_*`` lists every (GT, prediction) pair sharing points,
    sorted by (GT, prediction), whatever their classes."""

    gt_scan: np.ndarray
    gt_class: np.ndarray
    gt_size: np.ndarray
    pred_scan: np.ndarray
    pred_class: np.ndarray
    pred_size: np.ndarray
    pred_score: np.ndarray
    pred_void: np.ndarray  # points of the prediction that are void
    pair_gt: np.ndarray
    pair_pred: np.ndarray
    pair_inter: np.ndarray
    num_scans: int = 1

    @staticmethod
    def concat(parts: list["InstanceTables"]) -> "InstanceTables":
        """One table for many scans: scan indices and instance indices are offset per part."""
        if not parts:
            e_i, e_f = np.zeros(0, np.int64), np.zeros(0, np.float64)
            return InstanceTables(e_i, e_i, e_i, e_i, e_i, e_i, e_f, e_i, e_i, e_i, e_i, num_scans=0)
        g_off = np.cumsum([0] + [len(p.gt_size) for p in parts])[:-1]
        p_off = np.cumsum([0] + [len(p.pred_size) for p in parts])[:-1]
        s_off = np.cumsum([0] + [p.num_scans for p in parts])[:-1]
        cat = np.concatenate
        return InstanceTables(
            gt_scan=cat([p.gt_scan + o for p, o in zip(parts, s_off)]),
            gt_class=cat([p.gt_class for p in parts]),
            gt_size=cat([p.gt_size for p in parts]),
            pred_scan=cat([p.pred_scan + o for p, o in zip(parts, s_off)]),
            pred_class=cat([p.pred_class for p in parts]),
            pred_size=cat([p.pred_size for p in parts]),
            pred_score=cat([p.pred_score for p in parts]),
            pred_void=cat([p.pred_void for p in parts]),
            pair_gt=cat([p.pair_gt + o for p, o in zip(parts, g_off)]),
            pair_pred=cat([p.pair_pred + o for p, o in zip(parts, p_off)]),
            pair_inter=cat([p.pair_inter for p in parts]),
            num_scans=int(sum(p.num_scans for p in parts)),
        )


def summarise_scan(scan: EvalScan, num_classes: int, instance_class: np.ndarray) -> InstanceTables:
    """The instance tables of one scan. ``instance_class[c]`` says whether class ``c`` is evaluated
    as instances (False for excluded classes); it decides which points are void."""
    g_idx, n_gt = compact_ids(scan.gt_instance)
    p_idx, n_pred = compact_ids(scan.pred_instance)
    g_in, p_in = g_idx >= 0, p_idx >= 0

    gt_size = np.bincount(g_idx[g_in], minlength=n_gt)
    gt_class = majority_label(g_idx, scan.gt_semantic, n_gt, num_classes)
    pred_size = np.bincount(p_idx[p_in], minlength=n_pred)
    pred_class = majority_label(p_idx, scan.pred_semantic, n_pred, num_classes)

    score, owner = scan.pred_score[p_in], p_idx[p_in]
    lo = np.full(n_pred, np.inf)
    hi = np.full(n_pred, -np.inf)
    np.minimum.at(lo, owner, score)
    np.maximum.at(hi, owner, score)
    mean = np.bincount(owner, weights=score, minlength=n_pred) / np.maximum(pred_size, 1)
    pred_score = np.where(lo == hi, lo, mean)

    gt_evaluated = (gt_class >= 0) & instance_class[np.maximum(gt_class, 0)]
    void = np.ones(scan.num_points, dtype=bool)
    void[g_in] = ~gt_evaluated[g_idx[g_in]]
    pred_void = np.bincount(p_idx[p_in & void], minlength=n_pred)

    both = g_in & p_in
    pair_gt, pair_pred, pair_inter = pair_counts(g_idx[both], p_idx[both], n_gt, n_pred)
    return InstanceTables(
        gt_scan=np.zeros(n_gt, np.int64),
        gt_class=gt_class,
        gt_size=gt_size,
        pred_scan=np.zeros(n_pred, np.int64),
        pred_class=pred_class,
        pred_size=pred_size,
        pred_score=pred_score,
        pred_void=pred_void,
        pair_gt=pair_gt,
        pair_pred=pair_pred,
        pair_inter=pair_inter,
    )
