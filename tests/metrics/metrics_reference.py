"""A slow, plainly written reference for icm3d_cli.metrics, kept independent of the production code.

It takes a different route on purpose: boolean point masks per instance, Python loops over
instances, dictionaries shaped like those of ScanNet's ``evaluate_semantic_instance.py``
(``matched_pred`` / ``matched_gt`` lists, a ``visited`` flag per prediction, the precision/recall
loop over unique scores with the convolution for step widths) and like ASIS's
``eval_iou_accuracy.py`` (per-class lists of masks, ``ovmax`` loops). Nothing here imports the
production metrics modules except the input type.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

OVERLAPS = np.append(np.arange(0.5, 0.95, 0.05), 0.25)


def majority(mask: np.ndarray, labels: np.ndarray) -> int:
    """Most frequent label >= 0 under the mask, smallest on ties, -1 if none."""
    values = [int(v) for v in labels[mask] if v >= 0]
    if not values:
        return -1
    counts = Counter(values)
    top = max(counts.values())
    return min(label for label, n in counts.items() if n == top)


def instance_score(mask: np.ndarray, score: np.ndarray) -> float:
    values = score[mask]
    if np.all(values == values[0]):
        return float(values[0])
    return float(np.mean(values))


# --------------------------------------------------------------------------------------- ScanNet


def assign_instances(scan, scan_index, gt_view, pred_view, min_points):
    """The script's ``assign_instances_for_scan``: GT per class with ``matched_pred`` lists,
    predictions per class with ``matched_gt`` lists. ``gt_view(cls)`` / ``pred_view(cls)`` give
    the evaluation class of a raw class, or None when the instance is not evaluated."""
    gt2pred: dict[int, list[dict]] = {}
    evaluated_points = np.zeros(len(scan.gt_instance), dtype=bool)
    for gid in sorted(set(int(i) for i in scan.gt_instance if i > 0)):
        mask = scan.gt_instance == gid
        label = gt_view(majority(mask, scan.gt_semantic))
        if label is None:
            continue
        evaluated_points |= mask
        gt2pred.setdefault(label, []).append(
            {"instance_id": gid, "mask": mask, "vert_count": int(mask.sum()), "matched_pred": []}
        )
    bool_void = np.logical_not(evaluated_points)
    pred2gt: dict[int, list[dict]] = {}
    for pid in sorted(set(int(i) for i in scan.pred_instance if i > 0)):
        mask = scan.pred_instance == pid
        label = pred_view(majority(mask, scan.pred_semantic))
        if label is None:
            continue
        num = int(mask.sum())
        if num < min_points:
            continue
        pred = {
            "filename": (scan_index, pid),
            "vert_count": num,
            "confidence": instance_score(mask, scan.pred_score),
            "void_intersection": int(np.count_nonzero(bool_void & mask)),
        }
        matched_gt = []
        for gt in gt2pred.get(label, []):
            intersection = int(np.count_nonzero(gt["mask"] & mask))
            if intersection > 0:
                gt_copy = {k: v for k, v in gt.items() if k != "matched_pred"}
                gt_copy["intersection"] = intersection
                pred_copy = dict(pred)
                pred_copy["intersection"] = intersection
                matched_gt.append(gt_copy)
                gt["matched_pred"].append(pred_copy)
        pred["matched_gt"] = matched_gt
        pred2gt.setdefault(label, []).append(pred)
    return {"gt": gt2pred, "pred": pred2gt}


def pr_curve_ap(y_true, y_score, hard_false_negatives):
    """The script's AP: loop over unique thresholds, artificial last point, convolution."""
    if len(y_score) == 0:
        return 0.0  # the script would fail here; every GT is missed
    score_arg_sort = np.argsort(y_score)
    y_score_sorted = y_score[score_arg_sort]
    y_true_sorted = y_true[score_arg_sort]
    y_true_sorted_cumsum = np.cumsum(y_true_sorted)
    _, unique_indices = np.unique(y_score_sorted, return_index=True)
    num_prec_recall = len(unique_indices) + 1
    num_examples = len(y_score_sorted)
    num_true_examples = y_true_sorted_cumsum[-1]
    precision = np.zeros(num_prec_recall)
    recall = np.zeros(num_prec_recall)
    y_true_sorted_cumsum = np.append(y_true_sorted_cumsum, 0)
    for idx_res, idx_scores in enumerate(unique_indices):
        cumsum = y_true_sorted_cumsum[idx_scores - 1]
        tp = num_true_examples - cumsum
        fp = num_examples - idx_scores - tp
        fn = cumsum + hard_false_negatives
        precision[idx_res] = float(tp) / (tp + fp)
        recall[idx_res] = float(tp) / (tp + fn)
    precision[-1] = 1.0
    recall[-1] = 0.0
    recall_for_conv = np.append(recall[0], recall)
    recall_for_conv = np.append(recall_for_conv, 0.0)
    step_widths = np.convolve(recall_for_conv, [-0.5, 0, 0.5], "valid")
    return float(np.dot(precision, step_widths))


