"""Loaders read tiny fixtures in each dataset's native layout; specs and room splits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from icm3d_cli.data.classes import S3DIS_CLASSES, SCANNET20_CLASSES, TABLETOP_CLASSES
from icm3d_cli.data.datasets import open_dataset, split_by_room
from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.scan import Scan

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet50k"
CHAIR, CEILING = 5, 22  # NYU40 ids: chair is a benchmark class, ceiling is not


def _write_preprocessed(folder: Path, scene: str, n: int = 50, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    vert = np.concatenate([rng.uniform(-2, 2, (n, 3)), rng.integers(0, 256, (n, 3))], axis=1).astype(np.float32)
    sem = np.array([0, 1, 2, CHAIR, CEILING] * (n // 5), dtype=np.uint32)
    ins = np.array([0, 1, 2, 3, 4] * (n // 5), dtype=np.uint32)
    np.save(folder / f"{scene}_vert.npy", vert)
    np.save(folder / f"{scene}_sem_label.npy", sem)
    np.save(folder / f"{scene}_ins_label.npy", ins)


def test_scannet_preprocessed_fixture(tmp_path):
    for scene in ("scene0001_00", "scene0001_01", "scene0002_00"):
        _write_preprocessed(tmp_path, scene)
    ds = open_dataset(f"scannet:{tmp_path}")
    assert [s.name for s in ds.scenes] == ["scene0001_00", "scene0001_01", "scene0002_00"]
    assert ds.rooms == ["scene0001", "scene0002"] and ds.class_names == SCANNET20_CLASSES
    scan = ds.scenes[0].load()
    assert scan.xyz.dtype == np.float32 and scan.rgb.dtype == np.uint8
    np.testing.assert_array_equal(scan.semantic[:5], [-1, 0, 1, SCANNET20_CLASSES.index("chair"), -1])
    np.testing.assert_array_equal(scan.instance[:5], [0, 1, 2, 3, 4])
    assert scan.class_names == list(SCANNET20_CLASSES)


def test_scannet_preprocessed_missing_labels(tmp_path):
    _write_preprocessed(tmp_path, "scene0003_00")
    (tmp_path / "scene0003_00_ins_label.npy").unlink()
    ds = open_dataset(f"scannet:{tmp_path}")
    with pytest.raises(InputError, match="ins_label"):
        ds.scenes[0].load()


@pytest.mark.skipif(not SHARED.is_dir(), reason=f"shared ScanNet data not found at {SHARED}")
def test_scannet_preprocessed_shared_data():
    ds = open_dataset(f"scannet:{SHARED}")
    assert len(ds) == 17 and len(ds.rooms) == 8
    train, val = split_by_room(ds, val_fraction=0.25)
    assert set(train.rooms).isdisjoint(val.rooms) and len(train) + len(val) == 17 and len(val.rooms) == 2
    assert [r.name for r in ds.scenes_in(["scene0006", "scene0007"])] == ["scene0006_00", "scene0006_01", "scene0006_02", "scene0007_00"]
    assert len(ds.scenes_in(["scene000"])) == 17 and ds.scenes_in([]) == ds.scenes
    for ref in ds.scenes[:3]:
        scan = ref.load()
        assert scan.num_points == 50_000
        assert scan.semantic.min() >= -1 and scan.semantic.max() < 20
        # unannotated points: no instance, ignored class; an instance has one class
        raw_sem = np.load(SHARED / f"{ref.name}_sem_label.npy")
        assert (scan.semantic[raw_sem == 0] == -1).all()
        for inst in np.unique(scan.instance[scan.instance > 0])[:20]:
            assert len(np.unique(scan.semantic[scan.instance == inst])) == 1
        names = {SCANNET20_CLASSES[i] for i in np.unique(scan.semantic) if i >= 0}
        assert {"wall", "floor"} <= names and len(names) >= 5
        assert 2.0 < float(np.ptp(scan.xyz[:, 2])) < 5.0  # z up, a room's height


def _write_original(root: Path) -> None:
    scene = root / "scans" / "scene0005_00"
    scene.mkdir(parents=True)
    n = 8
    verts = np.zeros(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")])
    verts["x"] = np.arange(n)
    verts["red"] = 200
    PlyData([PlyElement.describe(verts, "vertex")]).write(str(scene / "scene0005_00_vh_clean_2.ply"))
    segs = [10, 10, 11, 11, 12, 12, 13, 14]
    (scene / "scene0005_00_vh_clean_2.0.010000.segs.json").write_text(json.dumps({"segIndices": segs}))
    groups = [
        {"objectId": 0, "label": "office chair", "segments": [10, 12]},
        {"objectId": 1, "label": "wall", "segments": [11]},
        {"objectId": 2, "label": "lamp", "segments": [13, 99]},
    ]
    (scene / "scene0005_00.aggregation.json").write_text(json.dumps({"segGroups": groups}))
    (scene / "scene0005_00.txt").write_text("axisAlignment = 0 -1 0 1  1 0 0 2  0 0 1 3  0 0 0 1\n")
    (root / "scannetv2-labels.combined.tsv").write_text(
        "id\traw_category\tcategory\tcount\tnyu40id\n1\twall\twall\t1\t1\n2\toffice chair\tchair\t1\t5\n3\tlamp\tlamp\t1\t35\n"
    )


def test_scannet_original_fixture(tmp_path):
    _write_original(tmp_path)
    ds = open_dataset(f"scannet:{tmp_path}")
    assert [s.name for s in ds.scenes] == ["scene0005_00"]
    scan = ds.scenes[0].load()
    chair, wall = SCANNET20_CLASSES.index("chair"), SCANNET20_CLASSES.index("wall")
    np.testing.assert_array_equal(scan.instance, [1, 1, 2, 2, 1, 1, 3, 0])
    np.testing.assert_array_equal(scan.semantic, [chair, chair, wall, wall, chair, chair, -1, -1])
    # axis alignment: (x, 0, 0) -> (1, x + 2, 3)
    np.testing.assert_allclose(scan.xyz, np.stack([np.ones(8), np.arange(8) + 2, np.full(8, 3)], 1), atol=1e-6)
    assert (scan.rgb[:, 0] == 200).all()


def test_scannet_original_needs_label_table(tmp_path):
    _write_original(tmp_path)
    (tmp_path / "scannetv2-labels.combined.tsv").unlink()
    with pytest.raises(InputError, match="scannetv2-labels"):
        open_dataset(f"scannet:{tmp_path}")


def _write_s3dis(root: Path) -> None:
    ann = root / "Area_1" / "office_1" / "Annotations"
    ann.mkdir(parents=True)
    (ann / "chair_1.txt").write_text("0 0 0 10 20 30\n0.1 0 0 10 20 30\n")
    (ann / "stairs_1.txt").write_text("1 1 1 0 0 0\n")
    (ann / "wall_1.txt").write_text("2 2 2 255 255 255\n2 2 3 255 255 255\n2 2 4 255 255 255\n")
    ann2 = root / "Area_2" / "hallway_1" / "Annotations"
    ann2.mkdir(parents=True)
    (ann2 / "floor_1.txt").write_bytes(b"5 5 0 1 2 3\n5 6 0 1 2 3\x10\n")  # a stray byte, as in S3DIS


def test_s3dis_fixture(tmp_path):
    _write_s3dis(tmp_path)
    ds = open_dataset(f"s3dis:{tmp_path}")
    assert ds.rooms == ["Area_1/office_1", "Area_2/hallway_1"] and ds.class_names == S3DIS_CLASSES
    scan = ds.scenes[0].load()
    np.testing.assert_array_equal(scan.instance, [1, 1, 2, 3, 3, 3])
    idx = S3DIS_CLASSES.index
    np.testing.assert_array_equal(scan.semantic, [idx("chair")] * 2 + [idx("clutter")] + [idx("wall")] * 3)
    np.testing.assert_array_equal(scan.rgb[0], [10, 20, 30])
    hall = ds.scenes[1].load()
    assert hall.num_points == 2 and (hall.semantic == idx("floor")).all()
    train, val = split_by_room(ds, val_rooms=["Area_2"])
    assert train.rooms == ["Area_1/office_1"] and val.rooms == ["Area_2/hallway_1"]


def test_s3dis_unknown_class(tmp_path):
    _write_s3dis(tmp_path)
    (tmp_path / "Area_1" / "office_1" / "Annotations" / "robot_1.txt").write_text("0 0 0 0 0 0\n")
    with pytest.raises(InputError, match="robot"):
        open_dataset(f"s3dis:{tmp_path}").scenes[0].load()


def _labelled(n: int, classes: list[str] | None, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    return Scan(
        xyz=rng.uniform(0, 1, (n, 3)).astype(np.float32),
        semantic=(np.arange(n) % 3).astype(np.int32),
        instance=(np.arange(n) % 5).astype(np.int32),
        class_names=classes,
    )


def test_folder_with_classes_txt(tmp_path):
    from icm3d_cli.io import write_scan

    write_scan(tmp_path / "scene0007_00.ply", _labelled(20, None))
    write_scan(tmp_path / "scene0007_01.ply", _labelled(30, None, 1))
    (tmp_path / "office").mkdir()
    write_scan(tmp_path / "office" / "a.npz", _labelled(10, ["wall", "chair", "table"]))
    (tmp_path / "classes.txt").write_text("# my classes\nwall\nchair\n\ntable\n")
    ds = open_dataset(f"folder:{tmp_path}")
    assert ds.class_names == ("wall", "chair", "table")
    assert {s.name: s.room for s in ds.scenes} == {"office/a": "office", "scene0007_00": "scene0007", "scene0007_01": "scene0007"}
    scan = next(s for s in ds.scenes if s.name == "scene0007_01").load()
    assert scan.num_points == 30 and scan.class_names == ["wall", "chair", "table"]
    np.testing.assert_array_equal(scan.instance, np.arange(30) % 5)


def test_folder_of_pcd_and_las_scans(tmp_path):
    """PCD files with label fields and LAS files with instance/semantic extra bytes (as the LAS
    export writes them) are training scans too; a LAS file's own classification is no class."""
    laspy = pytest.importorskip("laspy")
    from icm3d_cli.io import write_scan

    write_scan(tmp_path / "a.pcd", _labelled(40, None))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = [0.001] * 3
    header.add_extra_dims([laspy.ExtraBytesParams(name=k, type=np.int32) for k in ("instance", "semantic")])
    las = laspy.LasData(header)
    las.x, las.y, las.z = np.random.default_rng(1).random((3, 25))
    las.instance, las.semantic = np.arange(25, dtype=np.int32) % 5, np.arange(25, dtype=np.int32) % 3
    las.classification = np.full(25, 2, np.uint8)  # ASPRS ground: not a label
    las.write(str(tmp_path / "b.las"))
    plain = laspy.LasData(laspy.LasHeader(point_format=6, version="1.4"))
    plain.x, plain.y, plain.z = np.zeros((3, 4))
    if laspy.LazBackend.detect_available():
        plain.write(str(tmp_path / "sub_plain.laz"))  # no labels at all
    (tmp_path / "classes.txt").write_text("wall\nchair\ntable\n")
    ds = open_dataset(f"folder:{tmp_path}")
    by_name = {s.name: s for s in ds.scenes}
    assert set(by_name) >= {"a", "b"}
    a, b = by_name["a"].load(), by_name["b"].load()
    np.testing.assert_array_equal(a.instance, np.arange(40) % 5)
    np.testing.assert_array_equal(b.semantic, np.arange(25) % 3)
    if "sub_plain" in by_name:
        with pytest.raises(InputError, match="has no instance and semantic labels"):
            by_name["sub_plain"].load()


