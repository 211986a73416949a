"""Sampling and neighbour indices of a block, computed once outside autograd with compiled tools.

Farthest-point sampling uses Open3D's (legacy) ``farthest_point_down_sample``; ball query, 3-NN and
the cube-centre kNN use pykdtree's k-d tree (C, OpenMP): on two threads about 15 % faster than
Open3D's core ``NearestNeighborSearch`` for a whole block, on one thread 7 % slower
(``bench/neighbour_search_ab.py``; docs/BENCHMARKS.md). The
network only gathers with the index tensors made here, so it stays plain tensor math. A naive
pure-torch version of every search lives in :mod:`icm3d_cli.model.reference` for tests and the
benchmark only.

Conventions (N = points of the block, B = blocks in a batch, all indices are *per block*, 0-based):

- ``ball_query``: the ``k`` nearest points within ``radius`` of each centre, nearest first; slots
  beyond the points found repeat the nearest one (the usual PointNet++ padding, which leaves the
  max-pool unchanged).
- ``three_nn``: the 3 nearest coarse points of every dense point and inverse-distance weights
  ``1/(d + 1e-8)`` normalised to sum to 1 (fewer than 3 coarse points: extra slots get weight 0).
- ``cube_knn``: the ``k`` nearest block points of every cube centre (flat cube order); the embed
  baseline has no cube score head and gets an empty ``(0, k)`` table, and so does
  ``compute_neighbourhoods(..., cubes=False)``: inference whose decoder never reads the cube
  scores (``candidates = "votes"``) skips the search, the costliest of a block's, and the score
  head with it.

Padded blocks (``compute_neighbourhoods(..., rows=N)``): a sparse window of ``n < N`` points is
padded to ``N`` rows by repeating its points cyclically (row ``j`` = point ``j % n``; see
:mod:`icm3d_cli.data.blocks`). Every result on the padded rows can be had from the ``n``
distinct points alone, with each point standing for its :func:`row_multiplicity` copies: FPS
picks distinct points first (copies are at distance 0), a max-pool only sees *which* points
fill its ``k`` slots, a mean pool sees each of them as often as its copies fill the slots, and
the copies' per-point outputs equal their original's. Searching ``ceil(k / min multiplicity)``
distinct neighbours and expanding them by multiplicity thus gives the padded block's groups and
cube pools exactly, while the network and the decoder work on ``n`` rows instead of ``N`` (and a
set-abstraction level on ``ceil(k / min multiplicity)`` group slots instead of ``k``). The
same holds one level up: a level asking for more centres than there are points below (1024 of a
600-point window) is those points cycled, so it too is kept as its distinct centres, and the
3-NN interpolation from it counts each centre as often as its copies fill the 3 slots.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch
from pykdtree.kdtree import KDTree

from icm3d_cli.open3d_import import import_open3d

from .config import ModelConfig
from .grid import cube_centres, cube_grid

o3d = import_open3d()
# Open3D's default verbosity prints memory statistics at exit; icm3d reports its own errors.
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

_EPS = 1e-8


@dataclass(frozen=True)
class Neighbourhoods:
    """Index and weight tensors of ``B`` blocks (stack blocks with :func:`stack_neighbourhoods`).

    - ``xyz (B, N, 3)`` float32: block-local coordinates (level 0).
    - ``level_xyz[l] (B, S_{l+1}, 3)``: the sampled centres of set-abstraction level ``l``.
    - ``group_idx[l] (B, S_{l+1}, K_l)`` int64: ball-query neighbours of those centres, indices
      into level ``l`` points (level 0 = the block's points).
    - ``interp_idx[l] (B, S_l, 3)`` int64 and ``interp_weight[l] (B, S_l, 3)`` float32: the 3 nearest
      level ``l+1`` points of every level ``l`` point and their interpolation weights.
    - ``cube_idx (B, Ns^3, Kc)`` int64: the ``Kc`` nearest block points of every cube centre.
    - ``grid_min (B, 3)``, ``cube_size (B, 3)`` float32: the cube grid (see :mod:`.grid`).

    PointNet needs none of the level tuples; they are empty for it.
    """

    xyz: torch.Tensor
    level_xyz: tuple[torch.Tensor, ...]
    group_idx: tuple[torch.Tensor, ...]
    interp_idx: tuple[torch.Tensor, ...]
    interp_weight: tuple[torch.Tensor, ...]
    cube_idx: torch.Tensor
    grid_min: torch.Tensor
    cube_size: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.xyz.shape[0])

    def to(self, device: torch.device | str) -> Neighbourhoods:
        return _map(self, lambda t: t.to(device))

    def cast(self, dtype: torch.dtype) -> Neighbourhoods:
        """Floating-point tensors (coordinates, weights) in ``dtype``; index tensors unchanged."""
        return _map(self, lambda t: t.to(dtype) if t.is_floating_point() else t)

    def tensors(self) -> tuple[torch.Tensor, ...]:
        """Flat tuple for tracing/export: ``xyz, *level_xyz, *group_idx, *interp_idx, *interp_weight,
        cube_idx, grid_min, cube_size`` (rebuild with :meth:`from_tensors`)."""
        return (self.xyz, *self.level_xyz, *self.group_idx, *self.interp_idx, *self.interp_weight,
                self.cube_idx, self.grid_min, self.cube_size)

    @staticmethod
    def from_tensors(levels: int, tensors: tuple[torch.Tensor, ...]) -> Neighbourhoods:
        """Inverse of :meth:`tensors` for a backbone with ``levels`` set-abstraction levels."""
        t = list(tensors)
        if len(t) != 4 + 4 * levels:
            raise ValueError(f"expected {4 + 4 * levels} tensors for {levels} levels, got {len(t)}")
        cut = [1 + levels * i for i in range(5)]
        return Neighbourhoods(
            xyz=t[0],
            level_xyz=tuple(t[cut[0] : cut[1]]),
            group_idx=tuple(t[cut[1] : cut[2]]),
            interp_idx=tuple(t[cut[2] : cut[3]]),
            interp_weight=tuple(t[cut[3] : cut[4]]),
            cube_idx=t[cut[4]],
            grid_min=t[cut[4] + 1],
            cube_size=t[cut[4] + 2],
        )

    def select(self, i: int) -> Neighbourhoods:
        """Block ``i`` alone (batch of one)."""
        return _map(self, lambda t: t[i : i + 1])


def _map(nb: Neighbourhoods, fn) -> Neighbourhoods:
    changes = {}
    for f in fields(nb):
        value = getattr(nb, f.name)
        changes[f.name] = tuple(fn(t) for t in value) if isinstance(value, tuple) else fn(value)
    return replace(nb, **changes)


def stack_neighbourhoods(items: list[Neighbourhoods]) -> Neighbourhoods:
    """Concatenate batches along the batch axis (all blocks must have the same point count)."""
    first = items[0]
    changes = {}
    for f in fields(first):
        values = [getattr(nb, f.name) for nb in items]
        if isinstance(values[0], tuple):
            changes[f.name] = tuple(torch.cat(level, dim=0) for level in zip(*values))
        else:
            changes[f.name] = torch.cat(values, dim=0)
    return replace(first, **changes)


# --------------------------------------------------------------------------------------------
# single searches (numpy in, numpy out)


def farthest_point_sample(xyz: np.ndarray, num: int) -> np.ndarray:
    """Indices ``(num,)`` int64 of a farthest-point sample of ``xyz (N, 3)`` that starts at point 0.

    The set is the classic greedy FPS; its order is ascending index (Open3D returns the selection
    sorted), which is irrelevant to the network. ``num >= N`` returns every point, repeated
    cyclically up to ``num``.
    """
    n = len(xyz)
    if num >= n:
        return np.resize(np.arange(n, dtype=np.int64), num)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(xyz, dtype=np.float64)))
    # carry the point index through the down-sampling in the colour channel (exact in float64)
    ids = np.arange(n, dtype=np.float64)
    cloud.colors = o3d.utility.Vector3dVector(np.repeat(ids[:, None] / n, 3, axis=1))
    picked = cloud.farthest_point_down_sample(num)
    idx = np.rint(np.asarray(picked.colors)[:, 0] * n).astype(np.int64)
    if len(idx) < num:  # fewer distinct points than asked (padded blocks repeat points)
        idx = np.resize(idx, num)
    return idx


def _tree(points: np.ndarray) -> KDTree:
    return KDTree(np.ascontiguousarray(points, dtype=np.float32))


def _query(tree: KDTree, queries: np.ndarray, k: int, radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(idx (Q, k) int64, squared distances (Q, k) float32)`` of the ``k`` nearest tree points of
    each query, nearest first; with ``radius``, slots beyond it hold index ``tree.n``."""
    d2, idx = tree.query(np.ascontiguousarray(queries, dtype=np.float32), k=k, sqr_dists=True,
                         distance_upper_bound=None if radius is None else float(radius))
    return idx.astype(np.int64).reshape(len(queries), k), d2.reshape(len(queries), k)


def row_multiplicity(distinct: int, rows: int) -> np.ndarray:
    """``(distinct,)`` int64: how many of ``rows >= distinct`` cyclically padded rows (row ``j``
    repeats point ``j % distinct``) each distinct point fills."""
    if not 0 < distinct <= rows:
        raise ValueError(f"need 0 < distinct <= rows, got {distinct} and {rows}")
    base, extra = divmod(rows, distinct)
    return np.full(distinct, base, np.int64) + (np.arange(distinct) < extra)


def _slots(idx: np.ndarray, missing: np.ndarray, multiplicity: np.ndarray, k: int) -> np.ndarray:
    """How many of ``k`` slots each neighbour (columns of ``idx``, nearest first) fills when every
    point comes as ``multiplicity`` copies; 0 for missing ones."""
    copies = np.where(missing, 0, multiplicity[np.where(missing, 0, idx)])
    before = np.cumsum(copies, axis=1) - copies
    return np.clip(k - before, 0, copies)


def _distinct_k(k: int, n: int, multiplicity: np.ndarray | None) -> int:
    """Distinct neighbours to search so that their copies fill ``k`` slots."""
    if multiplicity is None:
        return min(k, n)
    return min(-(-k // int(multiplicity.min())), n)


def ball_query(points: np.ndarray, centres: np.ndarray, radius: float, k: int, tree: KDTree | None = None,
               multiplicity: np.ndarray | None = None) -> np.ndarray:
    """``(S, k)`` int64: the ``k`` nearest ``points`` within ``radius`` of each centre, padded with the
    nearest (a centre with no point in range gets its nearest point, whatever the distance).
    With ``multiplicity``, point ``i`` stands for that many copies (a padded block, see the module
    docstring): the result holds the distinct points among the ``k`` nearest copies, in only
    as many columns as they can fill (``ceil(k / min multiplicity)``; a max-pool over the row
    sees the same set, on fewer gathered rows)."""
    tree = tree or _tree(points)
    kk = _distinct_k(k, len(points), multiplicity)
    idx, _ = _query(tree, centres, kk, radius)
    missing = idx >= len(points)
    if missing[:, 0].any():
        empty = np.flatnonzero(missing[:, 0])
        idx[empty, 0] = _query(tree, centres[empty], 1)[0][:, 0]
        missing[empty, 0] = False
    if multiplicity is not None:
        missing |= _slots(idx, missing, multiplicity, k) == 0
    if missing.any():
        idx = np.where(missing, idx[:, :1], idx)
    if kk < k and multiplicity is None:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], k - kk, axis=1)], axis=1)
    return idx