def evaluate_matches(matches, labels, min_region_size):
    """The script's ``evaluate_matches``: AP per (label, overlap), NaN for labels without GT."""
    ap = np.zeros((len(labels), len(OVERLAPS)))
    for oi, overlap_th in enumerate(OVERLAPS):
        pred_visited = {}
        for m in matches:
            for preds in m["pred"].values():
                for p in preds:
                    pred_visited[p["filename"]] = False
        for li, label in enumerate(labels):
            y_true = np.empty(0)
            y_score = np.empty(0)
            hard_false_negatives = 0
            has_gt = False
            has_pred = False
            for m in matches:
                pred_instances = m["pred"].get(label, [])
                gt_instances = [gt for gt in m["gt"].get(label, []) if gt["vert_count"] >= min_region_size]
                if gt_instances:
                    has_gt = True
                if pred_instances:
                    has_pred = True
                cur_true = np.ones(len(gt_instances))
                cur_score = np.ones(len(gt_instances)) * (-float("inf"))
                cur_match = np.zeros(len(gt_instances), dtype=bool)
                for gti, gt in enumerate(gt_instances):
                    found_match = False
                    for pred in gt["matched_pred"]:
                        if pred_visited[pred["filename"]]:
                            continue
                        overlap = float(pred["intersection"]) / (
                            gt["vert_count"] + pred["vert_count"] - pred["intersection"]
                        )
                        if overlap > overlap_th:
                            confidence = pred["confidence"]
                            if cur_match[gti]:
                                max_score = max(cur_score[gti], confidence)
                                min_score = min(cur_score[gti], confidence)
                                cur_score[gti] = max_score
                                cur_true = np.append(cur_true, 0)
                                cur_score = np.append(cur_score, min_score)
                                cur_match = np.append(cur_match, True)
                            else:
                                found_match = True
                                cur_match[gti] = True
                                cur_score[gti] = confidence
                                pred_visited[pred["filename"]] = True
                    if not found_match:
                        hard_false_negatives += 1
                cur_true = cur_true[cur_match]
                cur_score = cur_score[cur_match]
                for pred in pred_instances:
                    found_gt = False
                    for gt in pred["matched_gt"]:
                        overlap = float(gt["intersection"]) / (
                            gt["vert_count"] + pred["vert_count"] - gt["intersection"]
                        )
                        if overlap > overlap_th:
                            found_gt = True
                            break
                    if not found_gt:
                        num_ignore = pred["void_intersection"]
                        for gt in pred["matched_gt"]:
                            if gt["vert_count"] < min_region_size:
                                num_ignore += gt["intersection"]
                        proportion_ignore = float(num_ignore) / pred["vert_count"]
                        if proportion_ignore <= overlap_th:
                            cur_true = np.append(cur_true, 0)
                            cur_score = np.append(cur_score, pred["confidence"])
                y_true = np.append(y_true, cur_true)
                y_score = np.append(y_score, cur_score)
            if has_gt and has_pred:
                ap[li, oi] = pr_curve_ap(y_true, y_score, hard_false_negatives)
            elif has_gt:
                ap[li, oi] = 0.0
            else:
                ap[li, oi] = float("nan")
    return ap


# ------------------------------------------------------------------------------------------ S3DIS


def s3dis_reference(scans, labels, gt_view, pred_view):
    """ASIS's loops: per scan, per class lists of masks; Cov/WCov per scan then averaged."""
    all_mean_cov = {c: [] for c in labels}
    all_mean_weighted_cov = {c: [] for c in labels}
    tp_preds = {c: 0 for c in labels}
    num_preds = {c: 0 for c in labels}
    covered_gt = {c: 0 for c in labels}
    total_gt = {c: 0 for c in labels}
    for scan in scans:
        pts_in_pred = {c: [] for c in labels}
        for pid in sorted(set(int(i) for i in scan.pred_instance if i > 0)):
            mask = scan.pred_instance == pid
            label = pred_view(majority(mask, scan.pred_semantic))
            if label is not None:
                pts_in_pred[label].append(mask)
        pts_in_gt = {c: [] for c in labels}
        for gid in sorted(set(int(i) for i in scan.gt_instance if i > 0)):
            mask = scan.gt_instance == gid
            label = gt_view(majority(mask, scan.gt_semantic))
            if label is not None:
                pts_in_gt[label].append(mask)
        for c in labels:
            sum_cov = 0.0
            weighted = 0.0
            num_gt_point = 0
            for ins_gt in pts_in_gt[c]:
                ovmax = 0.0
                for ins_pred in pts_in_pred[c]:
                    iou = float(np.sum(ins_pred & ins_gt)) / np.sum(ins_pred | ins_gt)
                    if iou > ovmax:
                        ovmax = iou
                sum_cov += ovmax
                weighted += ovmax * np.sum(ins_gt)
                num_gt_point += np.sum(ins_gt)
                if ovmax >= 0.5:
                    covered_gt[c] += 1
            if pts_in_gt[c]:
                all_mean_cov[c].append(sum_cov / len(pts_in_gt[c]))
                all_mean_weighted_cov[c].append(weighted / num_gt_point)
            total_gt[c] += len(pts_in_gt[c])
            for ins_pred in pts_in_pred[c]:
                ovmax = -1.0
                for ins_gt in pts_in_gt[c]:
                    iou = float(np.sum(ins_pred & ins_gt)) / np.sum(ins_pred | ins_gt)
                    if iou > ovmax:
                        ovmax = iou
                num_preds[c] += 1
                if ovmax >= 0.5:
                    tp_preds[c] += 1
    out = {}
    for c in labels:
        if total_gt[c] == 0:
            out[c] = {"Cov": None, "WCov": None, "Prec": None, "Rec": None}
            continue
        out[c] = {
            "Cov": float(np.mean(all_mean_cov[c])),
            "WCov": float(np.mean(all_mean_weighted_cov[c])),
            "Prec": tp_preds[c] / num_preds[c] if num_preds[c] else 0.0,
            "Rec": covered_gt[c] / total_gt[c],
        }
    return out