def test_folder_leaves_out_segment_outputs_and_says_so(tmp_path, caplog):
    """``X.icm3d.ply`` beside ``X.ply`` (segment's default place) holds predictions: training on
    them as ground truth would teach the model its own mistakes and leak held-out rooms."""
    from icm3d_cli.io import write_scan

    (tmp_path / "classes.txt").write_text("wall\nchair\ntable\n")
    write_scan(tmp_path / "a.ply", _labelled(20, None))
    write_scan(tmp_path / "a.icm3d.ply", _labelled(20, None, 1))
    (tmp_path / "room").mkdir()
    write_scan(tmp_path / "room" / "b.icm3d.ply", _labelled(20, None, 2))
    with caplog.at_level("WARNING"):
        ds = open_dataset(f"folder:{tmp_path}")
    assert [s.name for s in ds.scenes] == ["a"]
    assert "2 icm3d output file(s) skipped" in caplog.text and "-o OUT_DIR" in caplog.text


def test_folder_class_names_from_files_and_bad_labels(tmp_path):
    from icm3d_cli.io import write_scan

    write_scan(tmp_path / "a.npz", _labelled(12, ["floor", "box", "mug"]))
    bad = _labelled(12, ["floor", "box", "mug"])
    bad.semantic[3] = 7
    write_scan(tmp_path / "b.npz", bad)
    unlabelled = Scan(xyz=np.zeros((4, 3), np.float32))
    write_scan(tmp_path / "c.ply", unlabelled)
    ds = open_dataset(f"folder:{tmp_path}")
    assert ds.class_names == ("floor", "box", "mug")
    assert ds.scenes[0].load().num_points == 12
    with pytest.raises(InputError, match="semantic label 7"):
        ds.scenes[1].load()
    with pytest.raises(InputError, match="no instance and semantic"):
        ds.scenes[2].load()


