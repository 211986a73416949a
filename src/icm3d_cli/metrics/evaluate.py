"""The evaluation entry point: scans in, one JSON-ready dict of every metric out.

Scans are consumed one at a time (an iterator of files' worth of arrays is fine): each is reduced
to its instance tables and semantic confusion counts, and only those small tables are kept.

Class views. Per-class metrics evaluate the classes not in ``exclude_classes``: GT instances of an
excluded class (or whose points are all -1) are not GT and their points are void; predictions of an
excluded class or of class -1 are dropped. Class-agnostic metrics put every evaluated GT instance in
one class, and every prediction not of an excluded class (class -1 included: class-free baselines
have no classes) in that class too. Semantic metrics use all classes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from icm3d_cli.errors import UsageError
from icm3d_cli.metrics.inputs import EvalScan
from icm3d_cli.metrics.overlap import InstanceTables, summarise_scan
from icm3d_cli.metrics.s3dis import s3dis_metrics
from icm3d_cli.metrics.scannet import AP25_INDEX, AP50_INDEX, MAP_THRESHOLDS, scannet_ap
from icm3d_cli.metrics.semantic import confusion, semantic_metrics


def _value(x: float) -> float | None:
    """JSON-ready: NaN (undefined) becomes None."""
    return None if x is None or not np.isfinite(x) else float(x)


def _mean(values: np.ndarray) -> float | None:
    """Mean of the defined values; None if none is defined."""
    values = np.asarray(values, dtype=np.float64)
    ok = ~np.isnan(values)
    return float(values[ok].mean()) if ok.any() else None


def resolve_excluded(class_names: Sequence[str], exclude_classes: Iterable[str | int]) -> np.ndarray:
    """Boolean mask over classes: True for classes evaluated as instances."""
    if len(class_names) == 0:
        raise UsageError("the class list is empty")
    if len(set(class_names)) != len(class_names):
        raise UsageError(f"class names are not unique: {list(class_names)}")
    evaluated = np.ones(len(class_names), dtype=bool)
    for item in exclude_classes:
        if isinstance(item, (int, np.integer)) and not isinstance(item, bool):
            if not 0 <= item < len(class_names):
                raise UsageError(f"excluded class index {item} is not in 0..{len(class_names) - 1}")
            evaluated[item] = False
        elif isinstance(item, str) and item in class_names:
            evaluated[list(class_names).index(item)] = False
        else:
            raise UsageError(f"excluded class {item!r} is not one of the classes {list(class_names)}")
    return evaluated


def class_views(tables: InstanceTables, evaluated: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each instance's evaluation class (-1 = out) for the per-class and class-agnostic views."""
    gt_ok = (tables.gt_class >= 0) & evaluated[np.maximum(tables.gt_class, 0)]
    pred_ok = (tables.pred_class >= 0) & evaluated[np.maximum(tables.pred_class, 0)]
    return {
        "per_class": (np.where(gt_ok, tables.gt_class, -1), np.where(pred_ok, tables.pred_class, -1)),
        "agnostic": (
            np.where(gt_ok, 0, -1),
            np.where(pred_ok | (tables.pred_class == -1), 0, -1),
        ),
    }


def _ap_summary(ap: np.ndarray) -> dict[str, float | None]:
    return {
        "mAP": _mean(ap[:, MAP_THRESHOLDS]),
        "AP50": _mean(ap[:, AP50_INDEX]),
        "AP25": _mean(ap[:, AP25_INDEX]),
    }


def evaluate(
    scans: Iterable[EvalScan],
    class_names: Sequence[str],
    exclude_classes: Iterable[str | int] = (),
    min_points: int = 100,
) -> dict[str, Any]:
    """Every metric of ``scans`` against their ground truth, as a JSON-ready dict (fractions in
    [0, 1]; None where a metric is undefined for the data). See docs/ARCHITECTURE.md for the rules.

    ``exclude_classes``: names or indices of classes that are not instances (ScanNet: wall, floor).
    ``min_points``: the ScanNet AP minimum instance size (GT and predictions), 100 in the benchmark.
    """
    class_names = list(class_names)
    evaluated = resolve_excluded(class_names, exclude_classes)
    if min_points < 0:
        raise UsageError(f"min_points must be >= 0, got {min_points}")
    num_classes = len(class_names)

    parts: list[InstanceTables] = []
    conf = np.zeros((num_classes, num_classes + 1), dtype=np.int64)
    for scan in scans:
        scan.check_classes(num_classes)
        parts.append(summarise_scan(scan, num_classes, evaluated))
        conf += confusion(scan.gt_semantic, scan.pred_semantic, num_classes)
    tables = InstanceTables.concat(parts)
    views = class_views(tables, evaluated)

    gt_cls, pred_cls = views["per_class"]
    ap = scannet_ap(tables, gt_cls, pred_cls, num_classes, min_points)
    s3 = s3dis_metrics(tables, gt_cls, pred_cls, num_classes)
    inst_names = [(c, n) for c, n in enumerate(class_names) if evaluated[c]]

    scannet: dict[str, Any] = _ap_summary(ap[evaluated])
    scannet["per_class"] = {
        n: {
            "AP": _mean(ap[c, MAP_THRESHOLDS]),
            "AP50": _value(ap[c, AP50_INDEX]),
            "AP25": _value(ap[c, AP25_INDEX]),
        }
        for c, n in inst_names
    }
    s3dis: dict[str, Any] = {f"m{k}": _mean(s3[k][evaluated]) for k in ("Cov", "WCov", "Prec", "Rec")}
    s3dis["per_class"] = {n: {k: _value(s3[k][c]) for k in ("Cov", "WCov", "Prec", "Rec")} for c, n in inst_names}

    iou, acc = semantic_metrics(conf)
    semantic = {
        "mIoU": _mean(iou),
        "oAcc": _value(acc),
        "per_class": {n: {"IoU": _value(iou[c])} for c, n in enumerate(class_names)},
    }

    ag_gt, ag_pred = views["agnostic"]
    ag_ap = scannet_ap(tables, ag_gt, ag_pred, 1, min_points)
    ag_s3 = s3dis_metrics(tables, ag_gt, ag_pred, 1)
    agnostic = {
        "AP": _mean(ag_ap[:, MAP_THRESHOLDS]),
        "AP50": _mean(ag_ap[:, AP50_INDEX]),
        "AP25": _mean(ag_ap[:, AP25_INDEX]),
        **{f"m{k}": _value(ag_s3[k][0]) for k in ("Cov", "WCov", "Prec", "Rec")},
    }
    return {
        "scannet": scannet,
        "s3dis": s3dis,
        "semantic": semantic,
        "class_agnostic": agnostic,
        "num_scans": tables.num_scans,
        "classes": class_names,
    }
