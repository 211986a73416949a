"""Targets from ground truth, the oracle decode, and the decoder's rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from icm3d_cli.model.config import ModelConfig
from icm3d_cli.model.decode import (DecodeSettings, decode_block, greedy_nms, greedy_nms_masks, instance_labels, mask_iou,
                                    matrix_nms)
from icm3d_cli.model.grid import cube_grid
from icm3d_cli.model.network import Predictions
from icm3d_cli.model.targets import build_targets

from .conftest import make_block


def _naive_boxes(xyz, instance, ns, factor):
    """Per instance, the set of flat cubes its centre region touches, by testing every cube."""
    gmin, size = cube_grid(xyz, ns)
    out = {}
    for k in np.unique(instance[instance > 0]):
        pts = xyz[instance == k].astype(np.float64)
        c = pts.mean(0)
        half = 0.5 * factor * (pts.max(0) - pts.min(0))
        cubes = set()
        for a in range(ns):
            for b in range(ns):
                for cc in range(ns):
                    lo = gmin + np.array([a, b, cc]) * size
                    hi = lo + size
                    if (np.all(hi > c - half) and np.all(lo <= c + half)) or np.all((c >= lo) & (c < hi)):
                        cubes.add((a * ns + b) * ns + cc)
        out[int(k)] = cubes
    return out


def _iou(a, b):
    a, b = set(a.tolist()), set(b.tolist())
    return len(a & b) / len(a | b)


def _oracle(targets, semantic, num_classes, paradigm="project"):
    sem = np.where(semantic >= 0, semantic, 0)
    return Predictions(
        cube_score=targets.score,
        sem_prob=torch.nn.functional.one_hot(torch.from_numpy(sem).long(), num_classes).float(),
        proj=targets.proj if paradigm == "project" else None,
        flat=targets.flat if paradigm == "flatten" else None,
    )


def test_targets_match_a_cube_by_cube_reference():
    config = ModelConfig(num_cubes=10)
    xyz, _, instance, semantic = make_block(n=1500, seed=2)
    t = build_targets(xyz, instance, semantic, config, with_flatten=True)
    boxes = _naive_boxes(xyz, instance, 10, 0.2)
    flat = t.flat.numpy()
    for k, cubes in boxes.items():
        pts = np.flatnonzero(instance == k)
        cols = np.flatnonzero(flat[pts[0]])
        assert set(cols.tolist()) == cubes
        assert (flat[pts] == flat[pts[0]]).all()
    assert (flat[instance == 0] == 0).all()
    assert set(np.flatnonzero(t.score.numpy()).tolist()) == set().union(*boxes.values())
    assert t.flat_cols.tolist() == sorted(set().union(*boxes.values()))


def test_project_product_equals_flatten_targets():
    config = ModelConfig()
    xyz, _, instance, semantic = make_block(n=2048, seed=4)
    t = build_targets(xyz, instance, semantic, config, with_flatten=True)
    p = t.proj.numpy()
    ns = config.num_cubes
    product = (p[:, 0, :, None, None] * p[:, 1, None, :, None] * p[:, 2, None, None, :]).reshape(len(xyz), -1)
    np.testing.assert_array_equal(product, t.flat.numpy())
    np.testing.assert_array_equal(t.flat_col_targets.numpy(), t.flat.numpy()[:, t.flat_cols.numpy()])
    assert t.flat.shape == (2048, ns ** 3)
    assert build_targets(xyz, instance, semantic, config).flat is None  # not materialised unless asked


def test_centre_sampling_always_holds_the_centroid_cube_and_grows_with_factor():
    xyz, _, instance, semantic = make_block(n=2048, seed=6)
    small = build_targets(xyz, instance, semantic, ModelConfig(centre_sampling=0.01))
    big = build_targets(xyz, instance, semantic, ModelConfig(centre_sampling=1.0))
    gmin, size = cube_grid(xyz, 20)
    for k, c in zip(small.instance_ids, small.centroid):
        idx = np.floor((c - gmin) / size).astype(int)
        row = list(small.instance_ids).index(k)
        assert (small.cube_lo[row] <= idx).all() and (idx <= small.cube_hi[row]).all()
    assert big.score.sum() > small.score.sum() >= len(small.instance_ids)



def test_instances_under_target_min_rows_are_not_targets():
    xyz, _, instance, semantic = make_block(n=2048, num_instances=4, seed=3)
    ids, counts = np.unique(instance[instance > 0], return_counts=True)
    sliver = ids[0]
    keep = np.flatnonzero(instance == sliver)[:40]  # cut instance 1 down to a 40-row sliver
    gone = np.flatnonzero(instance == sliver)[40:]
    xyz, instance, semantic = np.delete(xyz, gone, 0), np.delete(instance, gone), np.delete(semantic, gone)
    filtered = build_targets(xyz, instance, semantic, ModelConfig(target_min_rows=41), with_flatten=True)
    # the same as labelling the sliver's rows "no instance" by hand; the others unchanged
    by_hand = build_targets(xyz, np.where(instance == sliver, 0, instance), semantic, ModelConfig(), with_flatten=True)
    for name in ("proj", "axis_positive", "flat_cols", "flat_col_targets", "score", "semantic", "instance", "flat"):
        assert torch.equal(getattr(filtered, name), getattr(by_hand, name)), name
    np.testing.assert_array_equal(filtered.instance_ids, ids[1:])
    assert (filtered.proj.numpy()[instance == sliver] == 0).all()
    # at the threshold itself the sliver stays, and 0 keeps everything
    assert sliver in build_targets(xyz, instance, semantic, ModelConfig(target_min_rows=40)).instance_ids
    assert len(build_targets(xyz, instance, semantic, ModelConfig()).instance_ids) == len(ids)
    with pytest.raises(Exception, match="target_min_rows"):
        ModelConfig(target_min_rows=-1)

@pytest.mark.parametrize("candidates", ["score", "votes"])
@pytest.mark.parametrize("paradigm", ["project", "flatten"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_oracle_targets_decode_to_ground_truth(paradigm, seed, candidates):
    config = ModelConfig(paradigm=paradigm, candidates=candidates)
    xyz, _, instance, semantic = make_block(n=4096, num_instances=5, seed=seed)
    t = build_targets(xyz, instance, semantic, config, with_flatten=paradigm == "flatten")
    pred = _oracle(t, semantic, config.num_classes, paradigm)
    if candidates == "votes":  # the cube scores are not read at all (inference leaves them out)
        pred.cube_score = None
    found = decode_block(pred, DecodeSettings.from_config(config))
    assert len(found) == len(t.instance_ids)
    for k in t.instance_ids:
        gt = np.flatnonzero(instance == k)
        best = max(found, key=lambda inst: _iou(inst.points, gt))
        assert _iou(best.points, gt) >= 0.99
        assert best.class_id == semantic[gt[0]]
        assert best.score == pytest.approx(1.0)
    labels, scores = instance_labels(len(xyz), found)
    assert (labels[instance == 0] == 0).all() and (scores[labels > 0] > 0.99).all()


def test_decode_min_points_threshold_and_cap():
    n, ns = 300, 4
    proj = torch.zeros(n, 3, ns)
    proj[:200, :, 0] = 1.0  # instance A: cube (0,0,0), 200 points
    proj[200:205, :, 1] = 1.0  # instance B: only 5 points
    score = torch.zeros(ns ** 3)
    score[0] = 0.9
    score[(1 * ns + 1) * ns + 1] = 0.8
    pred = Predictions(cube_score=score, sem_prob=torch.ones(n, 2) / 2, proj=proj)
    out = decode_block(pred, DecodeSettings(min_points=10))
    assert len(out) == 1 and len(out[0].points) == 200 and out[0].cube == 0
    assert len(decode_block(pred, DecodeSettings(min_points=3))) == 2
    assert decode_block(pred, DecodeSettings(score_threshold=0.95)) == []
    capped = decode_block(pred, DecodeSettings(min_points=3, max_candidates=1))
    assert len(capped) == 1 and capped[0].cube == 0


def test_decode_untrained_model_cost_is_capped():
    torch.manual_seed(0)
    n, ns = 2048, 20
    pred = Predictions(cube_score=torch.rand(ns ** 3) * 0.5 + 0.5, sem_prob=torch.rand(n, 4), proj=torch.rand(n, 3, ns))
    out = decode_block(pred, DecodeSettings(max_candidates=50))
    assert len(out) <= 50
    owners = np.concatenate([i.points for i in out]) if out else np.zeros(0)
    assert len(owners) == len(set(owners.tolist()))  # a point belongs to at most one instance


def test_nms_suppresses_overlaps_and_points_go_to_one_instance():
    n = 100
    flat = torch.zeros(n, 8)
    flat[:60, 0] = 0.9
    flat[10:60, 1] = 0.95  # IoU 50/60 with cube 0: suppressed by greedy NMS at 0.3
    flat[50:100, 2] = 0.8  # IoU 10/100 with cube 0: kept
    score = torch.tensor([0.9, 0.5, 0.7, 0, 0, 0, 0, 0])
    pred = Predictions(cube_score=score, sem_prob=torch.ones(n, 2), flat=flat)
    out = decode_block(pred, DecodeSettings(min_points=5), num_cubes=2)
    assert [i.cube for i in out] == [0, 2]
    owned = np.concatenate([i.points for i in out])
    assert len(owned) == len(set(owned.tolist()))
    # points 50..59 are in both kept masks: they go where the soft mask is higher (cube 0: 0.9 > 0.8)
    assert set(range(50, 60)) <= set(out[0].points.tolist())
    matrix = decode_block(pred, DecodeSettings(min_points=5, nms="matrix", matrix_keep=0.3), num_cubes=2)
    assert [i.cube for i in matrix] == [0, 2]


def test_nms_helpers_against_loops():
    rng = np.random.default_rng(0)
    binary = torch.from_numpy(rng.random((6, 40)) > 0.5)  # (M, N)
    iou = mask_iou(binary).numpy()
    for i in range(6):
        for j in range(6):
            a, b = binary[i].numpy(), binary[j].numpy()
            assert iou[i, j] == pytest.approx((a & b).sum() / max((a | b).sum(), 1))
    keep = greedy_nms(iou, 0.3)
    kept = []
    for i in range(6):
        if all(iou[k, i] <= 0.3 for k in kept):
            kept.append(i)
    assert keep.tolist() == kept
    for seed in range(20):  # the row-by-row version keeps exactly what the matrix version keeps
        masks = torch.from_numpy(np.random.default_rng(seed).random((50, 300)) > rng.uniform(0.3, 0.9))
        for threshold in (0.1, 0.3, 0.6):
            want = greedy_nms(mask_iou(masks).numpy(), threshold).tolist()
            for chunk in (1, 7, 32, 64):  # rows computed a chunk at a time: any chunk, same result
                assert greedy_nms_masks(masks, threshold, chunk=chunk).tolist() == want
        # ranked through ``order`` instead of reordered: positions in the ranking, as on reordered masks
        order = torch.from_numpy(np.random.default_rng(seed + 100).permutation(50))
        assert greedy_nms_masks(masks, 0.3, order).tolist() == greedy_nms(mask_iou(masks[order]).numpy(), 0.3).tolist()
    dup = np.array([[1.0, 1.0], [1.0, 1.0]])
    keep_m, decayed = matrix_nms(dup, np.array([0.9, 0.8]), 0.1)
    assert keep_m.tolist() == [0] and decayed[1] == pytest.approx(0.0)


@pytest.mark.parametrize("nms", ["greedy", "matrix"])
def test_weighted_rows_decode_like_the_rows_they_stand_for(nms):
    """Decoding a padded block's distinct rows with their multiplicities gives the instances that
    decoding all padded rows gives (counts, maskness, IoU and class votes are sums over rows)."""
    rng = np.random.default_rng(3)
    n, rows, ns = 150, 1000, 5
    proj = torch.from_numpy(rng.random((n, 3, ns)).astype(np.float32)) ** 3
    proj[:60, :, 1] = 0.9  # two overlapping instances the NMS has to choose between
    proj[40:110, :, 3] = 0.8
    score = torch.from_numpy(rng.random(ns ** 3).astype(np.float32)) * 0.6
    sem = torch.softmax(torch.from_numpy(rng.normal(size=(n, 4)).astype(np.float32)), -1)
    cyc = torch.from_numpy(np.arange(rows) % n)
    padded = Predictions(cube_score=score, sem_prob=sem[cyc], proj=proj[cyc])
    distinct = Predictions(cube_score=score, sem_prob=sem, proj=proj)
    from icm3d_cli.model.neighbours import row_multiplicity

    for min_points in (10, 40):
        settings = DecodeSettings(min_points=min_points, nms=nms, matrix_keep=0.2)
        want = decode_block(padded, settings, ns)
        got = decode_block(distinct, settings, ns, row_multiplicity(n, rows))
        assert len(want) >= 2
        assert [(np.unique(i.points % n).tolist(), i.class_id, i.cube) for i in want] == \
            [(i.points.tolist(), i.class_id, i.cube) for i in got]
        np.testing.assert_allclose([i.score for i in got], [i.score for i in want], rtol=1e-5)


def test_decoding_by_score_without_cube_scores_is_refused():
    config = ModelConfig(num_cubes=8)
    xyz, _, instance, semantic = make_block(n=512, num_instances=3, seed=0)
    pred = _oracle(build_targets(xyz, instance, semantic, config), semantic, config.num_classes)
    pred.cube_score = None
    with pytest.raises(ValueError, match="cube scores"):
        decode_block(pred, DecodeSettings.from_config(config))


def test_votes_come_only_from_points_that_light_a_cube_and_count_row_weights():
    from icm3d_cli.model.decode import vote_cubes

    ns = 4
    proj = torch.zeros(6, 3, ns)
    proj[:3, :, 1] = 0.9  # three points light cube (1, 1, 1)
    proj[3:5, :, 2] = 0.9  # two light cube (2, 2, 2)
    proj[5, :, 3] = 0.6  # one points at (3, 3, 3) but its mask value there is 0.216
    pred = Predictions(sem_prob=torch.ones(6, 1), cube_score=torch.zeros(ns ** 3), proj=proj)
    cube = lambda a: (a * ns + a) * ns + a  # noqa: E731
    cubes, votes = vote_cubes(pred, ns, 1, 10, mask_threshold=0.5)
    assert cubes.tolist() == [cube(1), cube(2)] and votes.tolist() == [3, 2]
    assert cube(0) not in cubes.tolist()  # all-zero rows (walls, floors) vote for nothing
    cubes, votes = vote_cubes(pred, ns, 1, 10, mask_threshold=0.2)
    assert cubes.tolist() == [cube(1), cube(2), cube(3)]
    # a row standing for 4 padded copies counts 4 times: (2, 2, 2) now wins
    cubes, votes = vote_cubes(pred, ns, 1, 10, mask_threshold=0.5, weights=torch.tensor([1.0, 1, 1, 4, 1, 1]))
    assert cubes.tolist() == [cube(2), cube(1)] and votes.tolist() == [5, 3]
    cubes, _ = vote_cubes(pred, ns, 4, 10, mask_threshold=0.5)
    assert cubes.numel() == 0  # under min_votes


@pytest.mark.parametrize("radius", [1, 2])
def test_vote_peaks_match_a_loop_over_every_cube(radius):
    from icm3d_cli.model.decode import vote_peaks

    ns = 6
    rng = np.random.default_rng(radius)
    votes = torch.from_numpy(rng.integers(0, 5, ns ** 3) * (rng.random(ns ** 3) < 0.3)).float()
    summed, peak = vote_peaks(votes, ns, radius)
    grid = votes.numpy().reshape(ns, ns, ns)
    box_sum, weighted = np.zeros((ns, ns, ns)), np.zeros((ns, ns, ns))
    cells = [(a, b, c) for a in range(ns) for b in range(ns) for c in range(ns)]
    near = lambda a, b, c: [(i, j, k) for i, j, k in cells  # noqa: E731
                            if max(abs(i - a), abs(j - b), abs(k - c)) <= radius]
    for a, b, c in cells:
        for i, j, k in near(a, b, c):
            box_sum[a, b, c] += grid[i, j, k]
            weighted[a, b, c] += grid[i, j, k] * (radius + 1 - abs(i - a)) * (radius + 1 - abs(j - b)) * (radius + 1 - abs(k - c))
    np.testing.assert_array_equal(summed.numpy(), box_sum.reshape(-1))
    for a, b, c in cells:
        best = max(weighted[i, j, k] for i, j, k in near(a, b, c))
        assert bool(peak[(a * ns + b) * ns + c]) == (weighted[a, b, c] >= best)


def _scattered_centres_block(ns: int = 10):
    """Two objects of 200 points each whose points' boxes (half-width 1.5 cubes, as the centroid
    head draws them) sit around centres scattered by up to a cube either way of (2, 2, 2) and
    (7, 7, 7): the centre cube's mask holds every point of its object, but the votes spread over
    the 27 cubes around it, and a cube off the centre holds only part of the object."""
    rng = np.random.default_rng(0)
    n = 200
    centres = np.concatenate([2.5 + rng.integers(-1, 2, (n, 3)), 7.5 + rng.integers(-1, 2, (n, 3))]).astype(np.float32)
    columns = np.arange(ns) + 0.5
    proj = 1 / (1 + np.exp(-4 * (1.5 - np.abs(centres[:, :, None] - columns))))  # (2n, 3, Ns)
    truth = np.repeat([1, 2], n)
    return Predictions(sem_prob=torch.ones(2 * n, 1), cube_score=torch.zeros(ns ** 3), proj=torch.from_numpy(proj).float()), truth


@pytest.mark.parametrize("radius", [1, 2])
def test_vote_radius_gives_one_candidate_per_cluster_of_scattered_centres(radius):
    pred, truth = _scattered_centres_block()
    plain = DecodeSettings(candidates="votes", min_points=5)
    split = decode_block(pred, plain, 10)
    joined = decode_block(pred, DecodeSettings(candidates="votes", min_points=5, vote_radius=radius), 10)

    def best_iou(instances, k):
        own = set(np.flatnonzero(truth == k).tolist())
        return max((len(own & set(i.points.tolist())) / len(own | set(i.points.tolist())) for i in instances), default=0.0)

    assert len(split) > 2  # every object in pieces without the radius
    assert len(joined) == 2
    assert all(best_iou(joined, k) == 1.0 for k in (1, 2))
    assert all(best_iou(joined, k) > best_iou(split, k) for k in (1, 2))


def test_vote_radius_must_not_be_negative():
    from icm3d_cli.model.config import ConfigError

    with pytest.raises(ConfigError, match="vote_radius"):
        ModelConfig(vote_radius=-1)


@pytest.mark.parametrize("paradigm", ["project", "flatten"])
def test_points_called_stuff_join_no_mask(paradigm):
    """``stuff_classes``: the points whose predicted class is stuff leave every mask, so an
    instance that swept up wall points keeps its own points and its own class."""
    config = ModelConfig(paradigm=paradigm, candidates="votes", min_points=5)
    xyz, _, instance, semantic = make_block(n=2048, num_instances=4, seed=3)
    t = build_targets(xyz, instance, semantic, config, with_flatten=paradigm == "flatten")
    pred = _oracle(t, semantic, config.num_classes, paradigm)
    pred.cube_score = None
    wall = config.class_names.index("wall")
    objects = [int(j) for j in t.instance_ids if semantic[instance == j][0] != wall]
    assert len(objects) >= 2
    k = objects[0]
    members = np.flatnonzero(instance == k)
    called_wall = members[: int(0.6 * len(members))]  # most of the object looks like wall
    sem_prob = pred.sem_prob.clone()
    sem_prob[torch.from_numpy(called_wall)] = torch.nn.functional.one_hot(torch.tensor(wall), config.num_classes).float()
    pred.sem_prob = sem_prob
    plain = decode_block(pred, DecodeSettings.from_config(config))
    swept = max(plain, key=lambda inst: _iou(inst.points, members))
    assert _iou(swept.points, members) >= 0.99 and swept.class_id == wall  # outvoted into a "wall"
    strict = decode_block(pred, DecodeSettings.from_config(config.replace(stuff_classes=("wall",))))
    rest = np.setdiff1d(members, called_wall)
    own = max(strict, key=lambda inst: _iou(inst.points, rest))
    assert _iou(own.points, rest) >= 0.99 and own.class_id == semantic[rest[0]]
    assert not any(np.isin(inst.points, called_wall).any() for inst in strict)
    for j in objects[1:]:  # the other objects decode as before

        gt = np.flatnonzero(instance == j)
        assert max(_iou(inst.points, gt) for inst in strict) >= 0.99
    with pytest.raises(ValueError, match="stuff_classes: desk"):
        DecodeSettings.from_config(config.replace(stuff_classes=("desk",)))
