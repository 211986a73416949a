"""Block merging: scan-wide instance ids from per-block predictions (pure numpy).

A scan is cut into overlapping blocks (1 m columns, stride 0.5 m; a dense column is split into
several samples, and padding repeats points inside a sample). Each block sample is decoded on its
own, so its instance ids are local. :func:`merge_blocks` joins them into one labelling of the scan,
following the BlockMerging of SGPN/ASIS/3D-BoNet, with a per-point vote at the end.

Rules (the naive reference in ``tests/pipeline/merge_reference.py`` follows the same list):

1. **Voxels.** Finite points fall into cubes of ``voxel_size``, keyed from the minimum corner of the
   finite points in float64 (so georeferenced float64 input keeps its precision). Rows of a block
   whose point is not finite are ignored: non-finite points stay unlabelled (0 / -1 / 0).
2. **One row per point and block.** Within one block sample, only the *first* row of each point is
   read (padding repeats rows; repeats neither vote twice nor grow an instance).
3. **Semantics.** Each point sums the class probabilities (float32) of the blocks that predicted it
   (integer labels count as one-hot; -1 labels add nothing); its class is the argmax, ties to the
   lower class. Points that no block predicted, or whose sum is all zero, get -1.
4. **Block instances** with fewer than ``min_points`` distinct finite points are ignored.
5. **Voxels of a block instance.** In each block, a voxel belongs to the local id (0 = none
   included) holding most of the block's points in it, ties to the lower id (the decoder lists
   instances best first). A kept instance's voxel set ``V_j`` is the voxels it owns; a few noisy
   points inside another object's voxels thus neither count as overlap nor claim voxels. An
   instance owning no voxel is ignored.
6. **Blocks in input order.** The grid holds one scan id per voxel *and class* (0 = none), so a
   board on a wall or a cup on a table keeps its own trace where it shares voxels with another
   class. Each kept block instance ``j`` of class ``c_j`` counts, per scan id ``s``, the voxels
   of ``V_j`` whose class ``c_j`` entry is ``s``. The best ``s`` (most voxels, ties to the lower
   id) is adopted when ``count / |V_j| >= overlap_threshold``; otherwise ``j`` gets a new id.
   All instances of a block decide against the grid as it was before the block (so two instances
   of one block may adopt the same id); new ids go out in increasing local id. Then the empty
   class ``c_j`` entries of ``V_j`` take ``j``'s scan id. Since adoption needs the same class,
   every scan id has one class: the class of its block instances.
7. **Votes.** Every point of a kept block instance votes once for that instance's scan id, with
   the instance's point count as weight: an instance that saw the whole object outweighs a sliver
   cut off by the block border (near a scan's edge a point has only one or two blocks, and
   a plain majority would tie). A point takes the id of the largest summed weight; ties go to
   the id its voxel holds for the point's class (rule 3) if that is among the tied, else to the
   lowest (earliest) id. Points with no vote get 0 (their blocks saw no instance there).
8. **Small ids.** Ids that win fewer than ``scan_min_points`` points (``min_points`` unless given)
   lose all their votes and the votes are counted again (one more pass suffices: the other ids
   only gain points from it).
9. **Output.** Ids are renumbered 1..K by their first point in scan order (so numbering does not
   depend on the order of the blocks; the grouping itself may, as in SGPN). An instance's score
   is the mean score of its block instances weighted by their point counts; a point's score is its
   instance's score (0 without one); ``num_points`` counts the points that ended in it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..scan import InstanceInfo, Segmentation

DEFAULT_VOXEL_SIZE = 0.05
DEFAULT_OVERLAP_THRESHOLD = 0.2
DEFAULT_MIN_POINTS = 10
_DENSE_CELLS_PER_POINT = 8  # keys are compacted with a lookup table while cells <= this x points
_DENSE_MIN_CELLS = 1 << 16
_UNSET = np.iinfo(np.int64).max


class DecodedInstance(Protocol):
    """What :meth:`BlockPrediction.from_instances` reads (``model.decode.BlockInstance`` fits)."""

    points: np.ndarray
    class_id: int
    score: float


@dataclass(frozen=True)
class BlockPrediction:
    """The decoded prediction of one block sample (M rows, K instances).

    ``point_index (M,)`` int: indices into the scan's points; may repeat (padding).
    ``instance (M,)`` int: block-local instance id, 0 = none, ``k`` = instance k (1..K).
    ``semantic (M, C)`` float class probabilities, or ``(M,)`` int class labels (-1 = none).
    ``instance_score (K,)`` float and ``instance_class (K,)`` int: of block instance k+1.
    """

    point_index: np.ndarray
    instance: np.ndarray
    semantic: np.ndarray
    instance_score: np.ndarray
    instance_class: np.ndarray

    def __post_init__(self) -> None:
        m = len(self.point_index)
        if self.point_index.ndim != 1 or self.instance.shape != (m,):
            raise ValueError("point_index and instance must be (M,) arrays of one length")
        if self.semantic.ndim not in (1, 2) or len(self.semantic) != m:
            raise ValueError(f"semantic must be (M,) or (M, C) with M = {m}, got {self.semantic.shape}")
        k = len(self.instance_score)
        if self.instance_score.ndim != 1 or self.instance_class.shape != (k,):
            raise ValueError("instance_score and instance_class must be (K,) arrays of one length")
        if m and (self.instance.min() < 0 or self.instance.max() > k):
            raise ValueError(f"instance ids must lie in 0..{k}")
        if not np.isfinite(self.instance_score).all():
            raise ValueError("instance scores must be finite")

    @property
    def num_instances(self) -> int:
        return len(self.instance_score)

    @classmethod
    def from_instances(cls, point_index: np.ndarray, instances: Sequence[DecodedInstance],
                       semantic: np.ndarray) -> "BlockPrediction":
        """From decoded instances whose ``points`` index the rows of ``point_index`` (a point in
        two instances goes to the later one; the decoder never does that)."""
        label = np.zeros(len(point_index), np.int32)
        for k, inst in enumerate(instances, start=1):
            label[inst.points] = k
        return cls(np.asarray(point_index), label, np.asarray(semantic),
                   np.array([i.score for i in instances], np.float32),
                   np.array([i.class_id for i in instances], np.int32))


# --- voxels ----------------------------------------------------------------------------------


def voxel_ids(xyz: np.ndarray, voxel_size: float) -> tuple[np.ndarray, int]:
    """``(voxel (N,) int64, num_voxels)``: the voxel of each point, ids ``0 .. num_voxels - 1``
    in order of the cube's key, -1 for non-finite points.

    Cubes are ``floor((xyz - finite_min) / voxel_size)`` in float64, packed into one int64 key and
    compacted with a lookup table while the grid is small (at most 8 cells per point; fast), with
    ``np.unique`` otherwise. Either way two points share an id iff they share a cube.
    """
    if voxel_size <= 0 or not np.isfinite(voxel_size):
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    finite = np.isfinite(xyz).all(axis=1)
    out = np.full(len(xyz), -1, np.int64)
    if not finite.any():
        return out, 0
    pts = (xyz if finite.all() else xyz[finite]).astype(np.float64, copy=False)
    cells = (pts - pts.min(axis=0)) / voxel_size
    if cells.max() >= 2.0**52:
        raise ValueError("the scan is too large for this voxel size")
    idx = cells.astype(np.int64)  # truncation is floor here: cells >= 0
    dims = [int(d) + 1 for d in idx.max(axis=0)]
    total = dims[0] * dims[1] * dims[2]  # Python ints: no overflow
    if total <= max(_DENSE_CELLS_PER_POINT * len(idx), _DENSE_MIN_CELLS):
        keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
        occupied = np.zeros(total, bool)
        occupied[keys] = True
        used = np.flatnonzero(occupied)
        table = np.empty(total, np.int32 if len(used) < 2**31 else np.int64)
        table[used] = np.arange(len(used))
        out[finite] = table[keys]
        return out, len(used)
    if total < 2**63:
        keys = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
        uniq, inverse = np.unique(keys, return_inverse=True)
    else:
        uniq, inverse = np.unique(idx, axis=0, return_inverse=True)
    out[finite] = inverse.reshape(-1)
    return out, len(uniq)


# --- merging state ---------------------------------------------------------------------------


@dataclass
class _State:
    """Everything the block loop builds. Raw scan ids start at 1 in creation order."""

    voxel: np.ndarray  # (N,) int64 voxel of each point, -1 = non-finite
    finite: np.ndarray  # (N,) bool
    grid: np.ndarray  # (num_voxels * C,) int32 raw scan id at [voxel * C + class], 0 = none
    id_class: list[int]  # class of raw id s at [s]; [0] is a placeholder
    sem_sum: np.ndarray  # (N, C) float32 summed class probabilities
    covered: np.ndarray  # (N,) bool: some block predicted the point
    vote_points: list[np.ndarray]
    vote_ids: list[np.ndarray]
    vote_weights: list[np.ndarray]  # the point count of the voting block instance
    first_vote: np.ndarray  # (N,) int32 the id of each point's first vote, 0 = none yet
    disputed: np.ndarray  # (N,) bool: a later vote differed from the first
    point_scratch: np.ndarray  # (N,) int64, all _UNSET between blocks (first rows of a block)
    voxel_scratch: np.ndarray  # (num_voxels,) int64, all _UNSET between blocks (its voxels)
    contrib_ids: list[np.ndarray]  # per kept block instance: its raw id, score, point count
    contrib_score: list[np.ndarray]
    contrib_count: list[np.ndarray]

    @property
    def next_id(self) -> int:
        return len(self.id_class)


def _new_state(xyz: np.ndarray, num_classes: int, voxel_size: float) -> _State:
    voxel, num_voxels = voxel_ids(xyz, voxel_size)
    n = len(xyz)
    return _State(voxel=voxel, finite=voxel >= 0, grid=np.zeros(num_voxels * num_classes, np.int32),
                  id_class=[-1], sem_sum=np.zeros((n, num_classes), np.float32), covered=np.zeros(n, bool),
                  vote_points=[], vote_ids=[], vote_weights=[], first_vote=np.zeros(n, np.int32),
                  disputed=np.zeros(n, bool), point_scratch=np.full(n, _UNSET, np.int64),
                  voxel_scratch=np.full(num_voxels, _UNSET, np.int64), contrib_ids=[], contrib_score=[],
                  contrib_count=[])


def _first_occurrences(values: np.ndarray, scratch: np.ndarray) -> np.ndarray:
    """Mask of the first occurrence of each value (O(len), no sort). ``scratch`` is indexed by
    value, holds _UNSET everywhere, and is left that way."""
    rows = np.arange(len(values))
    np.minimum.at(scratch, values, rows)
    first = scratch[values] == rows
    scratch[values] = _UNSET
    return first


def _first_rows(block: BlockPrediction, state: _State) -> tuple[np.ndarray, np.ndarray | slice]:
    """``(points, rows)``: each finite point of the block once, in the order of the first row
    naming it, with that row (a slice when they are the leading rows, as the tiler makes them)."""
    pts = np.asarray(block.point_index, np.int64)
    if len(pts) and (pts.min() < 0 or pts.max() >= len(state.finite)):
        raise ValueError("point_index out of range of the scan's points")
    rows = np.flatnonzero(_first_occurrences(pts, state.point_scratch) & state.finite[pts])
    if len(rows) and rows[-1] == len(rows) - 1:  # rows are 0 .. n-1: views instead of copies
        return pts[: len(rows)], slice(0, len(rows))
    return pts[rows], rows


def _add_semantic(state: _State, points: np.ndarray, sem: np.ndarray) -> None:
    """Add one block's class probabilities (or one-hot labels) of distinct ``points``."""
    num_classes = state.sem_sum.shape[1]
    state.covered[points] = True
    if sem.ndim == 2:
        if sem.shape[1] != num_classes:
            raise ValueError(f"semantic has {sem.shape[1]} classes, expected {num_classes}")
        state.sem_sum[points] += sem.astype(np.float32, copy=False)  # points are distinct
        return
    labels = sem.astype(np.int64, copy=False)
    if len(labels) and labels.max() >= num_classes:
        raise ValueError(f"semantic labels must be < {num_classes}")
    ok = labels >= 0
    state.sem_sum[points[ok], labels[ok]] += np.float32(1.0)


