"""S3DIS instance metrics of the SGPN/ASIS protocol: coverage (Cov), weighted coverage (WCov),
precision and recall at IoU >= 0.5. No one-to-one matching, no minimum size, no void rule (ASIS
has none): IoU is between whole masks, so a prediction's points on unannotated or excluded-class
areas count in its union.

Per class: Cov of a scan = mean over its GT of the best IoU with a same-class prediction of that
scan (0 without one); WCov weights that mean by GT size; both are averaged over the scans holding
GT of the class. Prec = predictions whose best same-class IoU >= 0.5 / all predictions of the class;
Rec = GT whose best same-class IoU >= 0.5 / all GT of the class; counts pooled over scans.
(ASIS counts Rec's numerator as TP *predictions*; we count covered GT, which differs only when two
predictions reach exactly IoU 0.5 with one GT, and keeps Rec <= 1.)
A class with no GT has every metric NaN; with GT but no prediction: Cov, WCov, Prec, Rec = 0.
"""

from __future__ import annotations

import numpy as np

from icm3d_cli.metrics.overlap import InstanceTables

IOU_THRESHOLD = 0.5


def best_ious(
    tables: InstanceTables, gt_cls: np.ndarray, pred_cls: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Best same-class IoU of every GT and every prediction (0 where nothing overlaps)."""
    pg, pp = tables.pair_gt, tables.pair_pred
    same = (gt_cls[pg] >= 0) & (gt_cls[pg] == pred_cls[pp])
    pg, pp, inter = pg[same], pp[same], tables.pair_inter[same].astype(np.float64)
    iou = inter / (tables.gt_size[pg] + tables.pred_size[pp] - inter)
    gt_best = np.zeros(len(gt_cls))
    pred_best = np.zeros(len(pred_cls))
    np.maximum.at(gt_best, pg, iou)
    np.maximum.at(pred_best, pp, iou)
    return gt_best, pred_best


def s3dis_metrics(
    tables: InstanceTables, gt_cls: np.ndarray, pred_cls: np.ndarray, num_classes: int
) -> dict[str, np.ndarray]:
    """``{"Cov", "WCov", "Prec", "Rec"}``: one value per class, NaN for classes without GT."""
    gt_best, pred_best = best_ious(tables, gt_cls, pred_cls)
    out = {k: np.full(num_classes, np.nan) for k in ("Cov", "WCov", "Prec", "Rec")}
    n_scans = max(tables.num_scans, 1)
    for c in range(num_classes):
        g = gt_cls == c
        if not g.any():
            continue
        scan, best, size = tables.gt_scan[g], gt_best[g], tables.gt_size[g].astype(np.float64)
        count = np.bincount(scan, minlength=n_scans)
        held = count > 0
        cov = np.bincount(scan, weights=best, minlength=n_scans)[held] / count[held]
        wcov = (
            np.bincount(scan, weights=best * size, minlength=n_scans)[held]
            / np.bincount(scan, weights=size, minlength=n_scans)[held]
        )
        out["Cov"][c] = cov.mean()
        out["WCov"][c] = wcov.mean()
        out["Rec"][c] = np.count_nonzero(best >= IOU_THRESHOLD) / len(best)
        p = pred_cls == c
        out["Prec"][c] = np.count_nonzero(pred_best[p] >= IOU_THRESHOLD) / p.sum() if p.any() else 0.0
    return out
