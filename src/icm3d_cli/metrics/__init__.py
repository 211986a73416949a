"""Evaluation metrics (pure numpy): ScanNet AP, S3DIS coverage/precision/recall, semantic IoU,
and their class-agnostic variants. The CLI's ``evaluate`` command calls :func:`evaluate`."""

from icm3d_cli.metrics.evaluate import evaluate
from icm3d_cli.metrics.inputs import EvalScan

__all__ = ["EvalScan", "evaluate"]