def three_nn(dense: np.ndarray, coarse: np.ndarray, tree: KDTree | None = None,
             multiplicity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(idx (M, 3) int64, weight (M, 3) float32)``: 3 nearest ``coarse`` points of each ``dense``
    one. With ``multiplicity`` (coarse points standing for that many copies), the 3 nearest
    copies: a point whose copies fill two slots appears twice, with its weight in each."""
    k = min(3, len(coarse) if multiplicity is None else int(multiplicity.sum()))
    tree = tree or _tree(coarse)
    if multiplicity is None:
        idx, d2 = _query(tree, dense, k)
    else:
        near, near_d2 = _query(tree, dense, _distinct_k(k, len(coarse), multiplicity))
        fill = _slots(near, np.zeros(near.shape, bool), multiplicity, k).reshape(-1)
        idx = np.repeat(near.reshape(-1), fill).reshape(len(dense), k)
        d2 = np.repeat(near_d2.reshape(-1), fill).reshape(len(dense), k)
    recip = 1.0 / (np.sqrt(np.maximum(d2.astype(np.float64), 0.0)) + _EPS)
    weight = (recip / recip.sum(axis=1, keepdims=True)).astype(np.float32)
    if k < 3:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], 3 - k, axis=1)], axis=1)
        weight = np.concatenate([weight, np.zeros((len(dense), 3 - k), np.float32)], axis=1)
    return idx, weight


def knn(points: np.ndarray, queries: np.ndarray, k: int, tree: KDTree | None = None,
        multiplicity: np.ndarray | None = None) -> np.ndarray:
    """``(Q, k)`` int64: the ``k`` nearest ``points`` of every query, nearest first (``k > N``: the
    ``N`` found, repeated cyclically). With ``multiplicity`` (a padded block, see the module
    docstring), the ``k`` nearest *copies*: each distinct point as often as its copies fill the
    ``k`` slots, so a mean over the row equals the padded block's."""
    if multiplicity is not None and int(multiplicity.sum()) < k:  # fewer rows than k: do it on the rows
        rows = np.repeat(np.arange(len(points)), multiplicity)
        return rows[knn(points[rows], queries, k)]
    kk = _distinct_k(k, len(points), multiplicity)
    tree = tree or _tree(points)
    idx, _ = _query(tree, queries, kk)
    if multiplicity is not None:
        fill = _slots(idx, np.zeros(idx.shape, bool), multiplicity, k)
        return np.repeat(idx.reshape(-1), fill.reshape(-1)).reshape(len(queries), k)
    if kk < k:
        idx = idx[:, np.resize(np.arange(kk), k)]
    return idx


# --------------------------------------------------------------------------------------------
# a whole block


def cube_neighbours(xyz: np.ndarray, config: ModelConfig, tree: KDTree | None = None,
                    multiplicity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(cube_idx (Ns^3, Kc), grid_min (3,), cube_size (3,))`` of a block."""
    grid_min, cube_size = cube_grid(xyz, config.num_cubes)
    idx = knn(xyz, cube_centres(grid_min, cube_size, config.num_cubes), config.cube_neighbours, tree, multiplicity)
    return idx, grid_min, cube_size


def compute_neighbourhoods(xyz: np.ndarray, config: ModelConfig, rows: int | None = None,
                           cubes: bool = True) -> Neighbourhoods:
    """Every index tensor the network of ``config`` needs for one block ``xyz (N, 3)`` (batch of 1).

    ``cubes=False``: no cube-centre kNN (an empty ``(0, Kc)`` table; the network then skips its
    cube score head), for a decoder that does not read cube scores.

    ``rows > N``: ``xyz`` are the distinct points of a block padded to ``rows`` rows; the result
    (on ``N`` rows) is the padded block's, exactly (module docstring). A set-abstraction level
    that asks for more centres than the level below has points (the padded block would cycle
    them) is likewise kept as its distinct centres with multiplicities."""
    xyz = np.ascontiguousarray(xyz, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise ValueError(f"xyz must be a non-empty (N, 3) array, got {xyz.shape}")
    copies = row_multiplicity(len(xyz), rows) if rows is not None and rows > len(xyz) else None
    level_xyz: list[np.ndarray] = []
    group_idx: list[np.ndarray] = []
    interp_idx: list[np.ndarray] = []
    interp_weight: list[np.ndarray] = []
    tree0 = _tree(xyz)
    if config.backbone == "pointnet2":
        spec = config.pointnet2
        prev, prev_tree, prev_copies = xyz, tree0, copies
        for num, radius, k in zip(spec.npoints, spec.radii, spec.nsamples):
            picked = farthest_point_sample(prev, num)  # copies never win a farthest-point pick
            centre_copies = None
            if copies is not None and num > len(prev):
                # more centres than points: every point, cycled (a padded level) -> its distinct rows
                picked, centre_copies = picked[: len(prev)], row_multiplicity(len(prev), num)
            centres = prev[picked]
            group_idx.append(ball_query(prev, centres, radius, k, prev_tree, prev_copies))
            centre_tree = _tree(centres)
            i3, w3 = three_nn(prev, centres, centre_tree, centre_copies)
            interp_idx.append(i3)
            interp_weight.append(w3)
            level_xyz.append(centres)
            prev, prev_tree, prev_copies = centres, centre_tree, centre_copies
    if config.paradigm == "embed" or not cubes:  # no cube scores wanted: an empty (0, Kc) table
        grid_min, cube_size = cube_grid(xyz, config.num_cubes)
        cube_idx = np.zeros((0, config.cube_neighbours), np.int64)
    else:
        cube_idx, grid_min, cube_size = cube_neighbours(xyz, config, tree0, copies)

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a))[None]

    return Neighbourhoods(
        xyz=t(xyz),
        level_xyz=tuple(t(a) for a in level_xyz),
        group_idx=tuple(t(a) for a in group_idx),
        interp_idx=tuple(t(a) for a in interp_idx),
        interp_weight=tuple(t(a) for a in interp_weight),
        cube_idx=t(cube_idx),
        grid_min=t(grid_min),
        cube_size=t(cube_size),
    )


def compute_batch(blocks: list[np.ndarray], config: ModelConfig, cubes: bool = True) -> Neighbourhoods:
    """:func:`compute_neighbourhoods` of several blocks of equal size, stacked."""
    return stack_neighbourhoods([compute_neighbourhoods(b, config, cubes=cubes) for b in blocks])
