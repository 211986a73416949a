"""Benchmark of icm3d_cli.pipeline.merge.merge_blocks on a 1-million-point room.

    .venv/bin/python bench/bench_merge.py [--points 1000000] [--objects 60] [--classes 13] [--repeat 3]

The room (8 m x 6 m, 3 m high) is seen as a scanner sees it: floor, ceiling and walls (one
instance each) and boxes of furniture standing on the floor, all as surface points. It is cut
with the product's own inference tiler (``data.blocks.tile``: 1 m columns, stride 0.5 m, 4096-point
samples with padding), and every sample "predicts" its ground truth with shuffled local ids, 3%
noisy rows and float32 class probabilities. Predictions are made before the clock starts; the
table row gives the best of ``--repeat`` merges and how well the merge recovered the objects.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from icm3d_cli.data.blocks import BlockConfig, tile
from icm3d_cli.pipeline.merge import BlockPrediction, merge_blocks
from icm3d_cli.scan import Scan

ROOM = np.array([8.0, 6.0, 3.0])


def surface_points(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int, faces: list[tuple[int, int]]) -> np.ndarray:
    """``n`` points spread over the given faces (axis, 0 = lo side / 1 = hi side) of a box."""
    size = hi - lo
    area = np.array([np.prod(np.delete(size, a)) for a, _ in faces])
    counts = rng.multinomial(n, area / area.sum())
    out = []
    for (axis, side), c in zip(faces, counts):
        pts = rng.uniform(lo, hi, (c, 3))
        pts[:, axis] = hi[axis] if side else lo[axis]
        out.append(pts)
    return np.concatenate(out)


def room(rng: np.random.Generator, n: int, objects: int, classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``xyz (n, 3) float64``, GT instance (1..) and class of every point (floor 0, ceiling 1,
    walls 2, furniture 3..): a third of the points on the room's shell, the rest on furniture."""
    parts, inst, sem = [], [], []
    shell = [((2, 0), 0), ((2, 1), 1), ((0, 0), 2), ((0, 1), 2), ((1, 0), 2), ((1, 1), 2)]
    for k, (face, cls) in enumerate(shell, start=1):
        pts = surface_points(rng, np.zeros(3), ROOM, n // 3 // len(shell), [face])
        parts.append(pts)
        inst.append(np.full(len(pts), k))
        sem.append(np.full(len(pts), cls))
    sizes = rng.uniform([0.3, 0.3, 0.3], [1.5, 1.2, 1.2], (objects, 3))
    share = rng.multinomial(n - sum(len(p) for p in parts), sizes.prod(axis=1) ** (2 / 3) / (sizes.prod(axis=1) ** (2 / 3)).sum())
    for k, (size, m) in enumerate(zip(sizes, share), start=len(shell) + 1):
        lo = np.r_[rng.uniform(0, ROOM[:2] - size[:2]), 0.0]
        pts = surface_points(rng, lo, lo + size, m, [(2, 1), (0, 0), (0, 1), (1, 0), (1, 1)])
        parts.append(pts)
        inst.append(np.full(len(pts), k))
        sem.append(np.full(len(pts), rng.integers(3, classes)))
    return np.concatenate(parts), np.concatenate(inst).astype(np.int32), np.concatenate(sem).astype(np.int32)


def predictions(rng: np.random.Generator, indices: np.ndarray, gt: np.ndarray, sem: np.ndarray, classes: int,
                noise: float = 0.03) -> list[BlockPrediction]:
    """One prediction per sample row of ``indices (S, 4096)``: GT with shuffled local ids."""
    out = []
    for idx in indices:
        g = gt[idx]
        objects, local = np.unique(g, return_inverse=True)
        perm = rng.permutation(len(objects)) + 1
        local = perm[local].astype(np.int32)
        noisy = rng.random(len(idx)) < noise
        local[noisy] = rng.integers(0, len(objects) + 1, noisy.sum())
        cls = np.empty(len(objects), np.int32)
        cls[perm - 1] = sem[idx][np.unique(g, return_index=True)[1]]
        label = np.where(noisy, rng.integers(0, classes, len(idx)), sem[idx])
        prob = np.full((len(idx), classes), 0.2 / classes, np.float32)
        prob[np.arange(len(idx)), label] += 0.8
        out.append(BlockPrediction(idx, local, prob, rng.uniform(0.3, 1.0, len(objects)).astype(np.float32), cls))
    return out


def recovered(gt: np.ndarray, pred: np.ndarray, iou: float = 0.5) -> float:
    """Share of GT instances matched by a predicted instance with IoU >= ``iou``."""
    pairs, inter = np.unique(np.c_[gt, pred][pred > 0], axis=0, return_counts=True)
    size_g = np.bincount(gt)
    size_p = np.bincount(pred)
    ious = inter / (size_g[pairs[:, 0]] + size_p[pairs[:, 1]] - inter)
    hit = np.zeros(len(size_g), bool)
    hit[pairs[ious >= iou, 0]] = True
    return float(hit[np.unique(gt)].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--objects", type=int, default=60)
    ap.add_argument("--classes", type=int, default=13)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    xyz, gt, sem = room(rng, args.points, args.objects, args.classes)
    tiling = tile(Scan(xyz=xyz), BlockConfig(num_points=4096))
    blocks = predictions(rng, tiling.indices, gt, sem, args.classes)
    making = time.perf_counter() - t0
    best = np.inf
    for _ in range(args.repeat):
        t = time.perf_counter()
        seg = merge_blocks(xyz, blocks, args.classes)
        best = min(best, time.perf_counter() - t)
    windows = len(np.unique(tiling.window))
    print("| points | GT instances | windows | samples | merge (s) | making data (s) | found ids | GT recovered at IoU 0.5 / 0.9 |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| {len(xyz):,} | {len(np.unique(gt))} | {windows} | {len(blocks)} | {best:.3f} | {making:.1f} | "
          f"{len(seg.instances)} | {recovered(gt, seg.instance):.3f} / {recovered(gt, seg.instance, 0.9):.3f} |")


if __name__ == "__main__":
    main()
