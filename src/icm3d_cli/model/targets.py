"""Training targets of one labelled block (the categories of ICM-3D, with centre sampling).

For instance ``k`` with points ``P_k``: centroid ``c = mean(P_k)``, bounding box ``[lo, hi]``. Its
*centre region* is the box of size ``centre_sampling * (hi - lo)`` centred at the centroid (SOLO's
centre sampling, which the paper follows, with factor 0.2); along every axis the cubes whose
interval the region touches are positive, and the centroid's own cube always is. The positive cubes
of an instance are therefore a box of cubes ``[cube_lo_k, cube_hi_k]`` (inclusive, per axis), which
is why the project targets (per-axis ranges) and the flatten targets (the product of those ranges)
describe the same set. With ``target_min_rows`` > 0, instances with fewer rows in the block are
not targets at all (slivers cut by the border: the block cannot show where their centroid is).

Layouts (N points, K instances, Ns cubes per axis, P positive flat cubes):

- ``proj (N, 3, Ns)`` float32: ``proj[i, ax, a] = 1`` iff ``a`` is in the range of point i's
  instance along ``ax``; all zero for points without instance (label ``<= 0``).
- ``axis_positive (3, Ns)`` bool: the columns positive for some instance, per axis.
- ``flat_cols (P,)`` int64 (sorted) and ``flat_col_targets (N, P)`` float32: the positive flat
  columns and their per-point targets; ``flat (N, Ns^3)`` only when asked (``with_flatten``).
- ``score (Ns^3,)`` float32: 1 for every positive cube.
- ``semantic (N,)`` int64 (-1 = ignored), ``instance (N,)`` int64 (0 = none).
- ``offset (N, 3)`` float32: from each point to its instance's centroid (zero for points without
  instance); what the centroid head (``project_head = "centroid"``) regresses.
- per instance: ``instance_ids (K,)``, ``cube_lo / cube_hi (K, 3)`` int64, ``centroid (K, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .config import ModelConfig
from .grid import cube_grid, cube_index, flat_index


@dataclass
class BlockTargets:
    proj: torch.Tensor
    axis_positive: torch.Tensor
    flat_cols: torch.Tensor
    flat_col_targets: torch.Tensor
    score: torch.Tensor
    semantic: torch.Tensor
    instance: torch.Tensor
    offset: torch.Tensor
    instance_ids: np.ndarray
    cube_lo: np.ndarray
    cube_hi: np.ndarray
    centroid: np.ndarray
    flat: torch.Tensor | None = None

    @property
    def num_instances(self) -> int:
        return len(self.instance_ids)


def instance_cube_boxes(xyz: np.ndarray, instance: np.ndarray, num_cubes: int, centre_sampling: float,
                        grid: tuple[np.ndarray, np.ndarray] | None = None):
    """``(ids (K,), cube_lo (K, 3), cube_hi (K, 3), centroid (K, 3), inverse (N,))``; ``inverse[i]`` is
    the row of point i's instance or -1."""
    grid_min, cube_size = grid if grid is not None else cube_grid(xyz, num_cubes)
    labelled = instance > 0
    ids, inverse_l = np.unique(instance[labelled], return_inverse=True)
    k = len(ids)
    inverse = np.full(len(xyz), -1, dtype=np.int64)
    inverse[labelled] = inverse_l
    if k == 0:
        empty = np.zeros((0, 3), np.int64)
        return ids, empty, empty, np.zeros((0, 3), np.float32), inverse
    pts = xyz[labelled].astype(np.float64)
    counts = np.bincount(inverse_l, minlength=k).astype(np.float64)
    centroid = np.stack([np.bincount(inverse_l, weights=pts[:, ax], minlength=k) for ax in range(3)], 1) / counts[:, None]
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, inverse_l, pts)
    np.maximum.at(hi, inverse_l, pts)
    half = 0.5 * centre_sampling * (hi - lo)
    c_idx = cube_index(centroid, grid_min, cube_size, num_cubes)
    r_lo = np.minimum(cube_index(centroid - half, grid_min, cube_size, num_cubes), c_idx)
    r_hi = np.maximum(cube_index(centroid + half, grid_min, cube_size, num_cubes), c_idx)
    return ids, r_lo, r_hi, centroid.astype(np.float32), inverse


def drop_small_instances(instance: np.ndarray, min_rows: int) -> np.ndarray:
    """``instance`` with every instance of fewer than ``min_rows`` rows set to 0 (none)."""
    if min_rows <= 1:
        return instance
    ids, inverse, counts = np.unique(instance, return_inverse=True, return_counts=True)
    small = (counts < min_rows) & (ids > 0)
    return np.where(small[inverse.reshape(instance.shape)], 0, instance)


def build_targets(xyz: np.ndarray, instance: np.ndarray, semantic: np.ndarray, config: ModelConfig,
                  with_flatten: bool = False) -> BlockTargets:
    """Targets of a block: ``xyz (N, 3)`` block-local, ``instance (N,)`` (0 = none), ``semantic (N,)``.
    Instances under ``config.target_min_rows`` rows are not targets (``instance`` then reads 0 there)."""
    ns = config.num_cubes
    xyz = np.asarray(xyz, dtype=np.float32)
    instance = drop_small_instances(np.asarray(instance).astype(np.int64), config.target_min_rows)
    ids, lo, hi, centroid, inverse = instance_cube_boxes(xyz, instance, ns, config.centre_sampling)
    k = len(ids)
    steps = np.arange(ns)
    ranges = (steps[None, None, :] >= lo[:, :, None]) & (steps[None, None, :] <= hi[:, :, None])  # (K, 3, Ns)
    proj = np.zeros((len(xyz), 3, ns), np.float32)
    has = inverse >= 0
    proj[has] = ranges[inverse[has]]
    axis_positive = ranges.any(axis=0) if k else np.zeros((3, ns), bool)
    # positive flat cubes: union of the instances' cube boxes
    score = np.zeros(ns ** 3, np.float32)
    for i in range(k):
        a, b, c = (np.arange(lo[i, ax], hi[i, ax] + 1) for ax in range(3))
        grid = np.stack(np.meshgrid(a, b, c, indexing="ij"), -1).reshape(-1, 3)
        score[flat_index(grid, ns)] = 1.0
    flat_cols = np.flatnonzero(score).astype(np.int64)
    ca, cb, cc = flat_cols // (ns * ns), (flat_cols // ns) % ns, flat_cols % ns
    flat_col_targets = proj[:, 0, ca] * proj[:, 1, cb] * proj[:, 2, cc]
    offset = np.zeros((len(xyz), 3), np.float32)
    offset[has] = centroid[inverse[has]] - xyz[has]
    flat = None
    if with_flatten:
        flat = torch.from_numpy(np.einsum("na,nb,nc->nabc", proj[:, 0], proj[:, 1], proj[:, 2]).reshape(len(xyz), ns ** 3))
    return BlockTargets(
        proj=torch.from_numpy(proj),
        axis_positive=torch.from_numpy(axis_positive),
        flat_cols=torch.from_numpy(flat_cols),
        flat_col_targets=torch.from_numpy(np.ascontiguousarray(flat_col_targets)),
        score=torch.from_numpy(score),
        semantic=torch.from_numpy(np.asarray(semantic).astype(np.int64)),
        instance=torch.from_numpy(instance),
        offset=torch.from_numpy(offset),
        instance_ids=ids,
        cube_lo=lo,
        cube_hi=hi,
        centroid=centroid,
        flat=flat,
    )
