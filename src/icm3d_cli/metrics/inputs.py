"""The per-scan input of the evaluation: ground truth and prediction as per-point arrays.

Label conventions follow the file contract of DESIGN.md: instance ids ``<= 0`` mean "no instance"
(0 in our files; -1 is accepted because ASIS-style tools write it), semantic ``-1`` means
unknown/ignored. A predicted instance's confidence is the mean of ``pred_score`` over its points
(the contract keeps it constant per instance, so this is that constant; the mean is the
order-independent choice if a file disagrees).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icm3d_cli.errors import InputError


def _int_array(name: str, values: object, scan: str | None) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise InputError(f"{name} must be one value per point (1-D), got shape {arr.shape}", scan)
    if arr.dtype.kind not in "iub":
        if arr.size and arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
            pass  # integral floats (e.g. from a text file) are accepted
        elif arr.size:
            raise InputError(f"{name} must hold integers, got dtype {arr.dtype}", scan)
    return arr.astype(np.int64, copy=False)


@dataclass(frozen=True)
class EvalScan:
    """One scan's ground truth and prediction, aligned point by point (all arrays ``(N,)``).

    ``pred_score`` may be ``None`` (a class-free baseline without confidences): every predicted
    instance then has confidence 1.0, so AP ranks them all equally.
    """

    gt_instance: np.ndarray
    gt_semantic: np.ndarray
    pred_instance: np.ndarray
    pred_semantic: np.ndarray
    pred_score: np.ndarray | None = None
    name: str | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen dataclass: normalise the arrays once, here
        for field_name in ("gt_instance", "gt_semantic", "pred_instance", "pred_semantic"):
            set_(self, field_name, _int_array(field_name, getattr(self, field_name), self.name))
        n = len(self.gt_instance)
        if self.pred_score is None:
            set_(self, "pred_score", np.ones(n, dtype=np.float64))
        else:
            score = np.asarray(self.pred_score, dtype=np.float64)
            if score.ndim != 1:
                raise InputError(f"pred_score must be 1-D, got shape {score.shape}", self.name)
            if not np.all(np.isfinite(score)):
                raise InputError("pred_score holds non-finite values", self.name)
            set_(self, "pred_score", score)
        for field_name in ("gt_semantic", "pred_instance", "pred_semantic", "pred_score"):
            if len(getattr(self, field_name)) != n:
                raise InputError(
                    f"{field_name} has {len(getattr(self, field_name))} values for {n} points", self.name
                )

    @property
    def num_points(self) -> int:
        return len(self.gt_instance)

    def check_classes(self, num_classes: int) -> None:
        """Semantic labels must be ``-1`` or a class index below ``num_classes``."""
        for field_name in ("gt_semantic", "pred_semantic"):
            arr = getattr(self, field_name)
            if arr.size and (arr.min() < -1 or arr.max() >= num_classes):
                raise InputError(
                    f"{field_name} holds labels outside -1..{num_classes - 1} "
                    f"(range {arr.min()}..{arr.max()})",
                    self.name,
                )
