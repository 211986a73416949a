"""Small scenes, a column tiler and fake block predictions for the merge tests.

A scene is ``xyz (N, 3) float64`` with ground truth ``instance (N,)`` (0 = floor/none) and
``semantic (N,)`` classes (0 = floor). The tiler follows the product's recipe: 1 m x 1 m columns
with stride 0.5 m, a dense column split into samples of ``sample`` points, short samples padded by
repeating their own points. Predictions copy the ground truth of a sample with shuffled local ids
and a fraction of noisy rows.
"""

from __future__ import annotations

import numpy as np

from icm3d_cli.pipeline.merge import BlockPrediction


def box_surface(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, density: float) -> np.ndarray:
    """Points on the top and the four sides of a box, ``density`` per square metre."""
    size = hi - lo
    faces = [(2, 1), (0, 0), (0, 1), (1, 0), (1, 1)]  # (fixed axis, at lo or hi)
    out = []
    for axis, side in faces:
        other = [a for a in range(3) if a != axis]
        n = max(int(density * size[other[0]] * size[other[1]]), 3)
        pts = rng.uniform(lo, hi, (n, 3))
        pts[:, axis] = hi[axis] if side else lo[axis]
        out.append(pts)
    return np.concatenate(out)


def box_scene(rng: np.random.Generator, room: tuple[float, float] = (4.0, 3.0), boxes: int = 8,
              density: float = 1500.0, num_classes: int = 5, gap: float = 0.05,
              floor_instance: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A floor with axis-aligned boxes (0.3-1.2 m wide) standing on it, as a scanner sees them:
    points on the floor and on the boxes' tops and sides, ``density`` per square metre.

    Boxes are at least ``gap`` apart (``gap = 0`` lets them touch). The floor is class 0 and no
    instance, or the last instance with ``floor_instance``.
    """
    placed: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(boxes * 50):
        if len(placed) == boxes:
            break
        size = np.r_[rng.uniform(0.3, 1.2, 2), rng.uniform(0.3, 1.0)]
        lo = np.r_[rng.uniform(0, room[0] - size[0]), rng.uniform(0, room[1] - size[1]), 0.0]
        hi = lo + size
        if all((lo[:2] >= h[:2] + gap).any() or (hi[:2] <= l[:2] - gap).any() for l, h in placed):
            placed.append((lo, hi))
    floor_n = int(density * room[0] * room[1])
    floor = np.c_[rng.uniform(0, room[0], floor_n), rng.uniform(0, room[1], floor_n), rng.normal(0, 0.005, floor_n)]
    under = np.zeros(floor_n, bool)  # the scanner does not see the floor under a box
    for lo, hi in placed:
        under |= ((floor[:, :2] > lo[:2]) & (floor[:, :2] < hi[:2])).all(axis=1)
    parts, inst, sem = [floor[~under]], [np.zeros((~under).sum(), np.int32)], [np.zeros((~under).sum(), np.int32)]
    for k, (lo, hi) in enumerate(placed, start=1):
        pts = box_surface(rng, lo, hi, density)
        parts.append(pts)
        inst.append(np.full(len(pts), k, np.int32))
        sem.append(np.full(len(pts), rng.integers(1, num_classes), np.int32))
    instance = np.concatenate(inst)
    if floor_instance:
        instance[: len(parts[0])] = len(placed) + 1
    return np.concatenate(parts), instance, np.concatenate(sem)


def tile_columns(xyz: np.ndarray, rng: np.random.Generator, block: float = 1.0, stride: float = 0.5,
                 sample: int | None = None) -> list[np.ndarray]:
    """Point indices of every sample, columns in row-major order (x outer, y inner)."""
    lo = xyz[:, :2].min(axis=0)
    hi = xyz[:, :2].max(axis=0)
    counts = np.maximum(np.ceil((hi - lo - block) / stride), 0).astype(int) + 1
    out = []
    for ix in range(counts[0]):
        for iy in range(counts[1]):
            x0, y0 = lo + stride * np.array([ix, iy])
            # the last window of an axis also takes the points on the scan's far edge
            ex, ey = (1e-9 if ix == counts[0] - 1 else 0.0), (1e-9 if iy == counts[1] - 1 else 0.0)
            inside = np.flatnonzero((xyz[:, 0] >= x0) & (xyz[:, 0] < x0 + block + ex)
                                    & (xyz[:, 1] >= y0) & (xyz[:, 1] < y0 + block + ey))
            if len(inside) == 0:
                continue
            if sample is None:
                out.append(inside)
                continue
            inside = rng.permutation(inside)
            for chunk in np.array_split(inside, -(-len(inside) // sample)):
                pad = rng.choice(chunk, sample - len(chunk))
                out.append(np.r_[chunk, pad])
    return out


def predict(idx: np.ndarray, gt_instance: np.ndarray, gt_semantic: np.ndarray, num_classes: int,
            rng: np.random.Generator, noise: float = 0.03, probs: bool = True) -> BlockPrediction:
    """A fake decoded block: the ground truth of ``idx`` with shuffled local ids, ``noise`` of the
    rows given a random local id (or none) and a random class. Padding rows repeat their source."""
    uniq, inverse = np.unique(idx, return_inverse=True)
    gt = gt_instance[uniq]
    objects = np.unique(gt[gt > 0])
    local_of = np.zeros(int(gt_instance.max()) + 1, np.int32)
    local_of[objects] = rng.permutation(len(objects)) + 1
    local = local_of[gt]
    sem = gt_semantic[uniq].copy()
    noisy = rng.random(len(uniq)) < noise
    local[noisy] = rng.integers(0, len(objects) + 1, noisy.sum())
    sem[noisy] = rng.integers(0, num_classes, noisy.sum())
    k = len(objects)
    cls = np.zeros(k, np.int32)
    values, first_of = np.unique(gt, return_index=True)  # each object has one class
    cls[local_of[values[values > 0]] - 1] = gt_semantic[uniq][first_of[values > 0]]
    score = rng.uniform(0.3, 1.0, k).astype(np.float32)
    if probs:
        p = rng.dirichlet(np.full(num_classes, 0.3), len(uniq)).astype(np.float32) * 0.5
        p[np.arange(len(uniq)), sem] += 0.5
        semantic = p[inverse]
    else:
        semantic = sem[inverse]
    return BlockPrediction(idx, local[inverse], semantic, score, cls)
