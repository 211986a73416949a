"""The JSON summary of one segmented scan (``X.icm3d.json``): the objects found, vectorised."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from icm3d_cli.scan import Scan, Segmentation

SUMMARY_VERSION = 1


def instance_table(xyz: np.ndarray, segmentation: Segmentation, class_names: list[str]) -> list[dict[str, Any]]:
    """One row per instance: id, class, score, point count, centroid and bounding box in the
    scan's own coordinates (float64), from a single pass of bincounts and ufunc.at reductions."""
    inst = segmentation.instance
    ids = np.array([i.id for i in segmentation.instances], dtype=np.int64)
    if len(ids) == 0:
        return []
    k = int(max(ids.max(), inst.max(initial=0))) + 1
    on = (inst > 0) & np.isfinite(xyz).all(axis=1)
    label = inst[on]
    pts = xyz[on].astype(np.float64)
    count = np.bincount(label, minlength=k)
    sums = np.stack([np.bincount(label, weights=pts[:, d], minlength=k) for d in range(3)], axis=1)
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, label, pts)
    np.maximum.at(hi, label, pts)
    rows = []
    for info in segmentation.instances:
        n = int(count[info.id])
        name = class_names[info.class_id] if 0 <= info.class_id < len(class_names) else None
        rows.append({
            "id": info.id,
            "class_id": info.class_id,
            "class_name": name,
            "score": round(float(info.score), 6),
            "num_points": n,
            "centroid": [round(float(v), 6) for v in sums[info.id] / max(n, 1)],
            "bbox_min": [round(float(v), 6) for v in lo[info.id]] if n else None,
            "bbox_max": [round(float(v), 6) for v in hi[info.id]] if n else None,
        })
    return rows


COUNT_KEYS = {"blocks": "num_blocks", "kept": "num_network_points"}


def scan_summary(
    scan: Scan,
    segmentation: Segmentation,
    model_name: str,
    model_sha256: str,
    class_names: list[str],
    settings: dict[str, Any],
    timings: dict[str, float],
) -> dict[str, Any]:
    """Everything ``X.icm3d.json`` holds. Deterministic for the same input, model and settings,
    except the ``timings`` block (seconds per stage, and ``helper_samples``: the samples block
    workers did, which depends on their timing). ``timings`` may carry the counts ``blocks``
    and ``kept`` (network samples, thinned points), which go to the top level."""
    labelled = int((segmentation.instance > 0).sum())
    counts = {out: int(timings[key]) for key, out in COUNT_KEYS.items() if key in timings}
    seconds = {k: round(float(v), 4) for k, v in timings.items() if k not in COUNT_KEYS}
    return {
        "icm3d_summary_version": SUMMARY_VERSION,
        "input": str(scan.source) if scan.source else None,
        "input_name": Path(scan.source).name if scan.source else None,
        "input_path": str(Path(scan.source).resolve()) if scan.source else None,
        "num_points": scan.num_points,
        "num_non_finite": int((~scan.finite_mask()).sum()),
        "num_labelled_points": labelled,
        **counts,
        "model": {"name": model_name, "sha256": model_sha256},
        "classes": list(class_names),
        "settings": settings,
        "num_instances": len(segmentation.instances),
        "instances": instance_table(scan.xyz, segmentation, class_names),
        "timings": seconds,
    }
