"""Benchmark of icm3d_cli.metrics.evaluate: many scans of many points, synthetic labels.

    .venv/bin/python bench/bench_metrics.py [--scans 300] [--points 50000] [--instances 50]

Scans are made lazily, one at a time (as the CLI reads files), so memory stays small; the time
spent making them is measured apart and subtracted. Prints one table row.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator

import numpy as np

from icm3d_cli.metrics import EvalScan, evaluate

NUM_CLASSES = 20


def synthetic_scan(rng: np.random.Generator, n: int, k: int) -> EvalScan:
    """k GT instances as runs along a shuffled line of n points (10% unannotated), predicted by
    runs with jittered ends, a fifth of them split in two, a tenth missed, some on void."""
    sizes = rng.multinomial(int(n * 0.9), rng.dirichlet(np.full(k, 2.0)))
    gaps = rng.multinomial(n - sizes.sum(), np.full(k + 1, 1.0 / (k + 1)))
    starts = np.cumsum(np.r_[0, sizes[:-1]] + gaps[:-1])
    ends = starts + sizes
    gt_instance = np.zeros(n, np.int64)
    gt_class = rng.integers(0, NUM_CLASSES, k)
    line = np.arange(n)
    which = np.searchsorted(ends, line, side="right")
    inside = (which < k) & (line >= starts[np.minimum(which, k - 1)])
    gt_instance[inside] = which[inside] + 1
    gt_semantic = np.where(inside, gt_class[np.minimum(which, k - 1)], rng.integers(-1, NUM_CLASSES, n))

    jitter = (sizes * 0.15).astype(np.int64) + 1
    p_start = starts + rng.integers(-1, 2, k) * rng.integers(0, jitter)
    p_end = ends + rng.integers(-1, 2, k) * rng.integers(0, jitter)
    split = rng.random(k) < 0.2
    mids = ((p_start + p_end) // 2)[split]
    bounds = np.sort(np.r_[p_start, p_end, mids])
    seg = np.searchsorted(bounds, line, side="right")  # runs between consecutive bounds
    edges = np.r_[0, np.clip(bounds, 0, n), n]
    mid = np.clip((edges[:-1] + edges[1:]) // 2, 0, n - 1)  # a point in the middle of each run
    on_gt = inside[mid]
    keep_run = np.where(on_gt, rng.random(len(mid)) < 0.9, rng.random(len(mid)) < 0.1)
    pred_instance = np.where(keep_run[seg], seg + 1, 0)
    right = rng.random(len(mid)) < 0.8
    run_class = np.where(on_gt & right, gt_semantic[mid], rng.integers(0, NUM_CLASSES, len(mid)))
    pred_semantic = np.where(rng.random(n) < 0.9, gt_semantic, rng.integers(0, NUM_CLASSES, n))
    pred_semantic = np.where(pred_instance > 0, run_class[seg], pred_semantic)
    pred_score = rng.random(len(bounds) + 1)[seg]

    perm = rng.permutation(n)
    return EvalScan(
        gt_instance=gt_instance[perm],
        gt_semantic=gt_semantic[perm],
        pred_instance=pred_instance[perm],
        pred_semantic=pred_semantic[perm],
        pred_score=pred_score[perm],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    making = 0.0

    def scans() -> Iterator[EvalScan]:
        nonlocal making
        for _ in range(args.scans):
            t = time.perf_counter()
            scan = synthetic_scan(rng, args.points, args.instances)
            making += time.perf_counter() - t
            yield scan

    t0 = time.perf_counter()
    result = evaluate(scans(), [f"class{i}" for i in range(NUM_CLASSES)], exclude_classes=[0, 1])
    total = time.perf_counter() - t0
    metrics = total - making
    print("| scans | points/scan | instances/scan | evaluate (s) | making scans (s) | mAP | mCov |")
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {args.scans} | {args.points} | {args.instances} | {metrics:.2f} | {making:.2f} "
        f"| {result['scannet']['mAP']:.3f} | {result['s3dis']['mCov']:.3f} |"
    )


if __name__ == "__main__":
    main()
