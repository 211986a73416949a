"""The whole-scan pipeline: thinning, tiling, network, decoding, merging, labels back to every
point. An oracle network (ground truth hidden in the colours) gives a known answer; a random
network checks the real network path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.pipeline.segment import (SegmentOptions, check_area, counted_instances, scale_hint, segment_scan, unit_warning,
                                        voxel_thin)
from icm3d_cli.scan import InstanceInfo, Scan
from tests.pipeline.test_segment_models import box_room, model_folder, oracle_model  # noqa: F401 (fixture)


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    return oracle_model(tmp_path_factory.mktemp("oracle"))


def best_iou(gt: np.ndarray, pred: np.ndarray) -> dict[int, float]:
    out = {}
    for g in np.unique(gt[gt > 0]):
        mask = gt == g
        ids, counts = np.unique(pred[mask & (pred > 0)], return_counts=True)
        if len(ids) == 0:
            out[int(g)] = 0.0
            continue
        p = ids[counts.argmax()]
        out[int(g)] = float(counts.max() / np.sum(mask | (pred == p)))
    return out


def test_voxel_thin_keeps_the_first_point_of_each_cube_in_input_order():
    xyz = np.array([[0.05, 0, 0], [0.01, 0, 0], [0.03, 0.0, 0], [0.5, 0.5, 0.5], [0.011, 0.001, 0.0]], np.float32)
    keep, owner = voxel_thin(xyz, 0.02)
    cells = np.floor((xyz - xyz.min(0)) / 0.02)
    assert keep.tolist() == sorted(keep.tolist())  # representatives in input order
    for i in range(len(xyz)):
        rep = keep[owner[i]]
        assert (cells[rep] == cells[i]).all() and rep <= i
    assert len(keep) == len(np.unique(cells, axis=0))
    keep0, owner0 = voxel_thin(xyz, 0.0)
    assert keep0.tolist() == list(range(5)) and owner0.tolist() == list(range(5))


@pytest.mark.parametrize("extent", [0.3, 1.5, 3000.0])  # the cell table (0.3, 1.5) and sorting (3000)
def test_voxel_thin_matches_a_dictionary_of_cells(extent):
    rng = np.random.default_rng(int(extent))
    xyz = np.round(rng.random((3000, 3)) * extent, 2).astype(np.float32)  # repeats and boundary values
    keep, owner = voxel_thin(xyz, 0.05)
    cells = np.floor((xyz - xyz.min(0)) / 0.05).astype(np.int64)
    first: dict[tuple, int] = {}
    for i, c in enumerate(map(tuple, cells.tolist())):
        first.setdefault(c, i)
    assert keep.tolist() == sorted(first.values())
    assert [keep[o] for o in owner] == [first[tuple(c)] for c in cells.tolist()]


def test_oracle_objects_are_recovered_and_every_point_labelled(oracle):
    scan, gt, sem = box_room(seed=0)
    seg, timings = segment_scan(scan, oracle)
    assert len(seg.instance) == scan.num_points
    ious = best_iou(gt, seg.instance)
    assert len(ious) == 5 and min(ious.values()) > 0.9, ious
    assert len(seg.instances) == 5
    floor = gt == 0
    assert (seg.instance[floor] == 0).mean() > 0.95  # the floor is no instance in this scene
    boxes = gt > 0
    assert (seg.semantic[boxes] == sem[boxes]).mean() > 0.97
    assert (seg.semantic[floor] == 0).mean() > 0.97
    for info in seg.instances:  # the table agrees with the per-point labels
        assert info.num_points == int((seg.instance == info.id).sum())
        assert np.allclose(seg.score[seg.instance == info.id], info.score)
    assert timings["blocks"] > 0 and timings["network"] >= 0
    first = [int(np.flatnonzero(seg.instance == k)[0]) for k in range(1, 6)]
    assert first == sorted(first)  # ids numbered by first point in scan order


def test_dense_scans_cost_as_much_as_their_area(oracle):
    """Ten copies of every point (jittered within a millimetre) feed the network about as many
    points as the scan itself, and every copy gets its original's label."""
    scan, gt, _ = box_room(seed=1)
    rng = np.random.default_rng(0)
    dense_xyz = np.repeat(scan.xyz, 10, axis=0) + rng.uniform(-5e-4, 5e-4, (scan.num_points * 10, 3))
    order = rng.permutation(len(dense_xyz))
    dense = Scan(xyz=dense_xyz[order], rgb=np.repeat(scan.rgb, 10, axis=0)[order])
    seg_sparse, t_sparse = segment_scan(scan, oracle)
    seg_dense, t_dense = segment_scan(dense, oracle)
    assert t_dense["kept"] <= 1.2 * t_sparse["kept"]
    assert t_dense["blocks"] <= 1.5 * t_sparse["blocks"]  # samples per window: a step function
    ious = best_iou(np.repeat(gt, 10)[order], seg_dense.instance)
    assert min(ious.values()) > 0.9, ious