def test_folder_without_any_class_list(tmp_path):
    from icm3d_cli.io import write_scan

    write_scan(tmp_path / "a.ply", _labelled(5, None))
    with pytest.raises(InputError, match="classes.txt"):
        open_dataset(f"folder:{tmp_path}")


def test_synthetic_spec():
    ds = open_dataset("synthetic:tabletop:3", seed=2)
    assert len(ds) == 3 and ds.class_names == TABLETOP_CLASSES and len(ds.rooms) == 3
    assert "table" in ds.stuff
    assert len(open_dataset("synthetic:indoor")) == 64


def test_synthetic_spec_settings_reach_the_generator():
    from icm3d_cli.data.synthetic import generate_scan

    assert open_dataset("synthetic:indoor:1").scenes[0].load().num_points == generate_scan("indoor", 0, 0).num_points
    sparse = open_dataset("synthetic:indoor:4:num_points=20000")
    crowded = open_dataset("synthetic:indoor:4:furniture_per_m2=2,num_points=20000")

    def objects(ds) -> int:
        return sum(len(np.unique(ref.load().instance)) for ref in ds.scenes)

    assert all(ref.load().num_points == 20000 for ref in crowded.scenes[:1])
    assert objects(crowded) > objects(sparse)
    matched = open_dataset("synthetic:indoor:1:matched_colours=1,num_points=20000").scenes[0].load()
    np.testing.assert_array_equal(matched.rgb, generate_scan("indoor", 0, 0, num_points=20000, matched_colours=1.0).rgb)
    cut = open_dataset("synthetic:indoor:1:partial_height=1,num_points=20000").scenes[0].load()
    np.testing.assert_array_equal(cut.xyz, generate_scan("indoor", 0, 0, num_points=20000, partial_height=1.0).xyz)
    assert cut.num_points < 20000
    cluttered = open_dataset("synthetic:indoor:1:clutter=1.5,num_points=20000").scenes[0].load()
    np.testing.assert_array_equal(cluttered.semantic, generate_scan("indoor", 0, 0, num_points=20000, clutter=1.5).semantic)
    assert (cluttered.semantic < 0).any()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("scannet", "KIND:ARGUMENT"),
        ("mnist:/tmp", "unknown kind 'mnist'"),
        ("synthetic:outdoor", "unknown synthetic kind 'outdoor'"),
        ("synthetic:indoor:many", "positive integer"),
        ("synthetic:indoor:4:colour=red", "unknown synthetic indoor setting 'colour=red'"),
        ("synthetic:indoor:4:furniture_per_m2", "unknown synthetic indoor setting"),
        ("synthetic:indoor:4:furniture_per_m2=lots", "must be a float"),
        ("synthetic:indoor:4:furniture_per_m2=-1", "must be positive"),
        ("synthetic:tabletop:4:furniture_per_m2=1", "unknown synthetic tabletop setting"),
        ("synthetic:indoor:4:num_points=0", "must be positive"),
        ("synthetic:indoor:4:matched_colours=1.5", "probability"),
        ("synthetic:indoor:4:partial_height=2", "partial_height is a probability"),
        ("scannet:/no/such/folder", "no such folder"),
        ("folder:", "KIND:ARGUMENT"),
    ],
)
def test_bad_specs(spec, message):
    with pytest.raises(UsageError, match=message):
        open_dataset(spec)


def test_empty_folders_are_usage_errors(tmp_path):
    for kind in ("scannet", "s3dis", "folder"):
        with pytest.raises(UsageError, match=str(tmp_path)):
            open_dataset(f"{kind}:{tmp_path}")


def test_split_by_room_fraction_and_errors(tmp_path):
    for i in range(10):
        for j in range(3):
            _write_preprocessed(tmp_path, f"scene{i:04d}_{j:02d}", n=5)
    ds = open_dataset(f"scannet:{tmp_path}")
    train, val = split_by_room(ds, val_fraction=0.3, seed=1)
    assert len(val.rooms) == 3 and len(train.rooms) == 7 and set(train.rooms).isdisjoint(val.rooms)
    assert all(len([s for s in val.scenes if s.room == r]) == 3 for r in val.rooms)
    again = split_by_room(ds, val_fraction=0.3, seed=1)[1]
    assert again.rooms == val.rooms
    assert any(split_by_room(ds, val_fraction=0.3, seed=s)[1].rooms != val.rooms for s in range(2, 6))
    with pytest.raises(UsageError, match="scene0099"):
        split_by_room(ds, val_rooms=["scene0099"])
    with pytest.raises(UsageError, match="fraction"):
        split_by_room(ds, val_fraction=1.5)
