"""Seeded random scans that exercise every rule of the metrics: small instances, void and ignored
points, predictions that split a GT exactly in half (IoU exactly 0.5) or span two GT (IoU > 0.25
with both: the matching-order quirk), predictions on void only, wrong or missing classes, tied and
per-point-varying scores, non-contiguous ids."""

from __future__ import annotations

import numpy as np

from icm3d_cli.metrics import EvalScan

TIED_SCORES = np.array([0.1, 0.3, 0.5, 0.7, 0.9])


def _segments(rng: np.random.Generator, min_points: int) -> tuple[list[tuple[int, int]], int]:
    """GT instances as index ranges along a line, with void gaps between them."""
    segs, pos = [], 0
    for _ in range(int(rng.integers(0, 10))):
        pos += int(rng.integers(0, 12))
        small = rng.random() < 0.25
        size = int(rng.integers(1, max(min_points, 2))) if small else int(rng.integers(min_points, 4 * min_points + 10))
        if rng.random() < 0.15:
            size += size % 2  # even: an exact half split gives IoU exactly 0.5
        segs.append((pos, pos + size))
        pos += size
    return segs, pos + int(rng.integers(1, 12))


def random_scan(rng: np.random.Generator, num_classes: int, min_points: int) -> EvalScan:
    segs, n = _segments(rng, min_points)
    gt_instance = np.zeros(n, np.int64)
    gt_semantic = rng.integers(-1, num_classes, n)  # void points: any label
    gt_ids = rng.permutation(np.arange(1, 3 * len(segs) + 2))[: len(segs)]
    seg_class = []
    for (a, b), gid in zip(segs, gt_ids):
        gt_instance[a:b] = gid
        same_as_last = seg_class and rng.random() < 0.4  # neighbours of one class: cross-GT matches
        cls = seg_class[-1] if same_as_last else int(rng.integers(0, num_classes))
        seg_class.append(cls)
        gt_semantic[a:b] = cls
        noisy = rng.random(b - a) < 0.15
        gt_semantic[a:b][noisy] = rng.integers(-1, num_classes, int(noisy.sum()))
        if rng.random() < 0.05:
            gt_semantic[a:b] = -1  # an instance of no known class

    proposals: list[tuple[int, int, int]] = []  # (start, end, class)
    for k, (a, b) in enumerate(segs):
        cls = seg_class[k] if rng.random() < 0.8 else int(rng.integers(-1, num_classes))
        r = rng.random()
        if r < 0.1:
            continue
        if r < 0.5:
            j = lambda: int(rng.integers(-6, 7))  # noqa: E731
            proposals.append((a + j(), b + j(), cls))
        elif r < 0.65:
            mid = (a + b) // 2 if rng.random() < 0.6 else int(rng.integers(a, b + 1))
            proposals += [(a, mid, cls), (mid, b, cls)]
        elif r < 0.8 and k + 1 < len(segs):
            end = segs[k + 1][1] - int(rng.integers(0, 4))
            if rng.random() < 0.5:  # one prediction over two GT
                proposals.append((a + int(rng.integers(0, 4)), end, cls))
            else:  # the head of this GT alone, its tail with the next GT (IoU > 0.25 with both)
                mid = int(rng.integers(a + (b - a) // 3, b - (b - a) // 3 + 1))
                proposals += [(a, mid, cls), (mid, end, cls)]
        elif r < 0.9:
            proposals.append((a, b, cls))
        else:
            shift = int(rng.integers(-(b - a), b - a + 1))
            proposals.append((a + shift, b + shift, cls))
    for _ in range(int(rng.integers(0, 3))):  # predictions in the void / anywhere
        a = int(rng.integers(0, n))
        proposals.append((a, a + int(rng.integers(1, 3 * min_points)), int(rng.integers(-1, num_classes))))

    pred_instance = np.zeros(n, np.int64)
    pred_semantic = rng.integers(-1, num_classes, n)
    pred_score = np.zeros(n)
    pred_ids = rng.permutation(np.arange(1, 3 * len(proposals) + 2))[: len(proposals)]
    for order in rng.permutation(len(proposals)):  # later proposals overwrite earlier ones
        a, b, cls = proposals[order]
        a, b = max(a, 0), min(b, n)
        if b <= a:
            continue
        pred_instance[a:b] = pred_ids[order]
        pred_semantic[a:b] = cls
        noisy = rng.random(b - a) < 0.1
        pred_semantic[a:b][noisy] = rng.integers(-1, num_classes, int(noisy.sum()))
        pred_score[a:b] = rng.choice(TIED_SCORES) if rng.random() < 0.6 else float(rng.random())
    for pid in np.unique(pred_instance[pred_instance > 0]):
        if rng.random() < 0.05:  # a score that varies inside the instance (exact eighths)
            m = pred_instance == pid
            pred_score[m] = rng.integers(0, 8, int(m.sum())) / 8.0

    perm = rng.permutation(n)
    return EvalScan(
        gt_instance=gt_instance[perm],
        gt_semantic=gt_semantic[perm],
        pred_instance=pred_instance[perm],
        pred_semantic=pred_semantic[perm],
        pred_score=pred_score[perm],
    )