# --------------------------------------------------------------------------------------- semantic


def semantic_reference(scans, num_classes):
    inter = [0] * num_classes
    union = [0] * num_classes
    correct = 0
    seen = 0
    for scan in scans:
        valid = scan.gt_semantic >= 0
        correct += int(np.sum((scan.gt_semantic == scan.pred_semantic) & valid))
        seen += int(np.sum(valid))
        for c in range(num_classes):
            g = (scan.gt_semantic == c) & valid
            p = (scan.pred_semantic == c) & valid
            inter[c] += int(np.sum(g & p))
            union[c] += int(np.sum(g | p))
    ious = [inter[c] / union[c] if union[c] else None for c in range(num_classes)]
    return ious, (correct / seen if seen else None)


# ------------------------------------------------------------------------------------- aggregate


def _nanmean(values):
    vals = [v for v in values if v is not None and not np.isnan(v)]
    return float(np.mean(vals)) if vals else None


def _or_none(v):
    return None if v is None or np.isnan(v) else float(v)


def reference_evaluate(scans, class_names, exclude_classes=(), min_points=100):
    scans = list(scans)
    num_classes = len(class_names)
    excluded = {class_names.index(c) if isinstance(c, str) else int(c) for c in exclude_classes}
    instance_labels = [c for c in range(num_classes) if c not in excluded]

    def per_class(cls):
        return cls if cls >= 0 and cls not in excluded else None

    def agnostic_gt(cls):
        return 0 if cls >= 0 and cls not in excluded else None

    def agnostic_pred(cls):
        return 0 if cls not in excluded else None  # -1 (no class) stays in

    def scannet_part(labels, gt_view, pred_view):
        matches = [assign_instances(s, i, gt_view, pred_view, min_points) for i, s in enumerate(scans)]
        return evaluate_matches(matches, labels, min_points)

    ap = scannet_part(instance_labels, per_class, per_class)
    ap_rows = {c: ap[i] for i, c in enumerate(instance_labels)}
    scannet = {
        "mAP": _nanmean([x for row in ap_rows.values() for x in row[:9]]),
        "AP50": _nanmean([row[0] for row in ap_rows.values()]),
        "AP25": _nanmean([row[9] for row in ap_rows.values()]),
        "per_class": {
            class_names[c]: {
                "AP": _nanmean(list(row[:9])),
                "AP50": _or_none(row[0]),
                "AP25": _or_none(row[9]),
            }
            for c, row in ap_rows.items()
        },
    }
    s3 = s3dis_reference(scans, instance_labels, per_class, per_class)
    s3dis = {f"m{k}": _nanmean([s3[c][k] for c in instance_labels]) for k in ("Cov", "WCov", "Prec", "Rec")}
    s3dis["per_class"] = {class_names[c]: s3[c] for c in instance_labels}

    ious, acc = semantic_reference(scans, num_classes)
    semantic = {
        "mIoU": _nanmean(ious),
        "oAcc": acc,
        "per_class": {class_names[c]: {"IoU": ious[c]} for c in range(num_classes)},
    }

    ag = scannet_part([0], agnostic_gt, agnostic_pred)[0]
    ag_s3 = s3dis_reference(scans, [0], agnostic_gt, agnostic_pred)[0]
    agnostic = {
        "AP": _nanmean(list(ag[:9])),
        "AP50": _or_none(ag[0]),
        "AP25": _or_none(ag[9]),
        **{f"m{k}": ag_s3[k] for k in ("Cov", "WCov", "Prec", "Rec")},
    }
    return {
        "scannet": scannet,
        "s3dis": s3dis,
        "semantic": semantic,
        "class_agnostic": agnostic,
        "num_scans": len(scans),
        "classes": list(class_names),
    }