def _overlaps(inst: np.ndarray, ids: np.ndarray, next_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distinct ``(instance, id)`` pairs of voxel labels with their voxel counts, each instance's
    pairs best first (most voxels, then lower id), and a mask of each instance's first pair."""
    keys, counts = np.unique(inst * next_id + ids, return_counts=True)
    inst, ids = keys // next_id, keys % next_id
    order = np.lexsort((ids, -counts, inst))
    inst, ids, counts = inst[order], ids[order], counts[order]
    return inst, ids, counts, np.r_[True, inst[1:] != inst[:-1]] if len(inst) else np.zeros(0, bool)


def _owned_voxels(voxel: np.ndarray, local: np.ndarray, k: int, scratch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(voxels, owner)``: every voxel of the block once, with the local id (0 = none) that holds
    most of the block's points in it, ties to the lower id. ``scratch`` as in _first_occurrences."""
    first = _first_occurrences(voxel, scratch)
    voxels = voxel[first]
    scratch[voxels] = np.arange(len(voxels))  # voxel -> its row in the count table
    table = np.bincount(scratch[voxel] * (k + 1) + local, minlength=len(voxels) * (k + 1))
    scratch[voxels] = _UNSET
    return voxels, table.reshape(len(voxels), k + 1).argmax(axis=1)  # argmax: first of the ties


def _merge_block(state: _State, block: BlockPrediction, overlap_threshold: float, min_points: int) -> None:
    """Rules 2-6 for one block: semantics, adopt-or-create ids, claim voxels, record votes."""
    points, rows = _first_rows(block, state)
    _add_semantic(state, points, np.asarray(block.semantic)[rows])
    k = block.num_instances
    local = np.asarray(block.instance, np.int64)[rows]
    counts = np.bincount(local, minlength=k + 1)
    kept = counts >= min_points
    kept[0] = False
    if not kept[1:].any():
        return
    vox, owner = _owned_voxels(state.voxel[points], local, k, state.voxel_scratch)
    sel = kept[owner]
    vox, owner = vox[sel], owner[sel]
    voxel_count = np.bincount(owner, minlength=k + 1)
    kept &= voxel_count > 0
    if not kept[1:].any():
        return
    inst_class = np.concatenate([[-1], np.asarray(block.instance_class, np.int64)])
    if inst_class[kept].min() < 0 or inst_class[kept].max() >= state.sem_sum.shape[1]:
        raise ValueError("instance_class out of range of the classes")

    # the grid entry of each owned voxel for its owner's class
    slot = vox * state.sem_sum.shape[1] + inst_class[owner]
    raw = state.grid[slot]
    taken = raw > 0
    pair_inst, pair_id, pair_count, best = _overlaps(owner[taken], raw[taken].astype(np.int64), state.next_id)
    adopt_pair = best & (pair_count / voxel_count[pair_inst] >= overlap_threshold)

    scan_id = np.zeros(k + 1, np.int64)
    scan_id[pair_inst[adopt_pair]] = pair_id[adopt_pair]
    new = np.flatnonzero(kept & (scan_id == 0))  # increasing local id
    scan_id[new] = state.next_id + np.arange(len(new))
    state.id_class.extend(int(c) for c in inst_class[new])
    state.grid[slot[~taken]] = scan_id[owner[~taken]]  # one owner per voxel: no contest

    sel = kept[local]
    _record_votes(state, points[sel], scan_id[local[sel]], counts[local[sel]])
    ids = np.flatnonzero(kept)
    state.contrib_ids.append(scan_id[ids])
    state.contrib_score.append(np.asarray(block.instance_score, np.float64)[ids - 1])
    state.contrib_count.append(counts[ids])


# --- votes and output ------------------------------------------------------------------------


def _record_votes(state: _State, points: np.ndarray, ids: np.ndarray, weights: np.ndarray) -> None:
    """Keep one block's votes (distinct points) and flag points whose votes disagree, so that the
    final count only needs to look at the disputed ones."""
    state.vote_points.append(points.astype(np.int32 if len(state.finite) < 2**31 else np.int64))
    state.vote_ids.append(ids.astype(np.int32))
    state.vote_weights.append(weights.astype(np.int32))
    before = state.first_vote[points]
    state.disputed[points[(before > 0) & (before != ids)]] = True
    fresh = before == 0
    state.first_vote[points[fresh]] = ids[fresh]


def resolve_votes(points: np.ndarray, ids: np.ndarray, weights: np.ndarray,
                  fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(point, id)`` for every distinct voted point: the id with the largest summed integer
    vote weight, ties to ``fallback[point]`` if tied, else to the lowest id. ``points``, ``ids``
    and ``weights`` are parallel vote arrays."""
    if len(points) == 0:
        return points, ids
    width = int(ids.max()) + 1
    keys, inverse = np.unique(points.astype(np.int64) * width + ids, return_inverse=True)
    total = np.bincount(inverse.reshape(-1), weights=weights, minlength=len(keys))  # exact: < 2**53
    p, s = keys // width, keys % width
    order = np.lexsort((s, s != fallback[p], -total, p))
    p, s = p[order], s[order]
    # the fallback wins only when tied for the most weight: it sorts after any heavier id
    first = np.r_[True, p[1:] != p[:-1]]
    return p[first], s[first]


def _semantic(state: _State) -> np.ndarray:
    """Rule 3: argmax of the summed probabilities, -1 where none."""
    best = state.sem_sum.argmax(axis=1)
    has = state.covered & (np.take_along_axis(state.sem_sum, best[:, None], axis=1)[:, 0] > 0)
    return np.where(has, best, -1).astype(np.int32)


def _final_ids(state: _State, semantic: np.ndarray, min_points: int) -> np.ndarray:
    """Rules 7-8: raw scan id of every point (0 = none). Undisputed points take their only id;
    votes are counted for the disputed ones, and again for points that voted for a small id."""
    winner = state.first_vote.astype(np.int64)
    if not state.vote_points:
        return winner
    points = np.concatenate(state.vote_points)
    ids = np.concatenate(state.vote_ids)
    weights = np.concatenate(state.vote_weights)
    fallback = np.zeros(len(state.voxel), np.int64)
    has = semantic >= 0
    fallback[has] = state.grid[state.voxel[has] * state.sem_sum.shape[1] + semantic[has]]
    sel = state.disputed[points]
    p, s = resolve_votes(points[sel], ids[sel], weights[sel], fallback)
    winner[p] = s
    small = np.bincount(winner, minlength=state.next_id) < min_points
    small[0] = False
    if small.any():
        affected = np.zeros(len(winner), bool)
        affected[points[small[ids]]] = True
        winner[affected] = 0
        sel = affected[points] & ~small[ids]
        p, s = resolve_votes(points[sel], ids[sel], weights[sel], fallback)
        winner[p] = s
    return winner


def _segmentation(state: _State, raw: np.ndarray, semantic: np.ndarray) -> Segmentation:
    """Rule 9: renumber by first point, scores, classes, the instance table."""
    present, first_point = np.unique(raw, return_index=True)
    first_point, present = first_point[present > 0], present[present > 0]
    present = present[np.argsort(first_point, kind="stable")]
    renumber = np.zeros(state.next_id, np.int64)
    renumber[present] = np.arange(1, len(present) + 1)
    instance = renumber[raw].astype(np.int32)

    score_of = np.zeros(state.next_id)
    if state.contrib_ids:
        cid = np.concatenate(state.contrib_ids)
        cnt = np.concatenate(state.contrib_count).astype(np.float64)
        num = np.bincount(cid, weights=np.concatenate(state.contrib_score) * cnt, minlength=state.next_id)
        den = np.bincount(cid, weights=cnt, minlength=state.next_id)
        score_of = num / np.maximum(den, 1.0)
    inst_score = np.zeros(len(present) + 1, np.float32)
    inst_score[1:] = score_of[present]
    sizes = np.bincount(instance, minlength=len(present) + 1)

    table = [InstanceInfo(id=i, class_id=state.id_class[s], score=float(inst_score[i]), num_points=int(sizes[i]))
             for i, s in enumerate(present.tolist(), start=1)]
    return Segmentation(instance=instance, semantic=semantic, score=inst_score[instance], instances=table)


def merge_blocks(xyz: np.ndarray, blocks: Iterable[BlockPrediction], num_classes: int,
                 voxel_size: float = DEFAULT_VOXEL_SIZE,
                 overlap_threshold: float = DEFAULT_OVERLAP_THRESHOLD,
                 min_points: int = DEFAULT_MIN_POINTS, scan_min_points: int | None = None) -> Segmentation:
    """One labelling of the scan ``xyz (N, 3)`` (any float dtype) from its blocks' predictions,
    read once in the given order (a generator is fine); see the module docstring for the rules
    (``min_points``: rule 4 and, unless ``scan_min_points`` is given, rule 8)."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must be (N, 3), got {xyz.shape}")
    if num_classes < 1:
        raise ValueError("num_classes must be at least 1")
    if not 0.0 < overlap_threshold <= 1.0:
        raise ValueError("overlap_threshold must lie in (0, 1]")
    min_points = max(int(min_points), 1)
    scan_min_points = min_points if scan_min_points is None else max(int(scan_min_points), 1)
    state = _new_state(xyz, num_classes, voxel_size)
    for block in blocks:
        _merge_block(state, block, overlap_threshold, min_points)
    semantic = _semantic(state)
    return _segmentation(state, _final_ids(state, semantic, scan_min_points), semantic)
