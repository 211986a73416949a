"""Tiny hand-made scans for the metric tests: a scan is a list of point groups."""

from __future__ import annotations

import numpy as np

from icm3d_cli.metrics import EvalScan


def scan_of(*groups: tuple) -> EvalScan:
    """Each group is ``(count, gt_id, gt_cls, pred_id, pred_cls, score)``: ``count`` points sharing
    those labels (gt_id 0 = unannotated, pred_id 0 = no prediction)."""
    cols = [np.repeat(np.asarray(v), [g[0] for g in groups]) for v in zip(*[g[1:] for g in groups])]
    gt_id, gt_cls, pred_id, pred_cls, score = cols
    return EvalScan(
        gt_instance=gt_id.astype(np.int64),
        gt_semantic=gt_cls.astype(np.int64),
        pred_instance=pred_id.astype(np.int64),
        pred_semantic=pred_cls.astype(np.int64),
        pred_score=score.astype(np.float64),
    )
