"""Every cloud export format, written through the CLI and read back by another library."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.data.classes import INDOOR_CLASSES
from icm3d_cli.io import read_scan, write_scan
from icm3d_cli.scan import Scan, Segmentation

runner = CliRunner()
CHAIR, DESK, CEILING = INDOOR_CLASSES.index("chair"), INDOOR_CLASSES.index("desk"), INDOOR_CLASSES.index("ceiling")


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_instances_one_ply_each_and_an_index(labelled, tmp_path):
    from plyfile import PlyData

    path, scan, seg = labelled
    assert run("export", path, "--to", "instances", "-o", tmp_path / "out").exit_code == 0
    folder = tmp_path / "out" / "room.instances"
    index = json.loads((folder / "index.json").read_text())
    assert [r["id"] for r in index["instances"]] == [1, 2, 3]
    assert [r["class_name"] for r in index["instances"]] == ["chair", "desk", "ceiling"]
    for row in index["instances"]:
        vertex = PlyData.read(str(folder / row["file"]))["vertex"]
        mask = seg.instance == row["id"]
        assert row["num_points"] == len(vertex.data) == mask.sum()
        assert np.array_equal(np.c_[vertex["x"], vertex["y"], vertex["z"]], scan.xyz[mask])
        assert np.array_equal(vertex["intensity"], scan.extra["intensity"][mask])
        assert (vertex["instance"] == row["id"]).all()


def test_scannet_submission_layout(labelled, tmp_path):
    path, _, seg = labelled
    result = run("export", path, "--to", "scannet", "-o", tmp_path / "sub")
    assert result.exit_code == 0
    lines = (tmp_path / "sub" / "room.txt").read_text().splitlines()
    assert len(lines) == 2  # the ceiling has no ScanNet id and is left out, and the user is told so
    assert [line.split()[0] for line in lines] == ["pred_mask/room_1.txt", "pred_mask/room_2.txt"]
    assert "1 of 3 instances left out" in result.stderr and "(ceiling 1)" in result.stderr
    assert "(2 instances)" in result.stderr
    ids = {}
    for line in lines:
        mask_file, label, score = line.split()
        mask = np.loadtxt(tmp_path / "sub" / mask_file, dtype=np.int64)
        assert mask.shape == (len(seg.instance),) and set(np.unique(mask)) <= {0, 1}
        inst = int(np.unique(seg.instance[mask == 1])[0])
        assert (mask == (seg.instance == inst)).all()
        ids[inst] = (int(label), float(score))
    assert ids[1] == (5, pytest.approx(0.9)) and ids[2][0] == 14  # chair -> NYU40 5, desk -> 14
    label_map = tmp_path / "map.txt"
    label_map.write_text("# custom ids\nchair 99\nceiling=77\n")
    assert run("export", path, "--to", "scannet", "-o", tmp_path / "sub2", "--label-map", label_map).exit_code == 0
    labels = sorted(int(line.split()[1]) for line in (tmp_path / "sub2" / "room.txt").read_text().splitlines())
    assert labels == [14, 77, 99]  # the map's ids for chair and ceiling; the desk keeps its own


def test_scannet_files_are_named_for_the_benchmark_script_and_score_only_its_classes(labelled, tmp_path):
    """A ScanNet scan's files take its scene id (the script pairs them with ground truth by name),
    other names lose their whitespace (the script splits lines on it), masks are named by instance
    id, and wall / floor instances, which the benchmark does not score, are left out like the ceiling."""
    path, scan, seg = labelled
    semantic = seg.semantic.copy()
    semantic[seg.instance == 2] = INDOOR_CLASSES.index("wall")  # the desk becomes a wall instance
    for stem in ("scene0011_00_vh_clean_2", "my room"):
        write_scan(tmp_path / f"{stem}.icm3d.ply", scan, Segmentation(seg.instance, semantic, seg.score))
        (tmp_path / f"{stem}.icm3d.json").write_text(json.dumps({"classes": list(INDOOR_CLASSES)}))
    result = run("export", tmp_path / "scene0011_00_vh_clean_2.icm3d.ply", tmp_path / "my room.icm3d.ply",
                 "--to", "scannet", "-o", tmp_path / "sub")
    assert result.exit_code == 0, result.stderr
    assert "2 of 3 instances left out" in result.stderr and "(ceiling 1, wall 1)" in result.stderr
    for name in ("scene0011_00", "my_room"):
        lines = (tmp_path / "sub" / f"{name}.txt").read_text().splitlines()
        assert lines == [f"pred_mask/{name}_1.txt 5 0.900000"]  # the chair, instance 1
        mask = np.loadtxt(tmp_path / "sub" / "pred_mask" / f"{name}_1.txt", dtype=np.int64)
        assert (mask == (seg.instance == 1)).all()
    label_map = tmp_path / "map.txt"
    label_map.write_text("chair 5\nwall 1\n")
    mapped = run("export", tmp_path / "my room.icm3d.ply", "--to", "scannet", "-o", tmp_path / "sub2", "--label-map", label_map)
    assert mapped.exit_code == 0 and "does not score: 1 (it scores 3 4 5" in mapped.stderr
    assert len((tmp_path / "sub2" / "my_room.txt").read_text().splitlines()) == 2  # asked for: written


def test_scannet_without_class_names_asks_for_them(labelled, tmp_path):
    path, _, _ = labelled
    (tmp_path / "room.icm3d.json").unlink()  # no summary beside it, no class names in the PLY
    result = run("export", path, "--to", "scannet", "-o", tmp_path / "sub")
    assert result.exit_code == 2 and "class names are unknown" in result.stderr and "--classes" in result.stderr
    classes = tmp_path / "classes.txt"
    classes.write_text("\n".join(INDOOR_CLASSES) + "\n")
    assert run("export", path, "--to", "scannet", "-o", tmp_path / "sub", "--classes", classes).exit_code == 0
    assert len((tmp_path / "sub" / "room.txt").read_text().splitlines()) == 2  # chair and desk, as with the summary


def test_a_corrupt_summary_is_an_input_error_not_silently_lost_class_names(labelled, tmp_path):
    path, _, _ = labelled
    (tmp_path / "room.icm3d.json").write_text("{bad")
    result = run("export", path, "--to", "s3dis", "-o", tmp_path / "sub")
    assert result.exit_code == 3 and "cannot read the summary beside it, room.icm3d.json" in result.stderr
    assert not (tmp_path / "sub" / "room").exists()
    classes = tmp_path / "classes.txt"
    classes.write_text("\n".join(INDOOR_CLASSES) + "\n")
    named = run("export", path, "--to", "s3dis", "-o", tmp_path / "sub", "--classes", classes)
    assert named.exit_code == 0 and "the class names come from --classes" in named.stderr
    assert (tmp_path / "sub" / "room" / "Annotations" / "chair_1.txt").is_file()


def test_export_without_a_format_says_it_is_required(labelled):
    result = run("export", labelled[0])
    assert result.exit_code == 2 and "--to FORMAT is required" in result.stderr


def test_s3dis_annotations(labelled, tmp_path):
    path, scan, seg = labelled
    assert run("export", path, "--to", "s3dis", "-o", tmp_path).exit_code == 0
    room = tmp_path / "room"
    names = sorted(p.name for p in (room / "Annotations").iterdir())
    # desk is S3DIS "table"; the points of no instance (and no class) are clutter, as S3DIS has them
    assert names == ["ceiling_1.txt", "chair_1.txt", "clutter_1.txt", "table_1.txt"]
    rows = np.concatenate([np.loadtxt(room / "Annotations" / name) for name in names])
    assert len(rows) == scan.num_points  # every point in one annotation: loaders rebuild the room from them
    assert np.loadtxt(room / "Annotations" / "clutter_1.txt").shape == ((seg.instance == 0).sum(), 6)
    chair = np.loadtxt(room / "Annotations" / "chair_1.txt")
    assert chair.shape == ((seg.instance == 1).sum(), 6)
    assert np.allclose(chair[:, :3], scan.xyz[seg.instance == 1], atol=1e-6)
    assert np.array_equal(chair[:, 3:], scan.rgb[seg.instance == 1])
    assert np.loadtxt(room / "room.txt").shape == (scan.num_points, 6)


def test_las_with_classification_and_instance_extra_bytes(labelled, tmp_path):
    laspy = pytest.importorskip("laspy")
    path, scan, seg = labelled
    assert run("export", path, "--to", "las", "-o", tmp_path).exit_code == 0
    las = laspy.read(str(tmp_path / "room.las"))
    assert str(las.header.version) == "1.4"
    assert np.allclose(np.c_[las.x, las.y, las.z], scan.xyz, atol=1e-4)
    assert np.array_equal(np.asarray(las.instance), seg.instance)
    assert np.array_equal(np.asarray(las.semantic), seg.semantic)
    assert np.allclose(np.asarray(las.score), seg.score)
    expected = np.where(seg.semantic >= 0, 64 + seg.semantic, 1)
    assert np.array_equal(np.asarray(las.classification), expected)
    assert np.array_equal(np.asarray(las.red) // 257, scan.rgb[:, 0])
    label_map = tmp_path / "codes.json"
    label_map.write_text(json.dumps({"chair": 10, str(DESK): 11}))
    assert run("export", path, "--to", "las", "-o", tmp_path / "m", "--label-map", label_map).exit_code == 0
    las = laspy.read(str(tmp_path / "m" / "room.las"))
    assert set(np.unique(np.asarray(las.classification)[seg.instance == 1])) == {10, 11}  # stray desk votes
    assert run("export", path, "--to", "laz", "-o", tmp_path / "z", "--label-map", label_map).exit_code == 0
    laz = laspy.read(str(tmp_path / "z" / "room.laz"))
    assert laz.header.are_points_compressed and (tmp_path / "z" / "room.laz").stat().st_size < (tmp_path / "m" / "room.las").stat().st_size
    for name in ("X", "Y", "Z", "classification", "instance", "semantic", "score", "red"):
        assert np.array_equal(np.asarray(laz[name]), np.asarray(las[name])), name



def test_las_keeps_the_input_fields_and_never_replaces_the_source_scan(tmp_path):
    """A LAS scan segmented beside itself: exporting to LAS keeps its standard dimensions and
    extra bytes (the original classification as input_classification), and an export beside
    it, which would be named like the scan, is refused even with --overwrite."""
    laspy = pytest.importorskip("laspy")
    rng = np.random.default_rng(3)
    n = 500
    header = laspy.LasHeader(point_format=3, version="1.4")
    header.offsets, header.scales = [500000.0, 5000000.0, 0.0], [0.001] * 3
    header.add_extra_dims([laspy.ExtraBytesParams(name="reflect", type=np.float32)])
    wkt = 'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84"],UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(wkt))
    header.global_encoding.wkt = True
    src = laspy.LasData(header)
    src.x, src.y, src.z = (rng.random((n, 3)) * [5, 4, 2] + [500123.4, 5000456.7, 300.0]).T
    src.intensity = np.arange(n, dtype=np.uint16)
    src.gps_time = np.arange(n) * 0.5
    src.return_number = 1 + np.arange(n) % 3
    src.classification = (np.arange(n) % 5).astype(np.uint8)
    src.reflect = rng.random(n).astype(np.float32)
    src.scan_angle_rank = (np.arange(n) % 61 - 30).astype(np.int8)  # whole degrees (formats 0-5)
    colours = rng.integers(0, 65536, (n, 3)).astype(np.uint16)  # 16-bit: the labelled PLY holds 8
    src.red, src.green, src.blue = colours.T
    scan_path = tmp_path / "site.las"
    src.write(str(scan_path))
    before = scan_path.read_bytes()
    instance = (np.arange(n) // 100).astype(np.int32)
    from icm3d_cli.io import read_scan

    write_scan(tmp_path / "site.icm3d.ply", read_scan(scan_path),
               Segmentation(instance, np.where(instance > 0, CHAIR, -1).astype(np.int32), np.full(n, 0.5, np.float32)))
    (tmp_path / "site.icm3d.json").write_text(json.dumps({"input": str(scan_path), "classes": list(INDOOR_CLASSES)}))
    for extra in ([], ["--overwrite"]):  # beside the scan it came from: named X.icm3d.las, never X.las
        beside = run("export", tmp_path / "site.icm3d.ply", "--to", "las", *extra)
        assert beside.exit_code == 0 and (tmp_path / "site.icm3d.las").is_file()
        assert scan_path.read_bytes() == before
    assert run("export", tmp_path / "site.icm3d.ply", "--to", "las", "-o", tmp_path / "out").exit_code == 0
    las = laspy.read(str(tmp_path / "out" / "site.las"))
    assert np.abs(np.asarray(las.x) - np.asarray(src.x)).max() < 1e-6
    # the source's grid and coordinate system: the same integers, the same WKT
    assert list(las.header.scales) == [0.001] * 3 and list(las.header.offsets) == [500000.0, 5000000.0, 0.0]
    assert np.array_equal(np.asarray(las.X), np.asarray(laspy.read(str(scan_path)).X))
    crs = [v for v in las.header.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert len(crs) == 1 and crs[0].string.rstrip("\0") == wkt and las.header.global_encoding.wkt
    for name in ("intensity", "gps_time", "return_number", "reflect"):
        assert np.array_equal(np.asarray(las[name]), np.asarray(src[name])), name
    assert np.array_equal(np.asarray(las.input_classification), np.asarray(src.classification))
    assert np.array_equal(np.asarray(las.scan_angle), np.rint(np.asarray(src.scan_angle_rank) / 0.006))  # 0.006 deg steps
    assert not any("scan_angle" in d for d in las.point_format.extra_dimension_names)  # format 7's own field
    assert np.array_equal(np.asarray(las.instance), instance)
    # the source's 16-bit colours, not the labelled cloud's 8 bits scaled back up
    assert np.array_equal(np.stack([np.asarray(las[c]) for c in ("red", "green", "blue")], axis=1), colours)

def test_las_of_a_large_millimetre_site_takes_a_coarser_grid(tmp_path):
    """A 300 m site in millimetres (no LAS source) does not fit 0.1 mm in 32-bit integers: the
    export takes the finest power of ten that fits, and the coordinates round-trip at it."""
    laspy = pytest.importorskip("laspy")
    rng = np.random.default_rng(5)
    xyz = rng.random((400, 3)) * [300000.0, 20000.0, 5000.0]
    instance = (np.arange(400) // 100).astype(np.int32)
    write_scan(tmp_path / "hall.icm3d.ply", Scan(xyz=xyz),
               Segmentation(instance, np.where(instance > 0, CHAIR, -1).astype(np.int32), np.full(400, 0.5, np.float32)))
    result = run("export", tmp_path / "hall.icm3d.ply", "--to", "las", "-o", tmp_path / "out", "--classes", _classes(tmp_path))
    assert result.exit_code == 0, result.stderr
    las = laspy.read(str(tmp_path / "out" / "hall.las"))
    assert list(las.header.scales) == pytest.approx([1e-3, 1e-4, 1e-4])
    assert np.abs(np.c_[las.x, las.y, las.z] - xyz).max() <= 5e-4 + 1e-9


def _classes(folder: Path) -> Path:
    path = folder / "classes.txt"
    path.write_text("\n".join(INDOOR_CLASSES) + "\n")
    return path


def test_pcd_npz_csv_and_colored_ply_read_back(labelled, tmp_path):
    import open3d as o3d
    from plyfile import PlyData

    from icm3d_cli.render import label_colours

    path, scan, seg = labelled
    for fmt in ("pcd", "npz", "csv", "colored-ply"):
        result = run("export", path, "--to", fmt, "-o", tmp_path / "o")
        assert result.exit_code == 0, result.stderr
    pcd = o3d.t.io.read_point_cloud(str(tmp_path / "o" / "room.pcd"))
    assert np.allclose(pcd.point.positions.numpy(), scan.xyz)
    assert np.array_equal(pcd.point.instance.numpy().ravel(), seg.instance)
    header = (tmp_path / "o" / "room.pcd").read_bytes()[:400].decode("ascii", "replace").splitlines()
    fields = next(h.split()[1:] for h in header if h.startswith("FIELDS"))
    types = next(h.split()[1:] for h in header if h.startswith("TYPE"))
    assert types[fields.index("label")] == "U" and types[fields.index("instance")] == "I"  # PCL's uint32 label
    assert np.array_equal(pcd.point.label.numpy().ravel(), seg.instance)
    assert np.array_equal(read_scan(tmp_path / "o" / "room.pcd").semantic, seg.semantic)  # semantic, not label, read back
    npz = np.load(tmp_path / "o" / "room.npz")
    assert np.array_equal(npz["instance"], seg.instance) and np.array_equal(npz["semantic"], seg.semantic)
    assert npz["class_names"].tolist() == list(INDOOR_CLASSES)  # from the summary: the file evaluates alone
    assert np.array_equal(npz["xyz"], scan.xyz) if "xyz" in npz else np.array_equal(npz["x"], scan.xyz[:, 0])
    header = (tmp_path / "o" / "room.csv").read_text().splitlines()[0].split(",")
    table = np.loadtxt(tmp_path / "o" / "room.csv", delimiter=",", skiprows=1)
    assert header[:3] == ["x", "y", "z"] and header[-3:] == ["instance", "semantic", "score"]
    assert np.array_equal(table[:, :3], scan.xyz)  # 17 significant digits: exact
    assert np.array_equal(table[:, header.index("instance")], seg.instance)
    assert np.allclose(table[:, header.index("intensity")], scan.extra["intensity"])
    vertex = PlyData.read(str(tmp_path / "o" / "room.colored.ply"))["vertex"]
    rgb = np.c_[vertex["red"], vertex["green"], vertex["blue"]]
    assert np.array_equal(rgb, label_colours(seg.instance))
    assert np.array_equal(np.c_[vertex["input_red"], vertex["input_green"], vertex["input_blue"]], scan.rgb)


def test_bad_inputs_existing_outputs_and_usage(labelled, tmp_path):
    path, scan, _ = labelled
    unlabelled = tmp_path / "plain.ply"
    write_scan(unlabelled, scan)
    assert run("export", unlabelled, "--to", "npz").exit_code == 3
    mixed = run("export", unlabelled, path, "--to", "npz", "-o", tmp_path / "x")
    assert mixed.exit_code == 1 and (tmp_path / "x" / "room.npz").is_file() and "plain.ply" in mixed.stderr
    again = run("export", path, "--to", "npz", "-o", tmp_path / "x")
    assert again.exit_code == 2 and "--overwrite" in again.stderr
    assert run("export", path, "--to", "npz", "-o", tmp_path / "x", "--overwrite").exit_code == 0
    assert run("export", path, "--to", "gltf").exit_code == 2
    assert run("export", path, "--to", "onnx").exit_code == 2
    assert run("export", "--to", "npz").exit_code == 2
    folder = run("export", tmp_path, "--to", "csv", "-o", tmp_path / "f")  # a folder: its *.icm3d.* clouds
    assert folder.exit_code == 0 and (tmp_path / "f" / "room.csv").is_file() and not (tmp_path / "f" / "plain.csv").exists()


def test_pcd_is_made_for_pcl_float32_coordinates_and_a_uint32_instance_label(tmp_path):
    """PCL's point types (and Open3D's legacy reader) take float32 coordinates and a uint32
    ``label``: a double cloud that float32 keeps within 0.1 mm is written as float32, a ``label``
    of the input's own is kept as ``input_label``; a georeferenced one stays double, warned."""
    import open3d as o3d

    rng = np.random.default_rng(4)
    n = 300
    instance = (np.arange(n) // 100).astype(np.int32)
    seg = Segmentation(instance, np.where(instance > 0, CHAIR, -1).astype(np.int32), np.full(n, 0.5, np.float32))
    own_label = rng.integers(0, 5, n).astype(np.int32)
    room = Scan(xyz=np.round(rng.random((n, 3)) * [6.0, 5.0, 3.0], 3), extra={"label": own_label})
    write_scan(tmp_path / "room.icm3d.ply", room, seg)
    result = run("export", tmp_path / "room.icm3d.ply", "--to", "pcd", "-o", tmp_path / "o")
    assert result.exit_code == 0 and "as doubles" not in result.stderr
    header = (tmp_path / "o" / "room.pcd").read_bytes()[:400].decode("ascii", "replace").splitlines()
    fields = next(h.split()[1:] for h in header if h.startswith("FIELDS"))
    types = next(h.split()[1:] for h in header if h.startswith("TYPE"))
    sizes = next(h.split()[1:] for h in header if h.startswith("SIZE"))
    assert sizes[:3] == ["4"] * 3 and types[fields.index("label")] == "U" and "input_label" in fields
    legacy = o3d.io.read_point_cloud(str(tmp_path / "o" / "room.pcd"))  # reads double coordinates as zeros
    assert np.abs(np.asarray(legacy.points) - room.xyz).max() <= 1e-4
    back = o3d.t.io.read_point_cloud(str(tmp_path / "o" / "room.pcd"))
    assert np.array_equal(back.point.label.numpy().ravel(), instance)
    assert np.array_equal(back.point.input_label.numpy().ravel(), own_label)

    site = Scan(xyz=rng.random((n, 3)) * 10 + [512345.678, 5412349.886, 300.0])  # UTM: float32 is 0.5 m apart
    write_scan(tmp_path / "site.icm3d.ply", site, seg)
    result = run("export", tmp_path / "site.icm3d.ply", "--to", "pcd", "-o", tmp_path / "o")
    assert result.exit_code == 0 and "written as doubles" in result.stderr
    back = o3d.t.io.read_point_cloud(str(tmp_path / "o" / "site.pcd"))
    assert np.array_equal(back.point.positions.numpy(), site.xyz)


def test_no_s3dis_annotation_holds_a_single_point():
    """np.loadtxt reads a one-line file as a 1-D row, which the usual S3DIS collect script cannot
    stack: one-point parts join the clutter (or a clutter of their own), a last one the largest."""
    from icm3d_cli.export.clouds import without_single_points

    def masks(*members):
        return [np.isin(np.arange(10), m) for m in members]

    table, chair, door, stray, clutter = masks([0, 1, 2], [3, 4], [5], [6], [7, 8])
    out = without_single_points([(4, table), (7, chair), (2, door), (9, stray), (-1, clutter)])
    assert [(c, np.flatnonzero(m).tolist()) for c, m in out] == [(4, [0, 1, 2]), (7, [3, 4]), (-1, [5, 6, 7, 8])]
    out = without_single_points([(4, table), (2, door), (9, stray)])  # no clutter: the lone points make one
    assert [(c, np.flatnonzero(m).tolist()) for c, m in out] == [(4, [0, 1, 2]), (-1, [5, 6])]
    out = without_single_points([(4, table), (7, chair), (2, door)])  # one lone point: the largest part
    assert [(c, np.flatnonzero(m).tolist()) for c, m in out] == [(4, [0, 1, 2, 5]), (7, [3, 4])]
    assert len(without_single_points([(2, door)])) == 1  # a one-point scan stays as it is
    nothing = np.zeros(10, bool)  # an instance whose points are all non-finite: no empty file
    out = without_single_points([(4, table), (5, nothing), (7, chair)])
    assert [(c, np.flatnonzero(m).tolist()) for c, m in out] == [(4, [0, 1, 2]), (7, [3, 4])]
    parts = [(4, table), (7, chair)]
    assert without_single_points(parts) == parts


def test_s3dis_export_of_stray_points_reads_back_with_loadtxt(labelled, tmp_path):
    path, scan, seg = labelled
    instance = seg.instance.copy()
    semantic = seg.semantic.copy()
    semantic[[0, 1]] = [CEILING, DESK]  # two points of no instance, each the only one of its class
    write_scan(tmp_path / "stray.icm3d.ply", scan, Segmentation(instance, semantic, seg.score))
    (tmp_path / "stray.icm3d.json").write_text(json.dumps({"classes": list(INDOOR_CLASSES)}))
    assert run("export", tmp_path / "stray.icm3d.ply", "--to", "s3dis", "-o", tmp_path / "o").exit_code == 0
    files = sorted((tmp_path / "o" / "stray" / "Annotations").iterdir())
    tables = [np.loadtxt(f) for f in files]
    assert all(t.ndim == 2 for t in tables), [f.name for f, t in zip(files, tables) if t.ndim != 2]
    assert sum(len(t) for t in tables) == scan.num_points


def test_instance_scores_are_the_summarys_and_unscored_labels_are_sure(labelled, tmp_path):
    path, scan, seg = labelled
    rows = [{"id": 1, "score": 0.900707, "num_points": 150}, {"id": 2, "score": 0.7, "num_points": 3}]  # 2: not its count
    (tmp_path / "room.icm3d.json").write_text(json.dumps({"classes": list(INDOOR_CLASSES), "instances": rows}))
    assert run("export", path, "--to", "instances", "-o", tmp_path / "out").exit_code == 0
    index = json.loads((tmp_path / "out" / "room.instances" / "index.json").read_text())
    assert [r["score"] for r in index["instances"]] == [0.900707, round(float(np.float32(0.7)), 6), 0.5]
    truth = tmp_path / "truth.ply"  # ground truth: labels without scores
    write_scan(truth, Scan(xyz=scan.xyz, instance=seg.instance, semantic=seg.semantic))
    assert run("export", truth, "--to", "scannet", "-o", tmp_path / "sn", "--classes", _classes(tmp_path)).exit_code == 0
    lines = (tmp_path / "sn" / "truth.txt").read_text().splitlines()
    assert lines and all(line.split()[2] == "1.000000" for line in lines)
    assert run("export", truth, "--to", "instances", "-o", tmp_path / "ti").exit_code == 0
    index = json.loads((tmp_path / "ti" / "truth.instances" / "index.json").read_text())
    assert [r["score"] for r in index["instances"]] == [None, None, None]


def test_las_export_of_a_geotiff_keyed_las_keeps_the_keys_and_warns(tmp_path):
    """A LAS 1.2 scan whose coordinate system is GeoTIFF keys: the LAS 1.4 point format 7 export
    carries the keys (EPSG:32633 here) and says that format expects WKT."""
    laspy = pytest.importorskip("laspy")
    from laspy.vlrs import known

    from icm3d_cli.io import read_scan

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets, header.scales = [500000.0, 5000000.0, 0.0], [0.001] * 3
    keys = known.GeoKeyDirectoryVlr()
    keys.geo_keys_header = known.GeoKeysHeaderStructs()
    keys.geo_keys_header.key_directory_version, keys.geo_keys_header.key_revision = 1, 1
    keys.geo_keys_header.number_of_keys = 1
    entry = known.GeoKeyEntryStruct()
    entry.id, entry.count, entry.value_offset = 3072, 1, 32633  # ProjectedCSTypeGeoKey
    keys.geo_keys = [entry]
    header.vlrs.append(keys)
    src = laspy.LasData(header)
    n = 200
    src.x, src.y, src.z = (np.random.default_rng(2).random((n, 3)) * 5 + [500010.0, 5000020.0, 10.0]).T
    src.write(str(tmp_path / "old.las"))
    instance = (np.arange(n) // 50).astype(np.int32)
    write_scan(tmp_path / "old.icm3d.ply", read_scan(tmp_path / "old.las"),
               Segmentation(instance, np.where(instance > 0, CHAIR, -1).astype(np.int32), np.full(n, 0.5, np.float32)))
    (tmp_path / "old.icm3d.json").write_text(json.dumps({"input": str(tmp_path / "old.las"), "classes": list(INDOOR_CLASSES)}))
    result = run("export", tmp_path / "old.icm3d.ply", "--to", "las", "-o", tmp_path / "out")
    assert result.exit_code == 0 and "GeoTIFF keys" in result.stderr and "expects WKT" in result.stderr
    las = laspy.read(str(tmp_path / "out" / "old.las"))
    found = [v for v in las.header.vlrs if isinstance(v, known.GeoKeyDirectoryVlr)]
    assert len(found) == 1 and found[0].geo_keys[0].value_offset == 32633


def test_las_export_keeps_the_source_identity_takes_a_format_without_black_colours_and_warns(tmp_path):
    """From a colourless LAS (point format 6): format 6 again (7 would paint every point black),
    the file source id, GUID, system identifier and GPS time type kept; a summary whose LAS source
    is gone, and a --label-map key that names no class, are warned of."""
    laspy = pytest.importorskip("laspy")
    import uuid

    from icm3d_cli.io import read_scan

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = [512000.0, 5400000.0, 0.0], [0.001] * 3
    header.file_source_id, header.uuid, header.system_identifier = 4711, uuid.UUID(int=12345), "RIEGL VZ-400"
    header.global_encoding.gps_time_type = laspy.header.GpsTimeType.STANDARD
    src = laspy.LasData(header)
    n = 120
    src.x, src.y, src.z = (np.random.default_rng(6).random((n, 3)) * 5 + [512010.0, 5400020.0, 1.0]).T
    src.gps_time = 1.3e9 + np.arange(n, dtype=np.float64)
    src.write(str(tmp_path / "tile.las"))
    instance = (np.arange(n) // 40).astype(np.int32)
    write_scan(tmp_path / "tile.icm3d.ply", read_scan(tmp_path / "tile.las"),
               Segmentation(instance, np.where(instance > 0, CHAIR, -1).astype(np.int32), np.full(n, 0.5, np.float32)))
    summary = {"input": str(tmp_path / "tile.las"), "classes": list(INDOOR_CLASSES)}
    (tmp_path / "tile.icm3d.json").write_text(json.dumps(summary))
    label_map = tmp_path / "codes.txt"
    label_map.write_text("chair 20\nunclassified 1\n")
    result = run("export", tmp_path / "tile.icm3d.ply", "--to", "las", "-o", tmp_path / "out", "--label-map", label_map)
    assert result.exit_code == 0 and "'unclassified', which is none of the classes" in result.stderr
    las = laspy.read(str(tmp_path / "out" / "tile.las"))
    assert las.header.point_format.id == 6 and las.header.file_source_id == 4711
    assert las.header.uuid == uuid.UUID(int=12345) and las.header.system_identifier.rstrip("\0") == "RIEGL VZ-400"
    assert las.header.global_encoding.gps_time_type == laspy.header.GpsTimeType.STANDARD
    assert np.array_equal(np.asarray(las.gps_time), np.asarray(src.gps_time))
    assert set(np.unique(np.asarray(las.classification)[instance > 0])) == {20}
    (tmp_path / "tile.las").rename(tmp_path / "moved.las")
    moved = run("export", tmp_path / "tile.icm3d.ply", "--to", "las", "-o", tmp_path / "out2")
    assert moved.exit_code == 0 and "not where its summary says" in moved.stderr
