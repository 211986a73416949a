"""Cloud exports run again over earlier ones, names other tools parse, and the fields and
headers their readers check."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.data.classes import INDOOR_CLASSES
from icm3d_cli.io import write_scan
from icm3d_cli.scan import Scan, Segmentation

runner = CliRunner()
CHAIR = INDOOR_CLASSES.index("chair")


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _labelled(path: Path, instance: np.ndarray, semantic: np.ndarray, scan: Scan | None = None, **extra) -> Path:
    n = len(instance)
    scan = scan or Scan(xyz=np.random.default_rng(n).random((n, 3)) * 3, extra=extra)
    write_scan(path, scan, Segmentation(instance.astype(np.int32), semantic.astype(np.int32), np.full(n, 0.5, np.float32)),
               overwrite=True)
    return path


def _fewer_instances(path: Path, n: int = 600) -> None:
    """Over the fixture's room.icm3d.ply: the same points, one chair instance only."""
    instance = np.where(np.arange(n) < n // 2, 1, 0)
    _labelled(path, instance, np.where(instance > 0, CHAIR, -1))


def test_an_overwritten_export_leaves_no_earlier_files_behind(labelled, tmp_path):
    """S3DIS loaders rebuild a room from every file in its Annotations: an export rerun with
    --overwrite over one of more instances must not leave the old files there (nor old
    instance PLYs, nor old masks in pred_mask)."""
    path, scan, seg = labelled
    for to in ("s3dis", "instances", "scannet"):
        assert run("export", path, "--to", to, "-o", tmp_path / "o").exit_code == 0
    _fewer_instances(path)
    for to in ("s3dis", "instances", "scannet"):
        assert run("export", path, "--to", to, "-o", tmp_path / "o", "--overwrite").exit_code == 0, to
    annotations = tmp_path / "o" / "room" / "Annotations"
    assert sorted(p.name for p in annotations.iterdir()) == ["chair_1.txt", "clutter_1.txt"]
    assert sum(len(np.loadtxt(p)) for p in annotations.iterdir()) == scan.num_points
    assert sorted(p.name for p in (tmp_path / "o" / "room.instances").iterdir()) == ["1.ply", "index.json"]
    assert sorted(p.name for p in (tmp_path / "o" / "pred_mask").iterdir()) == ["room_1.txt"]


def test_s3dis_annotations_of_an_earlier_run_are_refused_without_overwrite(labelled, tmp_path):
    path, _, _ = labelled
    assert run("export", path, "--to", "s3dis", "-o", tmp_path / "o").exit_code == 0
    (tmp_path / "o" / "room" / "room.txt").unlink()  # an export cut short: its annotations there, not the room
    result = run("export", path, "--to", "s3dis", "-o", tmp_path / "o")
    assert result.exit_code == 2 and "holds annotations already" in result.stderr


def test_a_folder_gives_segments_outputs_not_earlier_exports(labelled, tmp_path):
    """``room.icm3d.las`` (an export named so because room.las is the scan it came from) is not
    taken for a labelled cloud of its own when the folder is exported again."""
    path, _, _ = labelled
    summary = tmp_path / "room.icm3d.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "input": "room.las"}))
    assert run("export", tmp_path, "--to", "las").exit_code == 0
    assert (tmp_path / "room.icm3d.las").is_file() and not (tmp_path / "room.las").exists()
    result = run("export", tmp_path, "--to", "pcd")
    assert result.exit_code == 0, result.stderr
    assert "1 instances" not in result.stderr and result.stderr.count("wrote") == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    _labelled(empty / "labels.ply", np.ones(10), np.zeros(10))
    result = run("export", empty, "--to", "pcd")
    assert result.exit_code == 3 and "*.icm3d.ply" in result.stderr


def test_a_labelled_las_keeps_its_own_grid_coordinate_system_and_colours(tmp_path):
    """A LAS file with labels of its own (ground truth, another tool's) and no summary: its
    export is on its own grid, with its WKT and its 16-bit colours."""
    laspy = pytest.importorskip("laspy")
    n = 400
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets, header.scales = [500000.0, 5000000.0, 0.0], [0.001] * 3
    header.add_extra_dims([laspy.ExtraBytesParams(name="instance", type=np.int32),
                           laspy.ExtraBytesParams(name="semantic", type=np.int32)])
    wkt = 'PROJCS["WGS 84 / UTM zone 32N",GEOGCS["WGS 84"],UNIT["metre",1],AUTHORITY["EPSG","32632"]]'
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(wkt))
    rng = np.random.default_rng(1)
    src = laspy.LasData(header)
    src.x, src.y, src.z = (rng.random((n, 3)) * [5, 4, 2] + [500123.4, 5000456.7, 300.0]).T
    colours = rng.integers(0, 65536, (n, 3)).astype(np.uint16)
    src.red, src.green, src.blue = colours.T
    src.instance = (np.arange(n) // 100).astype(np.int32)
    src.semantic = np.where(np.arange(n) >= 100, CHAIR, -1).astype(np.int32)
    src.write(str(tmp_path / "site.las"))
    classes = tmp_path / "classes.txt"
    classes.write_text("\n".join(INDOOR_CLASSES) + "\n")
    result = run("export", tmp_path / "site.las", "--to", "las", "--classes", classes, "-o", tmp_path / "o")
    assert result.exit_code == 0, result.stderr
    las = laspy.read(str(tmp_path / "o" / "site.las"))
    assert list(las.header.scales) == [0.001] * 3 and list(las.header.offsets) == [500000.0, 5000000.0, 0.0]
    assert np.array_equal(np.asarray(las.X), np.asarray(src.X))
    crs = [v for v in las.header.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert len(crs) == 1 and las.header.global_encoding.wkt
    assert np.array_equal(np.stack([np.asarray(las[c]) for c in ("red", "green", "blue")], axis=1), colours)


def test_las_points_have_one_return_and_icm3d_as_the_generating_software(labelled, tmp_path):
    """LAS numbers returns from 1: a cloud that never had returns gets one per point."""
    laspy = pytest.importorskip("laspy")
    path, scan, _ = labelled
    assert run("export", path, "--to", "las", "-o", tmp_path / "o").exit_code == 0
    las = laspy.read(str(tmp_path / "o" / "room.las"))
    assert (np.asarray(las.return_number) == 1).all() and (np.asarray(las.number_of_returns) == 1).all()
    assert las.header.number_of_points_by_return[0] == scan.num_points
    assert las.header.generating_software.rstrip("\0") == "icm3d"


def test_s3dis_annotation_names_read_back_as_their_class(tmp_path):
    """S3DIS loaders take a file's class up to its first ``_``: multi-word names are joined with
    ``-``, other scripts' letters kept, and classes outside S3DIS's 13 are warned of."""
    n = 400
    instance = np.arange(n) // 100 + 1
    path = _labelled(tmp_path / "room.icm3d.ply", instance, instance - 1)
    classes = tmp_path / "classes.txt"
    classes.write_text("chair\nshower curtain\nStühle\nsofa_bed\n", encoding="utf-8")
    result = run("export", path, "--to", "s3dis", "--classes", classes, "-o", tmp_path / "o")
    assert result.exit_code == 0, result.stderr
    names = sorted(p.name for p in (tmp_path / "o" / "room" / "Annotations").iterdir())
    assert names == ["Stühle_1.txt", "chair_1.txt", "shower-curtain_1.txt", "sofa-bed_1.txt"]
    assert "Stühle, shower-curtain, sofa-bed" in result.stderr and "none of S3DIS's 13 classes" in result.stderr


def test_csv_quotes_text_and_names_that_need_it(tmp_path):
    n = 20
    xyz = np.random.default_rng(0).random((n, 3))
    np.savez(tmp_path / "notes.npz", xyz=xyz, instance=np.ones(n, np.int32),
             note=np.array(['a,b', 'say "hi"', "plain", "x"] * 5), **{"a,b": np.arange(n, dtype=np.float32)})
    result = run("export", tmp_path / "notes.npz", "--to", "csv", "-o", tmp_path / "o")
    assert result.exit_code == 0, result.stderr
    with open(tmp_path / "o" / "notes.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert len(rows) == n + 1 and all(len(row) == len(rows[0]) for row in rows)
    header = rows[0]
    assert "a,b" in header and [row[header.index("note")] for row in rows[1:5]] == ['a,b', 'say "hi"', "plain", "x"]
    assert [float(row[header.index("a,b")]) for row in rows[1:]] == list(range(n))


def test_ground_truth_fields_export_without_the_predictions_scores(labelled, tmp_path):
    """``--fields instance=gt_instance`` on a segmented file: the file's ``score`` belongs to the
    predictions, so the ground truth's instances are all equally sure (1), not scored by them."""
    path, scan, seg = labelled
    write_scan(path, Scan(xyz=scan.xyz, extra={"gt_instance": seg.instance, "gt_semantic": seg.semantic}),
               Segmentation(np.zeros(scan.num_points, np.int32), np.full(scan.num_points, -1, np.int32),
                            np.full(scan.num_points, 0.25, np.float32)), overwrite=True)
    result = run("export", path, "--to", "scannet", "--fields", "instance=gt_instance,semantic=gt_semantic",
                 "-o", tmp_path / "gt")
    assert result.exit_code == 0, result.stderr
    lines = (tmp_path / "gt" / "room.txt").read_text().split("\n")
    assert [float(line.split()[2]) for line in lines if line] == [1.0, 1.0]  # chair and desk; ceiling left out


def test_pcd_conversion_with_double_coordinates_warns_and_usage_messages_name_the_cause(labelled, tmp_path):
    path, _, _ = labelled  # georeferenced-looking doubles (x about 1000 m, kept double by convert)
    site = tmp_path / "site.ply"
    write_scan(site, Scan(xyz=np.random.default_rng(2).random((50, 3)) + [512345.678, 5412349.886, 300.0]))
    result = run("convert", site, tmp_path / "site.pcd")
    assert result.exit_code == 0 and "written as doubles" in result.stderr
    result = run("convert", site, tmp_path)
    assert result.exit_code == 2 and "is a folder" in result.stderr
    codes = tmp_path / "codes.txt"
    codes.write_text("chair 300\n")
    result = run("export", path, "--to", "las", "--label-map", codes, "-o", tmp_path / "o")
    assert result.exit_code == 2 and "--label-map gives LAS classification codes outside 0..255: 300" in result.stderr


def test_another_tools_labels_keep_their_scores(tmp_path):
    """Only labels named with --fields are unscored: a file whose instance field has another
    tool's name (instance_id) keeps its score field as the instances' confidences."""
    from plyfile import PlyData, PlyElement

    n = 200
    rows = np.zeros(n, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("instance_id", "i4"), ("semantic", "i4"), ("score", "f4")])
    rows["x"] = np.random.default_rng(8).random(n)
    rows["instance_id"] = np.arange(n) // 100 + 1
    rows["semantic"] = CHAIR
    rows["score"] = np.where(rows["instance_id"] == 1, 0.25, 0.75)
    PlyData([PlyElement.describe(rows, "vertex")]).write(str(tmp_path / "other.ply"))
    classes = tmp_path / "classes.txt"
    classes.write_text("\n".join(INDOOR_CLASSES) + "\n")
    result = run("export", tmp_path / "other.ply", "--to", "scannet", "--classes", classes, "-o", tmp_path / "o")
    assert result.exit_code == 0, result.stderr
    lines = (tmp_path / "o" / "other.txt").read_text().split()
    assert [float(v) for v in lines[2::3]] == [0.25, 0.75]
