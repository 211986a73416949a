"""Mean-shift clustering of per-point embeddings: the grouping step of the embed-and-cluster
baseline (ASIS-style), which ICM-3D's direct decoding replaces. Pure numpy + scipy.

Flat kernel of radius ``bandwidth``, as scikit-learn's ``MeanShift(bin_seeding=True)`` (the one
ASIS calls), with one change to the seeds: scikit-learn seeds at the *centres* of the occupied
bins of a grid of side ``bandwidth``, which in 5 dimensions can lie more than ``bandwidth`` from
every point of the bin (up to ``sqrt(E)/2`` bin sides), so a tight cluster near a bin corner loses
its seed and is swallowed by a neighbour; here each occupied bin seeds at the mean of its points,
and a seed with no point in reach starts from its nearest point. Each seed moves to the mean of the points within ``bandwidth`` until it shifts less than
``1e-3 * bandwidth`` (at most ``max_iter`` times); converged modes are ranked by how many points
they hold, and a mode within ``bandwidth`` of a better one is dropped; every point joins its
nearest mode.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def bin_seeds(x: np.ndarray, bandwidth: float) -> np.ndarray:
    """The mean of the points of every occupied grid bin (side ``bandwidth``), bins in sorted order."""
    _, inverse = np.unique(np.round(x / bandwidth).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse).astype(np.float64)
    return np.stack([np.bincount(inverse, weights=x[:, d]) for d in range(x.shape[1])], axis=1) / counts[:, None]


def mean_shift(x: np.ndarray, bandwidth: float, max_iter: int = 300, seeds: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(labels (N,) int64 0..M-1, modes (M, E))`` of points ``x (N, E)``."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return np.zeros(0, np.int64), np.zeros((0, x.shape[1] if x.ndim == 2 else 0))
    tree = cKDTree(x)
    modes = bin_seeds(x, bandwidth) if seeds is None else np.array(seeds, dtype=np.float64)  # a copy: moved in place
    far = tree.query(modes, k=1)[0] > bandwidth
    if far.any():  # start from the nearest point instead, so every seed has a point in reach
        modes[far] = x[tree.query(modes[far], k=1)[1]]
    sizes = np.zeros(len(modes), np.int64)
    active = np.ones(len(modes), dtype=bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        for i, nbrs in zip(idx, tree.query_ball_point(modes[idx], bandwidth)):
            if not nbrs:  # cannot happen (a mean of points in reach has one in reach); rounding guard
                active[i] = False
                continue
            new = x[nbrs].mean(axis=0)
            sizes[i] = len(nbrs)
            if np.linalg.norm(new - modes[i]) < 1e-3 * bandwidth:
                active[i] = False
            modes[i] = new
    held = sizes > 0
    modes, sizes = modes[held], sizes[held]
    order = np.argsort(-sizes, kind="stable")
    modes = modes[order]
    keep = np.ones(len(modes), dtype=bool)
    mode_tree = cKDTree(modes)
    for i in range(len(modes)):
        if keep[i]:
            close = np.asarray(mode_tree.query_ball_point(modes[i], bandwidth))
            keep[close[close > i]] = False
    modes = modes[keep]
    _, labels = cKDTree(modes).query(x, k=1)
    return labels.astype(np.int64), modes
