"""The cube grid of a block (numpy, no torch).

``Ns`` cubes per axis span the axis-aligned bounds of the block's own points: ``grid_min`` is the
per-axis minimum of the block's xyz, ``cube_size = (max - min) / Ns`` (at least ``MIN_CUBE`` so a
flat block still has a grid). Cube ``(a, b, c)`` covers ``[min + a*size, min + (a+1)*size)`` per axis
(the maximum point falls in the last cube) and has the flat index ``a*Ns^2 + b*Ns + c``.

Why the points' bounds and not a fixed block box: blocks are cut as 1 m columns of full height, so a
fixed box would need the room height in advance and would waste most cubes on empty space above
short blocks and at the edges of the scan; the points' bounds adapt to every block and are known at
inference time without extra metadata. Targets, cube-centre neighbourhoods and the decoder all call
these functions, so they cannot disagree.
"""

from __future__ import annotations

import numpy as np

MIN_CUBE = 1e-4


def cube_grid(xyz: np.ndarray, num_cubes: int) -> tuple[np.ndarray, np.ndarray]:
    """``(grid_min (3,), cube_size (3,))`` float32 of the grid over ``xyz (N, 3)``."""
    lo = xyz.min(axis=0).astype(np.float32)
    hi = xyz.max(axis=0).astype(np.float32)
    size = np.maximum((hi - lo) / np.float32(num_cubes), np.float32(MIN_CUBE)).astype(np.float32)
    return lo, size


def cube_index(points: np.ndarray, grid_min: np.ndarray, cube_size: np.ndarray, num_cubes: int) -> np.ndarray:
    """Per-axis cube index ``(M, 3)`` int64 of ``points (M, 3)``, clipped to ``[0, Ns-1]``."""
    idx = np.floor((points - grid_min) / cube_size).astype(np.int64)
    return np.clip(idx, 0, num_cubes - 1)


def cube_centres(grid_min: np.ndarray, cube_size: np.ndarray, num_cubes: int) -> np.ndarray:
    """Centres ``(Ns^3, 3)`` float32 in flat-index order (x slowest, z fastest)."""
    steps = (np.arange(num_cubes, dtype=np.float32) + 0.5)
    a, b, c = np.meshgrid(steps, steps, steps, indexing="ij")
    unit = np.stack([a.ravel(), b.ravel(), c.ravel()], axis=1)
    return (grid_min + unit * cube_size).astype(np.float32)


def normalised_cube_coords(num_cubes: int) -> np.ndarray:
    """Cube centres in grid units mapped to ``[-1, 1]``: ``(Ns^3, 3)`` float32, flat-index order."""
    steps = (np.arange(num_cubes, dtype=np.float32) + 0.5) / num_cubes * 2.0 - 1.0
    a, b, c = np.meshgrid(steps, steps, steps, indexing="ij")
    return np.stack([a.ravel(), b.ravel(), c.ravel()], axis=1).astype(np.float32)


def flat_index(abc: np.ndarray, num_cubes: int) -> np.ndarray:
    """Flat cube index of per-axis indices ``(..., 3)``."""
    return (abc[..., 0] * num_cubes + abc[..., 1]) * num_cubes + abc[..., 2]
