"""Real-world files that other tools write in their own ways: read as they mean, or refused
with a line that says why (never a silent misreading)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from icm3d_cli.errors import InputError
from icm3d_cli.io import read_scan, write_scan
from icm3d_cli.scan import Scan


def test_npy_arrays_that_are_no_point_table_are_refused_by_what_they_are(tmp_path):
    rng = np.random.default_rng(0)
    np.save(tmp_path / "transposed.npy", (rng.random((300, 3)) * 3).T.copy())
    with pytest.raises(InputError, match=r"shape \(3, 300\): more columns than rows, a transposed"):
        read_scan(tmp_path / "transposed.npy")
    np.save(tmp_path / "structured.npy", np.zeros(30, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")]))
    with pytest.raises(InputError, match="structured array \\(fields x, y, z\\)"):
        read_scan(tmp_path / "structured.npy")
    np.save(tmp_path / "complex.npy", rng.random((30, 3)).astype("c8"))
    with pytest.raises(InputError, match="real numbers, got complex64"):
        read_scan(tmp_path / "complex.npy")
    np.save(tmp_path / "one.npy", np.array([[1.0, 2.0, 3.0]]))  # one point: few columns, not transposed
    assert read_scan(tmp_path / "one.npy").num_points == 1


def test_npz_column_matrices_object_metadata_damage_and_other_coordinate_keys(tmp_path, caplog):
    rng = np.random.default_rng(1)
    semantic, instance = rng.integers(0, 5, (300, 1)), rng.integers(0, 9, (300, 1))
    np.savez(tmp_path / "labels.npz", xyz=rng.random((300, 3)), semantic=semantic, instance=instance)
    scan = read_scan(tmp_path / "labels.npz")  # (N, 1) labels are labels
    assert np.array_equal(scan.semantic, semantic[:, 0]) and np.array_equal(scan.instance, instance[:, 0])
    np.savez(tmp_path / "meta.npz", xyz=rng.random((30, 3)), meta=np.array([{}], dtype=object))
    with caplog.at_level("WARNING", logger="icm3d"):
        assert read_scan(tmp_path / "meta.npz").num_points == 30
    assert "'meta' holds Python objects" in caplog.text
    np.savez(tmp_path / "pos.npz", pos=rng.random((30, 3)))  # PyTorch Geometric's name
    assert read_scan(tmp_path / "pos.npz").num_points == 30
    xyz = rng.random((30, 3))
    np.savez(tmp_path / "both.npz", points=rng.random((30, 6)), xyz=xyz)
    assert np.array_equal(read_scan(tmp_path / "both.npz").xyz, xyz)
    np.savez(tmp_path / "damaged.npz", xyz=rng.random((1000, 3)))
    data = bytearray((tmp_path / "damaged.npz").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "damaged.npz").write_bytes(bytes(data))
    with pytest.raises(InputError, match="array 'xyz' is damaged"):
        read_scan(tmp_path / "damaged.npz")


def test_text_colours_of_16_bits_float_names_and_a_byte_order_mark(tmp_path):
    rng = np.random.default_rng(2)
    n = 50
    xyz = rng.random((n, 3)) * 3
    rgb = rng.integers(0, 256, (n, 3))
    rows = "\n".join(f"{a:.3f},{b:.3f},{c:.3f},7,{r * 257},{g * 257},{bl * 257}" for (a, b, c), (r, g, bl) in zip(xyz, rgb))
    (tmp_path / "pdal.csv").write_text('"X","Y","Z","Intensity","Red","Green","Blue"\n' + rows + "\n")
    assert np.array_equal(read_scan(tmp_path / "pdal.csv").rgb, rgb)  # 16-bit values, not clipped to white
    rows = "\n".join(f"{a:.3f},{b:.3f},{c:.3f},0.5,0.25,1" for a, b, c in xyz)
    (tmp_path / "cloudcompare.txt").write_text("//X,Y,Z,Rf,Gf,Bf\n" + rows + "\n")
    assert (read_scan(tmp_path / "cloudcompare.txt").rgb == [128, 64, 255]).all()
    (tmp_path / "excel.csv").write_text("\ufeffx,y,z\n1,2,3\n4,5,6\n", encoding="utf-8")
    (tmp_path / "bare.csv").write_text("\ufeff1,2,3\n4,5,6\n", encoding="utf-8")
    for name in ("excel.csv", "bare.csv"):
        assert np.array_equal(read_scan(tmp_path / name).xyz, [[1, 2, 3], [4, 5, 6]]), name


def test_unit_vector_columns_are_normals_not_colours(tmp_path):
    rng = np.random.default_rng(3)
    normals = np.abs(rng.normal(size=(200, 3)))  # all >= 0, as a floor's: could pass for 0-1 colours
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    np.savetxt(tmp_path / "xyzn.txt", np.hstack([rng.random((200, 3)) * 3, normals]), fmt="%.6f")
    scan = read_scan(tmp_path / "xyzn.txt")
    assert scan.rgb is None and np.allclose(scan.extra["nz"], normals[:, 2], atol=1e-6)
    primaries = np.eye(3)[rng.integers(0, 3, 200)]  # pure 0-1 colours have unit rows too: still colours
    np.save(tmp_path / "primaries.npy", np.hstack([rng.random((200, 3)), primaries]))
    assert np.array_equal(read_scan(tmp_path / "primaries.npy").rgb, primaries * 255)


def test_pcd_upper_case_axes_and_nan_rows_of_an_integer_printed_colour(tmp_path):
    (tmp_path / "upper.pcd").write_text("VERSION 0.7\nFIELDS X Y Z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n"
                                        "HEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n")
    assert np.array_equal(read_scan(tmp_path / "upper.pcd").xyz, [[1, 2, 3], [4, 5, 6]])
    packed = (200 << 16) | (100 << 8) | 50
    (tmp_path / "organised.pcd").write_text("VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                                            f"WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3 {packed}\nnan nan nan nan\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NumPy cast warning on stderr
        scan = read_scan(tmp_path / "organised.pcd")
    assert scan.rgb.tolist() == [[200, 100, 50], [0, 0, 0]]


def test_fields_named_as_ply_cannot_hold_are_renamed_not_refused(tmp_path, caplog):
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dims([laspy.ExtraBytesParams(name="my label", type=np.uint16)])
    las = laspy.LasData(header)
    las.x, las.y, las.z = (np.random.default_rng(4).random((50, 3)) * 10).T
    las["my label"] = np.arange(50, dtype=np.uint16)
    las.write(str(tmp_path / "cc.las"))
    with caplog.at_level("WARNING", logger="icm3d"):
        write_scan(tmp_path / "cc.ply", read_scan(tmp_path / "cc.las"))
    assert np.array_equal(read_scan(tmp_path / "cc.ply").extra["my_label"], np.arange(50))
    assert "'my label' as my_label" in caplog.text and "cc.ply" in caplog.text and ".tmp" not in caplog.text


def test_segment_refuses_a_field_its_ply_output_cannot_hold_before_the_network_runs(tmp_path, monkeypatch):
    from icm3d_cli.pipeline import segment_batch

    def never(*args, **kwargs):
        raise AssertionError("the network ran for a file whose output cannot be written")

    monkeypatch.setattr(segment_batch, "segment_scan", never)
    np.savez(tmp_path / "notes.npz", xyz=np.random.default_rng(5).random((100, 3)), note=np.array(["a"] * 100))
    from typer.testing import CliRunner

    from icm3d_cli.cli.app import app

    result = CliRunner().invoke(app, ["segment", str(tmp_path / "notes.npz"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 3 and "field 'note' holds <U1 values, which PLY cannot store" in result.stderr


def test_instance_ids_numbered_from_0_with_minus_1_for_none_are_warned_of(tmp_path, caplog):
    ids = np.repeat(np.array([-1, 0, 1], np.int32), 10)  # ASIS-style: object 0 would be lost unseen
    np.savez(tmp_path / "asis.npz", xyz=np.random.default_rng(6).random((30, 3)), instance=ids)
    with caplog.at_level("WARNING", logger="icm3d"):
        read_scan(tmp_path / "asis.npz")
    assert "holds both -1 and 0" in caplog.text


def test_data_beyond_the_headers_point_count_is_warned_of(tmp_path, caplog):
    (tmp_path / "long.ply").write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                       "property float z\nend_header\n0 0 0\n1 1 1\n2 2 2\n3 3 3\n")
    header = ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n"
              "DATA binary\n").encode()
    (tmp_path / "long.pcd").write_bytes(header + np.arange(12, dtype="<f4").tobytes())
    with caplog.at_level("WARNING", logger="icm3d"):
        assert read_scan(tmp_path / "long.ply").num_points == 2
        assert read_scan(tmp_path / "long.pcd").num_points == 2
    assert "2 more rows than the 2 vertices" in caplog.text and "2 more points' bytes than the 2 points" in caplog.text


def test_minus_one_stored_unsigned_in_a_label_is_read_as_minus_one(tmp_path):
    labels = np.array([4294967295, 0, 3] * 10, np.uint32)
    np.savez(tmp_path / "pcl.npz", xyz=np.random.default_rng(7).random((30, 3)), semantic=labels)
    assert read_scan(tmp_path / "pcl.npz").semantic.tolist()[:3] == [-1, 0, 3]
    np.savez(tmp_path / "big.npz", xyz=np.random.default_rng(7).random((30, 3)), semantic=labels - 1)
    with pytest.raises(InputError, match="outside int32"):
        read_scan(tmp_path / "big.npz")


def test_class_lists_are_read_one_way_everywhere(tmp_path):
    from icm3d_cli.io.class_list import read_class_list

    (tmp_path / "a.txt").write_text("\ufeffchair  # seats\n\n# furniture\ntable\n", encoding="utf-8")
    assert read_class_list(tmp_path / "a.txt") == ["chair", "table"]
    (tmp_path / "b.txt").write_bytes("Stühle\n".encode("latin-1"))
    with pytest.raises(InputError, match="not UTF-8"):
        read_class_list(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text("chair\nchair\n")
    with pytest.raises(InputError, match="names chair twice"):
        read_class_list(tmp_path / "c.txt")


def test_16_bit_colours_come_back_as_the_file_stored_them(tmp_path):
    """A 16-bit PLY's colours: the network's are uint8, the written file's the 16-bit originals
    (segment's X.icm3d.ply kept only 8 bits of them); PCD packs 8 bits, scaled down."""
    from plyfile import PlyData, PlyElement

    n = 100
    rows = np.zeros(n, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u2"), ("green", "u2"), ("blue", "u2")])
    rng = np.random.default_rng(9)
    rows["x"] = rng.random(n)
    colours = rng.integers(0, 65536, (n, 3)).astype(np.uint16)
    rows["red"], rows["green"], rows["blue"] = colours.T
    PlyData([PlyElement.describe(rows, "vertex")]).write(str(tmp_path / "deep.ply"))
    scan = read_scan(tmp_path / "deep.ply")
    assert np.array_equal(scan.rgb, (colours >> 8).astype(np.uint8)) and np.array_equal(scan.rgb_stored, colours)
    write_scan(tmp_path / "copy.ply", scan.subset(np.arange(n) < 50))
    back = PlyData.read(str(tmp_path / "copy.ply"))["vertex"]
    assert back["red"].dtype == np.uint16 and np.array_equal(np.c_[back["red"], back["green"], back["blue"]], colours[:50])
    write_scan(tmp_path / "copy.pcd", scan)
    assert np.array_equal(read_scan(tmp_path / "copy.pcd").rgb, scan.rgb)
    eight = Scan(xyz=rng.random((n, 3)), rgb=rng.integers(0, 256, (n, 3)).astype(np.uint8))
    write_scan(tmp_path / "eight.ply", eight)
    assert read_scan(tmp_path / "eight.ply").rgb_stored is None  # uint8 colours need no copy


def test_stored_colours_follow_the_scan_they_belong_to(tmp_path):
    """A recoloured copy writes its own colours; a subset whose 16-bit colours all fit 8 bits
    keeps rgb alone (read back, they would pass for 8-bit ones); 16-bit text colours are kept
    as uint16, not as doubles."""
    from dataclasses import replace

    from plyfile import PlyData

    n = 40
    rng = np.random.default_rng(10)
    colours = np.where(np.arange(n)[:, None] < 20, 200, 60000) * np.ones((1, 3), np.int64)
    rows = "\n".join(f"{x:.3f},{y:.3f},{z:.3f},{r},{g},{b}" for (x, y, z), (r, g, b) in zip(rng.random((n, 3)), colours))
    (tmp_path / "deep.csv").write_text("x,y,z,red,green,blue\n" + rows + "\n")
    scan = read_scan(tmp_path / "deep.csv")
    assert scan.rgb_stored.dtype == np.uint16
    write_scan(tmp_path / "deep.ply", scan)
    assert PlyData.read(str(tmp_path / "deep.ply"))["vertex"]["red"].dtype == np.uint16
    write_scan(tmp_path / "zero.ply", replace(scan, rgb=np.zeros((n, 3), np.uint8)))
    assert (read_scan(tmp_path / "zero.ply").rgb == 0).all()
    dark = scan.subset(np.arange(n) < 20)
    assert dark.rgb_stored is None
    write_scan(tmp_path / "dark.ply", dark)
    assert np.array_equal(read_scan(tmp_path / "dark.ply").rgb, scan.rgb[:20])
