"""Block merging on hand-made blocks: each rule of icm3d_cli.pipeline.merge on its own."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.pipeline import merge as merge_mod
from icm3d_cli.pipeline.merge import BlockPrediction, merge_blocks, resolve_votes, voxel_ids

VS = 0.125  # voxel size of these tests (exact in binary): one point per voxel, in its low corner


def lattice(nx: int, ny: int = 2, nz: int = 1, x0: int = 0) -> np.ndarray:
    """One point in each of voxels ``x0 .. x0 + nx - 1`` by ``ny`` by ``nz``, x fastest (keys are
    taken from the minimum point, so with ``VS`` a power of two every point sits exactly in the
    low corner of its voxel)."""
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(x0, x0 + nx), indexing="ij")
    return (np.c_[x.ravel(), y.ravel(), z.ravel()] + 0.5) * VS


def block(points: np.ndarray, instance: np.ndarray, classes: list[int], scores: list[float] | None = None,
          semantic: np.ndarray | None = None) -> BlockPrediction:
    """A block over ``points`` with the given local ids; semantic labels default to the classes."""
    instance = np.asarray(instance, np.int32)
    cls = np.asarray(classes, np.int32)
    if semantic is None:
        semantic = np.where(instance > 0, cls[np.maximum(instance - 1, 0)], 0).astype(np.int32)
    scores = [0.9] * len(classes) if scores is None else scores
    return BlockPrediction(np.asarray(points, np.int64), instance, semantic, np.asarray(scores, np.float32), cls)


def merge(xyz: np.ndarray, blocks: list[BlockPrediction], **kw):
    kw.setdefault("voxel_size", VS)
    kw.setdefault("min_points", 4)
    return merge_blocks(xyz, blocks, num_classes=kw.pop("num_classes", 3), **kw)


def two_objects_in_two_blocks(overlap_columns: int, second_class: int = 1) -> tuple[np.ndarray, list[BlockPrediction]]:
    """Object A on voxel columns 0..9 (block 1, local id 2, beside a local id 1 elsewhere);
    block 2 predicts ``10`` columns from ``10 - overlap_columns`` as one instance (local id 1)."""
    xyz = np.r_[lattice(30), lattice(4, x0=40)]  # the 4-column bit is block 1's other instance
    col = np.r_[np.tile(np.arange(30), 2), np.tile(np.arange(40, 44), 2)]
    p1 = np.flatnonzero((col < 10) | (col >= 40))
    b1 = block(p1, np.where(col[p1] < 10, 2, 1), [2, 1])
    start = 10 - overlap_columns
    p2 = np.flatnonzero((col >= start) & (col < start + 10))
    b2 = block(p2, np.ones(len(p2)), [second_class])
    return xyz, [b1, b2]


def test_one_object_seen_by_two_blocks_with_different_local_ids_gets_one_id() -> None:
    xyz = lattice(20)
    col = np.tile(np.arange(20), 2)
    p1, p2 = np.flatnonzero(col < 14), np.flatnonzero(col >= 6)
    seg = merge(xyz, [block(p1, np.full(len(p1), 3), [0, 0, 1]), block(p2, np.full(len(p2), 1), [1])])
    assert np.all(seg.instance == 1)
    assert [(i.id, i.class_id, i.num_points) for i in seg.instances] == [(1, 1, 40)]
    assert np.all(seg.semantic == 1)


@pytest.mark.parametrize(("overlap_columns", "expected"), [(1, 3), (2, 3), (3, 2), (5, 2)])
def test_same_class_merges_only_from_the_overlap_threshold_on(overlap_columns: int, expected: int) -> None:
    # block 2's instance has 10 columns; overlap 1/10, 2/10 < 0.25 <= 3/10, 5/10
    xyz, blocks = two_objects_in_two_blocks(overlap_columns)
    seg = merge(xyz, blocks, overlap_threshold=0.25)
    assert len(seg.instances) == expected
    assert seg.instance.max() == expected


def test_overlap_exactly_at_the_threshold_adopts() -> None:
    xyz, blocks = two_objects_in_two_blocks(3)
    assert len(merge(xyz, blocks, overlap_threshold=0.3).instances) == 2
    assert len(merge(xyz, blocks, overlap_threshold=0.31).instances) == 3


@pytest.mark.parametrize("repeats", [1, 3])
def test_different_classes_in_the_same_voxels_stay_apart(repeats: int) -> None:
    # a board in a wall: both fill the same voxels with their own points; the board is seen by
    # ``repeats`` later blocks, which must find its own trace in the grid (one id, not three)
    wall, board = lattice(10, ny=3), lattice(10, ny=3) + [0.02, 0.02, 0.0]
    xyz = np.r_[wall, board]
    w, b = np.arange(30), np.arange(30, 60)
    for board_class, expected in ((2, [1, 2]), (1, [1])):
        blocks = [block(w, np.ones(30), [1])] + [block(b, np.ones(30), [board_class])] * repeats
        seg = merge(xyz, blocks)
        assert sorted(i.class_id for i in seg.instances) == expected
        assert (seg.instance > 0).all()


def test_touching_objects_of_different_classes_stay_apart() -> None:
    # a table (class 1) and a chair (class 2) touching: one voxel column holds points of both
    table, chair = lattice(8, ny=3), lattice(6, ny=3, x0=7) + [0.01, 0, 0]
    xyz = np.r_[table, chair]
    truth = np.r_[np.full(len(table), 1), np.full(len(chair), 2)]
    everything = np.arange(len(xyz))
    b1 = block(everything, truth, [1, 2])
    b2 = block(everything[::-1], 3 - truth[::-1], [2, 1])  # same objects, swapped local ids
    seg = merge(xyz, [b1, b2])
    assert len(seg.instances) == 2
    assert len(np.unique(seg.instance[truth == 1])) == 1 and len(np.unique(seg.instance[truth == 2])) == 1
    assert seg.instance[0] != seg.instance[-1]


def test_point_predicted_by_no_block_is_unlabelled() -> None:
    xyz = lattice(10)
    seg = merge(xyz, [block(np.arange(15), np.ones(15), [1])])
    assert (seg.instance[15:] == 0).all() and (seg.semantic[15:] == -1).all() and (seg.score[15:] == 0).all()
    assert (seg.instance[:15] == 1).all() and (seg.semantic[:15] == 1).all()
    assert seg.score.dtype == np.float32 and seg.instance.dtype == np.int32 and seg.semantic.dtype == np.int32


def test_predicted_point_outside_every_instance_gets_0_but_its_class() -> None:
    xyz = lattice(10)
    inst = np.r_[np.ones(10), np.zeros(10)]
    seg = merge(xyz, [block(np.arange(20), inst, [1], semantic=np.r_[np.ones(10), np.full(10, 2)].astype(np.int32))])
    assert (seg.instance[10:] == 0).all() and (seg.semantic[10:] == 2).all()


def test_padding_duplicates_neither_vote_nor_count() -> None:
    xyz = lattice(10)
    base = block(np.arange(20), np.r_[np.ones(10), np.full(10, 2)], [1, 2])
    # padding repeats points 0..9 with a wrong instance and class: only first rows are read
    pad = np.arange(10)
    padded = BlockPrediction(np.r_[base.point_index, pad], np.r_[base.instance, np.full(10, 2)],
                             np.r_[base.semantic, np.full(10, 2)], base.instance_score, base.instance_class)
    other = block(np.arange(20), np.r_[np.ones(10), np.full(10, 2)], [1, 2])
    a, b = merge(xyz, [base, other]), merge(xyz, [padded, other])
    np.testing.assert_array_equal(a.instance, b.instance)
    np.testing.assert_array_equal(a.semantic, b.semantic)
    assert a.instances == b.instances
    # 6 distinct points padded to 12 rows stay below min_points = 10
    tiny = block(np.r_[np.arange(6), np.arange(6)], np.ones(12), [1])
    assert merge(xyz, [tiny], min_points=10).instances == []


def test_ids_are_consecutive_by_first_point_and_deterministic() -> None:
    xyz = lattice(30)
    col = np.tile(np.arange(30), 2)
    # block order creates the right-hand object first; numbering still follows the points
    blocks = [block(np.flatnonzero(col >= 20), np.ones(20), [1]),
              block(np.flatnonzero(col < 10), np.ones(20), [2]),
              block(np.flatnonzero((col >= 10) & (col < 20)), np.ones(20), [1])]
    seg = merge(xyz, blocks)
    assert seg.instance[0] == 1 and seg.instance[10] == 2 and seg.instance[20] == 3
    assert [i.id for i in seg.instances] == [1, 2, 3]
    again = merge(xyz, blocks)
    np.testing.assert_array_equal(seg.instance, again.instance)
    assert seg.instances == again.instances
    reordered = merge(xyz, blocks[::-1])
    np.testing.assert_array_equal(seg.instance, reordered.instance)


def test_non_finite_points_stay_unlabelled_even_when_a_block_lists_them() -> None:
    xyz = lattice(10)
    xyz[3] = [np.nan, 0, 0]
    xyz[7] = [0, -np.inf, 0]
    seg = merge(xyz, [block(np.arange(20), np.ones(20), [1])])
    assert seg.instance[3] == 0 and seg.instance[7] == 0
    assert seg.semantic[3] == -1 and seg.semantic[7] == -1
    assert seg.instances[0].num_points == 18
    everything_bad = np.full((5, 3), np.nan)
    seg = merge(everything_bad, [block(np.arange(5), np.ones(5), [1])], min_points=1)
    assert (seg.instance == 0).all() and (seg.semantic == -1).all() and seg.instances == []


def test_georeferenced_float64_gives_the_same_result() -> None:
    xyz, blocks = two_objects_in_two_blocks(3)
    far = xyz.astype(np.float64) + [512_345.0, 5_432_100.0, 310.0]
    a, b = merge(xyz, blocks), merge(far, blocks)
    np.testing.assert_array_equal(a.instance, b.instance)
    assert a.instances == b.instances


def test_voxel_ids_dense_and_compacted_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    xyz = rng.uniform(0, 2, (3000, 3))
    xyz[::97] = np.nan
    dense, _ = voxel_ids(xyz, 0.1)
    monkeypatch.setattr(merge_mod, "_DENSE_CELLS_PER_POINT", 0)
    monkeypatch.setattr(merge_mod, "_DENSE_MIN_CELLS", 0)
    compact, count = voxel_ids(xyz, 0.1)
    ok = dense >= 0
    np.testing.assert_array_equal(dense, compact)  # both number cubes in key order
    assert (dense[::97] == -1).all() and ok.sum() == 3000 - len(xyz[::97])
    cube = np.floor((xyz[ok] - np.nanmin(xyz, axis=0)) / 0.1)
    uniq, inverse = np.unique(cube, axis=0, return_inverse=True)
    assert count == len(uniq) == dense.max() + 1
    np.testing.assert_array_equal(dense[ok], inverse.reshape(-1))


def test_semantic_sums_probabilities_rather_than_counting_argmaxes() -> None:
    xyz = lattice(5, ny=1)
    p = np.array([0.6, 0.4, 0.0], np.float32)
    q = np.array([0.0, 1.0, 0.0], np.float32)
    blocks = [BlockPrediction(np.arange(5), np.zeros(5, np.int32), np.tile(r, (5, 1)), np.zeros(0, np.float32),
                              np.zeros(0, np.int32)) for r in (p, p, q)]
    seg = merge(xyz, blocks)
    assert (seg.semantic == 1).all()  # 1.2 vs 1.8, though two of three blocks said class 0
    with pytest.raises(ValueError, match="classes"):
        merge(xyz, blocks, num_classes=4)


def test_instance_score_is_the_point_weighted_mean_of_its_block_instances() -> None:
    xyz = lattice(20)
    col = np.tile(np.arange(20), 2)
    p1, p2 = np.flatnonzero(col < 15), np.flatnonzero(col >= 10)  # 30 and 20 points
    seg = merge(xyz, [block(p1, np.ones(30), [1], [0.9]), block(p2, np.ones(20), [1], [0.4])])
    assert len(seg.instances) == 1
    assert seg.instances[0].score == pytest.approx((0.9 * 30 + 0.4 * 20) / 50, abs=1e-6)
    assert np.allclose(seg.score, seg.instances[0].score)


def test_a_voxel_belongs_to_the_block_instance_with_most_points_in_it() -> None:
    base = lattice(6)  # 12 voxels
    xyz = np.r_[base, base + [0.01, 0.01, 0.0], base + [0.02, 0.0, 0.0]]  # three points in each
    n = len(base)
    # voxels 0..5: two points of instance 1 and one of 2; voxels 6..11 the other way round
    owner = np.where(np.arange(n) < 6, 1, 2)
    inst = np.r_[owner, owner, 3 - owner]
    first = owner == 1
    state = merge_mod._new_state(xyz, 3, VS)
    merge_mod._merge_block(state, block(np.arange(len(xyz)), inst, [1, 1]), 0.25, 4)
    np.testing.assert_array_equal(state.grid[state.voxel[:n] * 3 + 1], np.where(first, 1, 2))
    # a tie goes to the lower local id, "none" (0) included
    scratch = np.full(10, merge_mod._UNSET, np.int64)
    vox, owner = merge_mod._owned_voxels(np.array([7, 5, 5, 7, 7, 9]), np.array([0, 2, 1, 3, 3, 4]), 4, scratch)
    np.testing.assert_array_equal(vox, [7, 5, 9])  # in order of first appearance
    np.testing.assert_array_equal(owner, [3, 1, 4])
    assert (scratch == merge_mod._UNSET).all()


def test_an_instance_that_owns_no_voxel_is_ignored() -> None:
    base = lattice(5)  # 10 voxels: three points of instance 1 and one of instance 2 in each
    xyz = np.r_[base, base + [0.01, 0, 0], base + [0.02, 0, 0], base + [0.03, 0, 0]]
    inst = np.r_[np.ones(30), np.full(10, 2)]
    seg = merge(xyz, [block(np.arange(40), inst, [1, 1])])
    assert [i.num_points for i in seg.instances] == [30]
    assert (seg.instance[30:] == 0).all()


def test_noisy_points_inside_another_object_do_not_make_overlap() -> None:
    # object A: 20 voxels, 3 points each, seen by block 1. Block 2 sees object B (20 voxels, same
    # class) and all of A as "none", except one leaked point in each of 5 of A's voxels that it
    # puts into B's instance. Without the ownership rule B would overlap A by 5 / 25 = 0.2.
    a = lattice(10)
    xyz = np.r_[a, a + [0.01, 0.01, 0.0], a + [0.02, 0.0, 0.0], lattice(10, x0=10)]
    ia, ib = np.arange(60), np.arange(60, 80)
    leak = np.arange(0, 20, 4)
    inst2 = np.zeros(80)
    inst2[ib] = 1
    inst2[leak] = 1
    blocks = [block(ia, np.ones(60), [1]), block(np.r_[ia, ib], inst2, [1])]
    seg = merge(xyz, blocks, overlap_threshold=0.1)
    assert len(seg.instances) == 2
    assert len(np.unique(seg.instance[ia])) == 1 and seg.instance[ib[0]] != seg.instance[ia[0]]
    assert len(np.unique(seg.instance[ib])) == 1


def test_resolve_votes_weight_then_voxel_then_lowest_id() -> None:
    points = np.array([0, 0, 0, 1, 1, 2, 2, 3, 3, 3, 5, 5])
    ids = np.array([5, 4, 5, 7, 6, 9, 8, 2, 3, 3, 1, 2])
    weights = np.array([1, 1, 1, 3, 3, 2, 2, 5, 2, 2, 10, 3])
    fallback = np.array([4, 7, 1, 2, 0, 2])
    order = np.random.default_rng(0).permutation(len(points))  # the order of votes does not matter
    p, winner = resolve_votes(points[order], ids[order], weights[order], fallback)
    # 0: 5 weighs 2, beats the voxel's 4; 1: tie, the voxel's 7; 2: tie, voxel elsewhere -> lowest
    # 8; 3: 2 weighs 5 against 3's 4; 4: no vote; 5: one heavy vote beats the voxel's id
    np.testing.assert_array_equal(p, [0, 1, 2, 3, 5])
    np.testing.assert_array_equal(winner, [5, 7, 8, 2, 1])


def test_a_whole_object_outvotes_a_sliver_cut_by_the_block_border() -> None:
    # one object, 20 voxel columns; block 1 sees columns 0..2 (a sliver) and calls them one
    # instance, block 2 sees all 20 columns as another instance of a different class: the six
    # sliver points are voted once by each, and the bigger instance wins them
    xyz = lattice(20)
    col = np.tile(np.arange(20), 2)
    sliver = np.flatnonzero(col < 3)
    seg = merge(xyz, [block(sliver, np.ones(6), [1]), block(np.arange(40), np.ones(40), [2])], min_points=1)
    assert (seg.instance == 1).all() and [(i.class_id, i.num_points) for i in seg.instances] == [(2, 40)]


def test_small_ids_give_their_points_to_the_next_best_vote() -> None:
    xyz = lattice(10)
    # block 1 sees points 0..13 as one instance (class 1); blocks 2 and 3 see 0..9 as another
    # instance of class 2: the class-1 id keeps only points 10..13 (< min_points 5), loses them,
    # and those points have no other vote
    b1 = block(np.arange(14), np.ones(14), [1])
    b2 = block(np.arange(10), np.ones(10), [2])
    seg = merge(xyz, [b1, b2, b2], min_points=5)
    assert [(i.class_id, i.num_points) for i in seg.instances] == [(2, 10)]
    assert (seg.instance[10:14] == 0).all()
    # with another vote for the class-2 id, those points go there instead of to 0
    b4 = block(np.arange(14), np.ones(14), [2])
    seg = merge(xyz, [b1, b2, b2, b4], min_points=5)
    assert [(i.class_id, i.num_points) for i in seg.instances] == [(2, 14)]


def test_scan_min_points_drops_small_merged_ids_but_not_the_blocks_instances() -> None:
    """Rule 8 with its own minimum: a 6-point block instance passes ``min_points`` 4 (rule 4) and
    its id is kept by default, dropped with ``scan_min_points`` 8, its points taking their other
    vote; ``scan_min_points`` does not change rule 4 (``min_points`` 8 drops the block instance
    even with a scan minimum of 1)."""
    xyz = lattice(10)  # points 0..19
    piece = block(np.arange(14, 20), np.ones(6), [1])  # an id of its own: other class than the big one
    big = block(np.arange(20), np.ones(20), [2])
    # four blocks see the piece (votes 4 x 6 points) and one the big object (1 x 20): the piece
    # wins its points, unless rule 8 drops it and they take their other vote
    blocks = [piece, piece, piece, piece, big]
    seg = merge(xyz, blocks)
    assert sorted((i.class_id, i.num_points) for i in seg.instances) == [(1, 6), (2, 14)]
    assert [i.num_points for i in merge(xyz, [piece], scan_min_points=6).instances] == [6]
    assert merge(xyz, [piece], scan_min_points=8).instances == []
    only_big = merge(xyz, blocks, min_points=4, scan_min_points=8)
    assert [(i.class_id, i.num_points) for i in only_big.instances] == [(2, 20)]
    assert (only_big.instance == 1).all()
    assert merge(xyz, [piece], min_points=8, scan_min_points=1).instances == []  # rule 4 drops it anyway
    # ... and rule 4 keeps its own minimum: two 6-point block pieces of one object (columns 0-2 and
    # 1-3), each under scan_min_points 8, are merged first and their 8-point id stays
    cols = np.tile(np.arange(10), 2)
    left, right = np.flatnonzero(cols <= 2), np.flatnonzero((cols >= 1) & (cols <= 3))
    joined = merge(xyz, [block(left, np.ones(6), [1]), block(right, np.ones(6), [1])], min_points=4, scan_min_points=8)
    assert [(i.class_id, i.num_points) for i in joined.instances] == [(1, 8)]
    np.testing.assert_array_equal(np.flatnonzero(joined.instance), np.flatnonzero(cols <= 3))


def test_from_instances_builds_the_label_rows() -> None:
    class Inst:
        def __init__(self, points, class_id, score):
            self.points, self.class_id, self.score = np.asarray(points), class_id, score

    rows = np.array([10, 11, 12, 13, 10])
    b = BlockPrediction.from_instances(rows, [Inst([0, 1], 2, 0.7), Inst([3], 1, 0.5)], np.zeros((5, 3), np.float32))
    np.testing.assert_array_equal(b.instance, [1, 1, 0, 2, 0])
    np.testing.assert_array_equal(b.instance_class, [2, 1])
    assert b.instance_score.dtype == np.float32 and b.instance_score[0] == pytest.approx(0.7)


@pytest.mark.parametrize("bad", [
    dict(instance=np.zeros(3, np.int32)),
    dict(semantic=np.zeros((4, 2, 1))),
    dict(instance=np.array([0, 1, 2, 3])),
    dict(instance_score=np.array([np.nan, 0.5], np.float32)),
    dict(instance_class=np.zeros(3, np.int32)),
])
def test_block_prediction_rejects_inconsistent_arrays(bad: dict) -> None:
    good = dict(point_index=np.arange(4), instance=np.array([0, 1, 2, 2]), semantic=np.zeros(4, np.int32),
                instance_score=np.array([0.5, 0.5], np.float32), instance_class=np.array([0, 1], np.int32))
    BlockPrediction(**good)
    with pytest.raises(ValueError):
        BlockPrediction(**(good | bad))


def test_merge_rejects_points_and_classes_out_of_range() -> None:
    xyz = lattice(5)
    with pytest.raises(ValueError, match="point_index"):
        merge(xyz, [block(np.array([0, 10]), np.zeros(2), [1])])
    with pytest.raises(ValueError, match="instance_class"):
        merge(xyz, [block(np.arange(10), np.ones(10), [7], semantic=np.zeros(10, np.int32))])
    with pytest.raises(ValueError, match="overlap_threshold"):
        merge(xyz, [], overlap_threshold=0.0)
    with pytest.raises(ValueError, match="xyz"):
        merge(xyz[:, :2], [])