def test_non_finite_points_stay_unlabelled_and_order_is_kept(oracle):
    scan, gt, _ = box_room(seed=2)
    xyz = scan.xyz.copy()
    bad = np.arange(0, scan.num_points, 97)
    xyz[bad, 1] = np.nan
    xyz[bad[::2], 0] = np.inf
    seg, _ = segment_scan(replace(scan, xyz=xyz), oracle)
    assert (seg.instance[bad] == 0).all() and (seg.semantic[bad] == -1).all() and (seg.score[bad] == 0).all()
    good = np.ones(scan.num_points, bool)
    good[bad] = False
    ious = best_iou(np.where(good, gt, 0), np.where(good, seg.instance, 0))
    assert min(ious.values()) > 0.9


def test_all_points_non_finite_gives_an_empty_segmentation(oracle):
    seg, _ = segment_scan(Scan(xyz=np.full((5, 3), np.nan)), oracle)
    assert seg.instances == [] and (seg.instance == 0).all() and (seg.semantic == -1).all()


def test_georeferenced_and_millimetre_scans_give_the_same_labels(oracle):
    scan, _, _ = box_room(seed=3)
    base, _ = segment_scan(scan, oracle)
    geo, _ = segment_scan(replace(scan, xyz=scan.xyz + [512_345.25, 5_401_234.5, 312.0]), oracle)
    assert (geo.instance == base.instance).all() and (geo.semantic == base.semantic).all()
    mm = replace(scan, xyz=scan.xyz * 1000.0)
    assert "--scale 0.001" in unit_warning(mm.xyz)
    assert unit_warning(scan.xyz) is None and unit_warning(mm.xyz, 0.001) is None
    assert "--scale" in unit_warning(scan.xyz, 1000.0)
    scaled, _ = segment_scan(mm, oracle, SegmentOptions(scale=0.001))
    assert (scaled.instance == base.instance).mean() > 0.999


def test_a_square_kilometre_scan_is_refused_as_a_units_mistake(oracle):
    xyz = np.array([[0.0, 0.0, 0.0], [1500.0, 2000.0, 3.0]], np.float32)
    with pytest.raises(InputError, match="--scale"):
        check_area(xyz, oracle.blocks)
    assert "centimetres" in unit_warning(np.array([[0, 0, 0], [800.0, 600.0, 280.0]]))


def test_a_scan_and_a_model_of_different_scales_get_a_hint():
    table = np.array([[0.0, 0.0, 0.0], [2.6, 2.4, 1.2], [np.nan, 0.0, 0.0]])  # floor around it seen
    room = np.array([[0.0, 0.0, 0.0], [6.0, 4.5, 2.8]])
    small = scale_hint(table, 1.0, 0.04, "indoor-synthetic")
    assert "2.6 x 2.4 m across and 1.2 m high" in small and "-m tabletop-synthetic" in small and "4 cm" in small
    assert scale_hint(room, 1.0, 0.04, "indoor-synthetic") is None  # a room for a room model
    bathroom = np.array([[0.0, 0.0, 0.0], [2.5, 2.0, 2.6]])
    assert scale_hint(bathroom, 1.0, 0.04, "indoor-synthetic") is None  # small, but walls stand high
    assert scale_hint(table * 1000, 1.0, 0.04, "mine", scale=0.001) is not None  # --scale counts
    assert scale_hint(table, 1.0, 0.04, "tabletop-synthetic") is None  # it is the tabletop model
    large = scale_hint(room * 2, 0.5, 0.005, "tabletop-synthetic")
    assert "12.0 x 9.0 m" in large and "-m indoor-synthetic" in large and "0.5 cm" in large
    assert scale_hint(room, 0.5, 0.005, "tabletop-synthetic") is None  # 6 m: not clearly a room's scale
    assert scale_hint(table, 0.5, 0.005, "tabletop-synthetic") is None
    assert scale_hint(np.full((3, 3), np.nan), 1.0, 0.04, "m") is None


def test_the_random_network_path_is_deterministic(model_folder):
    from icm3d_cli.pipeline.models import open_model

    model = open_model(model_folder)
    scan, _, _ = box_room(seed=4, encode=False)
    a, _ = segment_scan(scan, model)
    b, _ = segment_scan(scan, model)
    assert (a.instance == b.instance).all() and (a.score == b.score).all() and (a.semantic == b.semantic).all()
    assert (a.instance > 0).all()  # the candidate-happy test model labels every point
    assert set(np.unique(a.semantic)) <= set(range(model.config.num_classes))
    for info in a.instances:  # each instance's class is the most frequent class of its points
        counts = np.bincount(a.semantic[a.instance == info.id], minlength=model.config.num_classes)
        assert info.class_id == int(counts.argmax()) and info.num_points == counts.sum()


def test_the_instance_table_names_the_most_frequent_class_of_each_instance():
    merged = [InstanceInfo(1, 3, 0.9, 0), InstanceInfo(2, 3, 0.8, 0), InstanceInfo(3, 4, 0.7, 0)]
    instance = np.array([0, 1, 1, 1, 2, 2, 3, 3, 0], np.int32)
    semantic = np.array([1, 5, 5, 3, 2, 6, -1, -1, 0], np.int32)
    table = counted_instances(merged, instance, semantic, num_classes=8)
    assert [(i.id, i.class_id, i.num_points) for i in table] == [(1, 5, 3), (2, 2, 2), (3, 4, 2)]  # tie: the lower
    assert [i.score for i in table] == [0.9, 0.8, 0.7]  # the merge's own class stays only without any class


def test_options_are_checked_and_resolved(model_folder):
    from icm3d_cli.pipeline.models import open_model

    model = open_model(model_folder)
    for bad in (dict(score_threshold=1.5), dict(min_points=0), dict(scale=0.0), dict(block_size=-1.0),
                dict(nms_iou=-0.1)):
        with pytest.raises(UsageError):
            SegmentOptions(**bad)
    with pytest.raises(UsageError, match="stride"):
        SegmentOptions(block_size=1.0, stride=2.0).block_config(model)
    assert SegmentOptions().resolved(model)["voxel_size"] == model.config.voxel_size
    settings = SegmentOptions(block_size=2.0, score_threshold=0.5).resolved(model)
    # the model's voxel scales with an overridden block size (same points per block)
    assert settings["block_size"] == 2.0 and settings["stride"] == 0.5
    assert settings["voxel_size"] == pytest.approx(2.0 * model.config.voxel_size / model.config.block_size)
    assert SegmentOptions(voxel_size=0.0).resolved(model)["voxel_size"] == 0.0
    assert settings["score_threshold"] == 0.5 and settings["nms_iou"] == model.config.nms_iou
    assert settings["points_per_block"] == model.config.points_per_block
    # the merged instances' minimum: the option, else the model's, where 0 means min_points
    with pytest.raises(UsageError, match="scan-min-points"):
        SegmentOptions(scan_min_points=-1)
    assert model.config.scan_min_points == 0
    assert SegmentOptions().resolved(model)["scan_min_points"] == model.config.min_points
    assert SegmentOptions(min_points=7).resolved(model)["scan_min_points"] == 7
    assert SegmentOptions(min_points=7, scan_min_points=50).resolved(model)["scan_min_points"] == 50
    strict = replace(model, config=model.config.replace(scan_min_points=100))
    assert SegmentOptions(min_points=7).resolved(strict)["scan_min_points"] == 100
    assert SegmentOptions(scan_min_points=0, min_points=7).resolved(strict)["scan_min_points"] == 7


def test_bf16_precision_runs_and_labels_every_point(model_folder):
    from icm3d_cli.pipeline.models import open_model

    model = open_model(model_folder, precision="bf16")
    scan, _, _ = box_room(seed=7, encode=False)
    seg, _ = segment_scan(scan, model)
    assert (seg.instance > 0).all() and seg.score.dtype == np.float32
    assert SegmentOptions().resolved(model)["precision"] == "bf16"


def test_distinct_rows_give_the_padded_blocks_labels(model_folder, tmp_path):
    """Sparse windows run on their distinct points (the default) label the scan exactly as running
    all their padded rows does, for real networks (whose rows only meet through the neighbourhood
    tables): the shipped model, a random PointNet++ and a random PointNet (``model_folder``). The embed baseline's
    mean-shift weighs rows, so it keeps the padded rows."""
    from icm3d_cli.pipeline.models import open_model
    from tests.pipeline.test_segment_models import make_model_folder

    from icm3d_cli.model.config import PointNet2Spec

    room, _, _ = box_room(seed=6, encode=False)
    stray = np.array([[5.0, 5.0, 0.5], [7.5, 0.2, 1.0], [7.52, 0.21, 1.0]], np.float32)  # windows of 1 and 2 points
    scan = Scan(xyz=np.vstack([room.xyz, stray]), rgb=np.vstack([room.rgb, np.full((3, 3), 128, np.uint8)]))
    spec = PointNet2Spec(npoints=(128, 32, 8, 4), radii=(0.1, 0.2, 0.4, 0.8), nsamples=(16, 16, 8, 4),
                         sa_mlps=((16, 32), (32, 32), (32, 64), (64, 64)), fp_mlps=((64,), (32,), (32,), (32,)))
    pointnet2 = make_model_folder(tmp_path / "pointnet2", backbone="pointnet2", pointnet2=spec)
    found = 0
    for model in (open_model("indoor-synthetic"), open_model(pointnet2), open_model(model_folder)):
        fast, t_fast = segment_scan(scan, model, SegmentOptions())
        padded, _ = segment_scan(scan, model, SegmentOptions(pad_blocks=True))
        assert t_fast["kept"] < t_fast["blocks"] * model.blocks.num_points  # some windows are padded
        assert (fast.instance == padded.instance).all() and (fast.semantic == padded.semantic).all()
        np.testing.assert_allclose(fast.score, padded.score, rtol=1e-5)
        found += len(fast.instances)
    assert found > 0
