"""Every format: points, colours, labels and extra fields survive exactly, in order."""

from __future__ import annotations

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from icm3d_cli.errors import InputError
from icm3d_cli.io import read_scan, write_scan
from icm3d_cli.scan import Scan, Segmentation
from tests.conftest import make_scan


def assert_same(a: Scan, b: Scan, extra: bool = True) -> None:
    assert a.xyz.dtype == b.xyz.dtype
    np.testing.assert_array_equal(a.xyz, b.xyz)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.instance, b.instance)
    np.testing.assert_array_equal(a.semantic, b.semantic)
    if extra:
        assert set(a.extra) == set(b.extra)
        for k in a.extra:
            np.testing.assert_array_equal(a.extra[k], b.extra[k])


@pytest.mark.parametrize("suffix,ascii", [(".ply", False), (".ply", True), (".npz", False), (".pcd", False), (".pcd", True)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_write_read_roundtrip(tmp_path, suffix, dtype, ascii):
    scan = make_scan(dtype=dtype)
    path = write_scan(tmp_path / f"s{suffix}", scan, ascii=ascii)
    back = read_scan(path)
    if suffix == ".pcd":
        assert back.xyz.dtype == scan.xyz.dtype
        np.testing.assert_array_equal(back.xyz, scan.xyz)  # ASCII too: 17 digits for a double
        np.testing.assert_array_equal(back.rgb, scan.rgb)
        np.testing.assert_array_equal(back.instance, scan.instance)
        np.testing.assert_array_equal(back.semantic, scan.semantic)
        for k, v in scan.extra.items():
            np.testing.assert_array_equal(back.extra[k], v)
    else:
        assert_same(scan, back)


def test_ascii_pcd_is_exact_for_doubles_and_laid_out_as_open3d_writes_it(tmp_path):
    import open3d as o3d

    scan = make_scan(dtype=np.float64)
    scan.xyz[:] += [512_345.678, 5_412_349.886, 250.0]  # Open3D's own ASCII writer: 10 digits, 0.5 mm off
    scan.extra["gps_time"] = 1.3e9 + np.random.default_rng(1).random(scan.num_points)
    path = write_scan(tmp_path / "geo.pcd", scan, ascii=True)
    back = read_scan(path)
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    np.testing.assert_array_equal(back.extra["gps_time"], scan.extra["gps_time"])
    ours = o3d.t.io.read_point_cloud(str(path))
    theirs_path = tmp_path / "theirs.pcd"
    assert o3d.t.io.write_point_cloud(str(theirs_path), ours, write_ascii=True)
    theirs = o3d.t.io.read_point_cloud(str(theirs_path))
    for name in ("positions", "colors", "instance", "semantic", "intensity", "ring", "gps_time"):  # the same attributes, as Open3D groups them
        assert ours.point[name].dtype == theirs.point[name].dtype, name
        np.testing.assert_allclose(ours.point[name].numpy().astype(np.float64),
                                   theirs.point[name].numpy().astype(np.float64), rtol=1e-9)


def test_georeferenced_double_keeps_centimetres(tmp_path):
    scan = make_scan(dtype=np.float64)
    scan.xyz[:] += [512_345.678, 5_432_109.876, 250.0]
    back = read_scan(write_scan(tmp_path / "geo.ply", scan))
    assert back.xyz.dtype == np.float64
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    assert np.abs(back.local_xyz().astype(np.float64) + back.origin - scan.xyz).max() < 1e-3


def _ply(tmp_path, props, byte_order="<", text=False, name="in.ply", element="vertex"):
    n = len(next(iter(props.values())))
    rec = np.empty(n, dtype=[(k, v.dtype) for k, v in props.items()])
    for k, v in props.items():
        rec[k] = v
    path = tmp_path / name
    PlyData([PlyElement.describe(rec, element)], text=text, byte_order=byte_order).write(str(path))
    return path


@pytest.mark.parametrize("byte_order,text", [("<", False), (">", False), ("=", True)])
def test_ply_endianness_and_ascii(tmp_path, byte_order, text):
    rng = np.random.default_rng(1)
    xyz = rng.random((50, 3))
    path = _ply(tmp_path, {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                           "instance": np.arange(50, dtype=np.int32), "nx": rng.random(50).astype(np.float32)},
                byte_order=byte_order, text=text)
    scan = read_scan(path)
    np.testing.assert_array_equal(scan.xyz, xyz)
    np.testing.assert_array_equal(scan.instance, np.arange(50))
    assert scan.xyz.dtype == np.float64 and "nx" in scan.extra


@pytest.mark.parametrize("names", [("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")])
def test_ply_colour_aliases(tmp_path, names):
    rgb = np.random.default_rng(2).integers(0, 256, (30, 3), dtype=np.uint8)
    props = {"x": np.zeros(30, "f4"), "y": np.zeros(30, "f4"), "z": np.arange(30, dtype="f4")}
    props.update({n: rgb[:, i] for i, n in enumerate(names)})
    np.testing.assert_array_equal(read_scan(_ply(tmp_path, props)).rgb, rgb)


def test_ply_float_colours_0_1(tmp_path):
    rgb = np.array([[0.0, 0.5, 1.0], [1.0, 0.0, 0.25]], dtype=np.float32)
    props = {"x": np.zeros(2, "f4"), "y": np.zeros(2, "f4"), "z": np.zeros(2, "f4"),
             "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}
    np.testing.assert_array_equal(read_scan(_ply(tmp_path, props)).rgb, [[0, 128, 255], [255, 0, 64]])


@pytest.mark.parametrize("inst,sem", [("instance_id", "label"), ("objectId", "class"),
                                      ("scalar_instance", "scalar_label")])
def test_ply_label_aliases(tmp_path, inst, sem):
    n = 20
    props = {"x": np.zeros(n, "f4"), "y": np.zeros(n, "f4"), "z": np.arange(n, dtype="f4"),
             inst: np.arange(n, dtype="f4" if inst.startswith("scalar") else "i4"),
             sem: (np.arange(n) % 3).astype("f4" if sem.startswith("scalar") else "u1")}
    scan = read_scan(_ply(tmp_path, props))
    assert scan.instance.dtype == np.int32 and scan.semantic.dtype == np.int32
    np.testing.assert_array_equal(scan.instance, np.arange(n))
    np.testing.assert_array_equal(scan.semantic, np.arange(n) % 3)
    assert scan.field_sources["instance"] == inst
    # written back under the same names
    back = PlyData.read(str(write_scan(tmp_path / "out.ply", scan)))
    assert inst in back["vertex"].data.dtype.names and sem in back["vertex"].data.dtype.names


def test_fields_override(tmp_path):
    n = 10
    props = {"x": np.zeros(n, "f4"), "y": np.zeros(n, "f4"), "z": np.zeros(n, "f4"),
             "seg": np.arange(n, dtype="i4"), "cls": np.full(n, 4, dtype="i4")}
    scan = read_scan(_ply(tmp_path, props), fields="instance=seg,semantic=cls")
    np.testing.assert_array_equal(scan.instance, np.arange(n))
    np.testing.assert_array_equal(scan.semantic, np.full(n, 4))
    assert scan.extra == {}


def test_ply_mesh_uses_vertices(tmp_path):
    from plyfile import PlyData, PlyElement

    v = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    f = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "i4", (3,))])
    path = tmp_path / "mesh.ply"
    PlyData([PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")]).write(str(path))
    assert read_scan(path).num_points == 3


def test_segmentation_labels_added_and_input_kept(tmp_path, scan):
    n = scan.num_points
    seg = Segmentation(instance=np.arange(n, dtype=np.int32) % 5, semantic=np.full(n, 2, np.int32),
                       score=np.linspace(0, 1, n).astype(np.float32))
    data = PlyData.read(str(write_scan(tmp_path / "x.icm3d.ply", scan, seg)))["vertex"].data
    assert data.dtype["instance"] == np.dtype("<i4") and data.dtype["semantic"] == np.dtype("<i4")
    assert data.dtype["score"] == np.dtype("<f4")
    np.testing.assert_array_equal(data["instance"], seg.instance)
    np.testing.assert_array_equal(data["gt_instance"], scan.instance)  # ground truth kept, renamed
    np.testing.assert_array_equal(data["gt_semantic"], scan.semantic)
    np.testing.assert_array_equal(data["intensity"], scan.extra["intensity"])
    np.testing.assert_array_equal(data["x"], scan.xyz[:, 0])


def test_npy_layouts(tmp_path):
    rng = np.random.default_rng(3)
    xyz = rng.random((40, 3)).astype(np.float32)
    np.save(tmp_path / "a.npy", xyz)
    np.testing.assert_array_equal(read_scan(tmp_path / "a.npy").xyz, xyz)
    rgb = rng.integers(0, 256, (40, 3))
    np.save(tmp_path / "b.npy", np.hstack([xyz, rgb]).astype(np.float32))
    np.testing.assert_array_equal(read_scan(tmp_path / "b.npy").rgb, rgb)
    np.save(tmp_path / "c.npy", np.hstack([xyz, rgb / 255.0]).astype(np.float64))
    np.testing.assert_array_equal(read_scan(tmp_path / "c.npy").rgb, rgb)
    sem, ins = rng.integers(0, 13, 40), rng.integers(1, 9, 40)
    np.save(tmp_path / "d.npy", np.hstack([xyz, rgb, sem[:, None], ins[:, None]]).astype(np.float32))
    scan = read_scan(tmp_path / "d.npy", fields="semantic=6,instance=7")
    np.testing.assert_array_equal(scan.semantic, sem)
    np.testing.assert_array_equal(scan.instance, ins)
    assert read_scan(tmp_path / "d.npy").extra.keys() == {"c6", "c7"}


def test_npz_named_arrays(tmp_path):
    rng = np.random.default_rng(4)
    xyz, rgb = rng.random((25, 3)), rng.integers(0, 256, (25, 3), dtype=np.uint8)
    normals = rng.random((25, 3)).astype(np.float32)
    np.savez(tmp_path / "a.npz", coord=xyz, color=rgb, instance=np.arange(25), label=np.ones(25, int),
             normals=normals, class_names=np.array(["wall", "floor"]))
    scan = read_scan(tmp_path / "a.npz")
    np.testing.assert_array_equal(scan.xyz, xyz)
    np.testing.assert_array_equal(scan.rgb, rgb)
    np.testing.assert_array_equal(scan.instance, np.arange(25))
    np.testing.assert_array_equal(scan.semantic, np.ones(25))
    np.testing.assert_array_equal(scan.extra["normals"], normals)
    assert scan.class_names == ["wall", "floor"]
    back = read_scan(write_scan(tmp_path / "b.npz", scan))
    assert_same(scan, back)
    assert back.class_names == ["wall", "floor"]


@pytest.mark.parametrize("style", ["s3dis", "csv_header", "xyz_only", "pts_count", "header_hash"])
def test_text_layouts(tmp_path, style):
    rng = np.random.default_rng(5)
    xyz = np.round(rng.random((30, 3)) * 10, 6)
    rgb = rng.integers(0, 256, (30, 3))
    ins = rng.integers(1, 5, 30)
    path = tmp_path / "t.txt"
    if style == "s3dis":
        np.savetxt(path, np.hstack([xyz, rgb]), fmt=["%.6f"] * 3 + ["%d"] * 3)
    elif style == "csv_header":
        path = tmp_path / "t.csv"
        np.savetxt(path, np.hstack([xyz, rgb, ins[:, None]]), delimiter=",", header="x,y,z,red,green,blue,instance",
                   comments="", fmt=["%.6f"] * 3 + ["%d"] * 4)
    elif style == "xyz_only":
        path = tmp_path / "t.xyz"
        np.savetxt(path, xyz, fmt="%.6f")
    elif style == "pts_count":
        path = tmp_path / "t.pts"
        np.savetxt(path, np.hstack([xyz, rgb]), fmt=["%.6f"] * 3 + ["%d"] * 3, header="30", comments="")
    else:
        np.savetxt(path, np.hstack([xyz, rgb]), fmt=["%.6f"] * 3 + ["%d"] * 3, header="//X Y Z R G B", comments="")
    scan = read_scan(path)
    assert scan.xyz.dtype == np.float64
    np.testing.assert_allclose(scan.xyz, xyz, rtol=0, atol=1e-9)
    if style != "xyz_only":
        np.testing.assert_array_equal(scan.rgb, rgb)
    if style == "csv_header":
        np.testing.assert_array_equal(scan.instance, ins)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_roundtrip_through_reader(tmp_path, suffix):
    laspy = pytest.importorskip("laspy")
    rng = np.random.default_rng(6)
    n = 100
    header = laspy.LasHeader(point_format=3, version="1.4")
    header.offsets = [500_000.0, 5_400_000.0, 0.0]
    header.scales = [0.001, 0.001, 0.001]
    header.add_extra_dim(laspy.ExtraBytesParams(name="instance", type=np.int32))
    las = laspy.LasData(header)
    xyz = np.round(rng.random((n, 3)) * 100, 3) + [500_000.0, 5_400_000.0, 0.0]
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rgb16 = (rng.integers(0, 256, (n, 3)) * 257).astype(np.uint16)
    las.red, las.green, las.blue = rgb16.T
    las.classification = rng.integers(0, 10, n).astype(np.uint8)
    las.instance = np.arange(n, dtype=np.int32)
    las.write(str(tmp_path / f"a{suffix}"))
    scan = read_scan(tmp_path / f"a{suffix}", fields="semantic=classification")
    assert scan.xyz.dtype == np.float64
    np.testing.assert_allclose(scan.xyz, xyz, atol=5e-4, rtol=0)  # the file's 1 mm scale
    np.testing.assert_array_equal(scan.rgb, rgb16 // 257)
    np.testing.assert_array_equal(scan.instance, np.arange(n))
    np.testing.assert_array_equal(scan.semantic, np.asarray(las.classification))
    assert "intensity" in scan.extra
    # LAS becomes double PLY
    back = read_scan(write_scan(tmp_path / "a.ply", scan))
    assert back.xyz.dtype == np.float64
    np.testing.assert_array_equal(back.xyz, scan.xyz)


@pytest.mark.parametrize("data", ["ascii", "binary", "binary_compressed"])
def test_pcd_variants_read(tmp_path, data):
    scan = make_scan(n=64, labels=True, extra=False)
    write_scan(tmp_path / "a.pcd", scan, ascii=(data == "ascii"))
    if data == "binary_compressed":
        import open3d as o3d

        cloud = o3d.t.io.read_point_cloud(str(tmp_path / "a.pcd"))
        o3d.t.io.write_point_cloud(str(tmp_path / "a.pcd"), cloud, compressed=True)
        assert b"binary_compressed" in (tmp_path / "a.pcd").read_bytes()[:400]
    back = read_scan(tmp_path / "a.pcd")
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    np.testing.assert_array_equal(back.rgb, scan.rgb)
    np.testing.assert_array_equal(back.instance, scan.instance)


def test_format_override(tmp_path, scan):
    path = write_scan(tmp_path / "a.ply", scan)
    renamed = tmp_path / "a.dat"
    path.rename(renamed)
    assert read_scan(renamed, fmt="ply").num_points == scan.num_points


def test_local_xyz_in_float32_equals_the_rounded_float64_difference():
    """float32 scans are made local in float32 (no float64 copy); the result is the float64
    difference rounded to float32, also for georeferenced coordinates and non-finite rows."""
    from icm3d_cli.scan import Scan

    rng = np.random.default_rng(0)
    for offset in (0.0, 512_345.25, 5_401_234.5):
        xyz = (rng.random((5000, 3)) * 40 + offset).astype(np.float32)
        xyz[7] = np.nan
        scan = Scan(xyz=xyz)
        want = (xyz.astype(np.float64) - np.nanmin(xyz.astype(np.float64), axis=0)).astype(np.float32)
        got = scan.local_xyz()
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(Scan(xyz=xyz.astype(np.float64)).local_xyz(), want)


def test_integer_coordinates_wider_than_float32_holds_stay_exact(tmp_path):
    """int32/int64 coordinates (a millimetre grid of georeferenced data) are read as float64,
    exact; small integer types still fit float32."""
    from icm3d_cli.io import read_scan

    rng = np.random.default_rng(5)
    mm = np.round((rng.random((500, 3)) * [5, 4, 2.5] + [500000, 5000000, 100]) * 1000).astype(np.int64)
    np.save(tmp_path / "mm.npy", mm)
    scan = read_scan(tmp_path / "mm.npy")
    assert scan.xyz.dtype == np.float64
    np.testing.assert_array_equal(scan.xyz, mm)
    np.save(tmp_path / "small.npy", rng.integers(0, 1000, (50, 3)).astype(np.int16))
    assert read_scan(tmp_path / "small.npy").xyz.dtype == np.float32


def test_check_out_dir_names_what_is_wrong(tmp_path, monkeypatch):
    from icm3d_cli.errors import UsageError
    from icm3d_cli.io.atomic import check_out_dir

    check_out_dir(tmp_path / "new" / "deeper")  # created later: its parent is writable
    (tmp_path / "afile").write_text("")
    with pytest.raises(UsageError, match="exists and is not a folder"):
        check_out_dir(tmp_path / "afile")
    with pytest.raises(UsageError, match="is not a folder"):
        check_out_dir(tmp_path / "afile" / "sub")
    monkeypatch.setattr("os.access", lambda path, mode: False)  # as for a user without the right
    with pytest.raises(UsageError, match=f"no permission to write in {tmp_path}"):
        check_out_dir(tmp_path / "new")


def test_check_writable_refuses_a_folder_a_file_as_folder_and_no_permission_before_any_work(tmp_path, monkeypatch):
    from icm3d_cli.errors import OutputExistsError, UsageError
    from icm3d_cli.io.atomic import check_writable

    check_writable(tmp_path / "new" / "m.json", overwrite=False)  # its folder is made when written
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    with pytest.raises(OutputExistsError):
        check_writable(tmp_path / "afile", overwrite=False)
    check_writable(tmp_path / "afile", overwrite=True)
    with pytest.raises(UsageError, match="is a folder; name the file"):
        check_writable(tmp_path / "adir", overwrite=True)
    with pytest.raises(UsageError, match=f"cannot write here: {tmp_path / 'afile'} is not a folder"):
        check_writable(tmp_path / "afile" / "m.json", overwrite=False)
    monkeypatch.setattr("os.access", lambda path, mode: False)
    with pytest.raises(UsageError, match="cannot write here: no permission to write in"):
        check_writable(tmp_path / "m.json", overwrite=False)


def test_unnamed_columns_are_colours_only_when_they_can_be_and_pts_has_intensity_first(tmp_path, caplog):
    from icm3d_cli.io import read_scan

    rng = np.random.default_rng(6)
    xyz = rng.random((40, 3)) * 3
    rgb = rng.integers(0, 256, (40, 3))
    np.save(tmp_path / "normals.npy", np.hstack([xyz, np.tile([0.2, -0.9, 0.1], (40, 1))]))
    with caplog.at_level("WARNING", logger="icm3d"):
        normals = read_scan(tmp_path / "normals.npy")
    assert normals.rgb is None and np.array_equal(normals.extra["c4"], np.full(40, -0.9))
    assert "not read as colours" in caplog.text
    np.save(tmp_path / "rgb.npy", np.hstack([xyz, rgb]))
    assert np.array_equal(read_scan(tmp_path / "rgb.npy").rgb, rgb)
    pts = tmp_path / "scan.pts"  # Leica: a count line, then x y z intensity r g b
    with open(pts, "w") as f:
        f.write("40\n")
        np.savetxt(f, np.hstack([xyz, np.full((40, 1), -500), rgb]), fmt="%.6f %.6f %.6f %d %d %d %d")
    scan = read_scan(pts)
    assert np.array_equal(scan.rgb, rgb) and np.array_equal(scan.extra["intensity"], np.full(40, -500.0))
    np.testing.assert_allclose(scan.xyz, xyz, atol=1e-6)


def test_what_a_ply_reader_leaves_out_is_named(tmp_path, caplog):
    from plyfile import PlyData, PlyElement

    from icm3d_cli.io import read_scan

    vertex = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("feat", "O")])
    vertex["x"] = [0, 1, 0]
    vertex["feat"] = [np.array([1, 2], np.uint8)] * 3
    face = np.array([(np.array([0, 1, 2], np.int32),)], dtype=[("vertex_indices", "O")])
    PlyData([PlyElement.describe(vertex, "vertex", val_types={"feat": "u1"}, len_types={"feat": "u1"}),
             PlyElement.describe(face, "face")]).write(str(tmp_path / "mesh.ply"))
    with caplog.at_level("WARNING", logger="icm3d"):
        scan = read_scan(tmp_path / "mesh.ply")
    assert scan.num_points == 3 and "feat" not in scan.extra
    assert "list property 'feat'" in caplog.text and "element 'face'" in caplog.text


def test_a_ragged_text_cloud_is_a_plain_input_error(tmp_path):
    from icm3d_cli.errors import InputError
    from icm3d_cli.io import read_scan

    (tmp_path / "bad.txt").write_text("0 0 0\n1 1 1\n2 2\n")
    with pytest.raises(InputError, match="malformed text cloud") as caught:
        read_scan(tmp_path / "bad.txt")
    assert "usecols" not in str(caught.value)


def test_big_endian_double_coordinates_stay_double(tmp_path):
    xyz = (np.array([[512345.678, 5412349.886, 250.125]]) + np.arange(4)[:, None]).astype(">f8")
    np.save(tmp_path / "be.npy", xyz)
    np.savez(tmp_path / "be.npz", xyz=xyz)
    for name in ("be.npy", "be.npz"):
        scan = read_scan(tmp_path / name)
        assert scan.xyz.dtype == np.float64 and np.array_equal(scan.xyz, xyz.astype(np.float64)), name


def test_ascii_ply_read_here_matches_plyfile_and_its_writer_reads_back_exactly(tmp_path):
    """The text path (vertices first, scalar properties) gives what plyfile gives: every type,
    value and name; a mesh's faces are named as not read; a file it does not take (vertices not
    first) still reads through plyfile; a short or junk row is an input error."""
    from plyfile import PlyData, PlyElement

    import icm3d_cli.io.ply as ply

    rng = np.random.default_rng(7)
    n = 300
    types = {"x": "f4", "y": "f4", "z": "f8", "red": "u1", "green": "u1", "blue": "u1", "c": "i1", "s": "i2",
             "us": "u2", "i": "i4", "ui": "u4"}
    rec = np.empty(n, dtype=[(k, v) for k, v in types.items()])
    for k, v in types.items():
        info = np.iinfo(v) if v[0] in "iu" else None
        rec[k] = rng.integers(info.min, info.max, n, endpoint=True) if info else rng.normal(0, 1e3, n)
    faces = np.array([([0, 1, 2],)], dtype=[("vertex_indices", "O")])
    PlyData([PlyElement.describe(rec, "vertex"), PlyElement.describe(faces, "face")], text=True,
            comments=["icm3d organised 20 15"]).write(str(tmp_path / "mesh.ply"))
    fast = ply._read_ascii_vertices(tmp_path / "mesh.ply")
    assert fast is not None and fast[2] == ["face"]
    columns = fast[0]
    for k, v in types.items():
        assert columns[k].dtype == np.dtype(v) and np.array_equal(columns[k], rec[k]), k
    scan = read_scan(tmp_path / "mesh.ply")
    assert scan.organised == (20, 15) and np.array_equal(scan.extra["ui"], rec["ui"])
    back = read_scan(write_scan(tmp_path / "again.ply", scan, ascii=True))
    assert np.array_equal(back.xyz, scan.xyz) and np.array_equal(back.extra["s"], rec["s"]) and back.organised == (20, 15)
    assert b"format ascii" in (tmp_path / "again.ply").read_bytes()[:40]

    PlyData([PlyElement.describe(np.zeros(1, dtype=[("w", "f4")]), "camera"), PlyElement.describe(rec, "vertex")],
            text=True).write(str(tmp_path / "camera_first.ply"))
    assert ply._read_ascii_vertices(tmp_path / "camera_first.ply") is None
    assert read_scan(tmp_path / "camera_first.ply").num_points == n
    text = (tmp_path / "again.ply").read_text().splitlines()
    body = text.index("end_header") + 1
    for name, row in (("short", " ".join(text[body + 3].split()[:-1])), ("junk", "abc " * len(text[body + 3].split()))):
        bad = text[: body + 3] + [row] + text[body + 4:]
        (tmp_path / f"{name}.ply").write_text("\n".join(bad) + "\n")
        with pytest.raises(InputError):
            read_scan(tmp_path / f"{name}.ply")


def test_ascii_ply_headers_the_text_path_leaves_to_plyfile_or_refuses(tmp_path):
    import icm3d_cli.io.ply as ply

    def write(name, header, rows):
        (tmp_path / name).write_text("ply\n" + header + "end_header\n" + "".join(r + "\n" for r in rows))
        return tmp_path / name

    body = ["0 0 0", "1 1 1"]
    tabbed = write("tab.ply", "format ascii 1.0\ncomment\ticm3d organised 2 1\nelement vertex 2\n"
                   "property float x\nproperty float y\nproperty float z\n", body)
    assert read_scan(tabbed).organised == (2, 1)
    for name, header in (("twice.ply", "format ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                       "property float z\nproperty float x\n"),
                         ("v2.ply", "format ascii 2.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                                    "property float z\n"),
                         ("early.ply", "format ascii 1.0\nproperty float w\nelement vertex 2\nproperty float x\n"
                                       "property float y\nproperty float z\n")):
        assert ply._read_ascii_vertices(write(name, header, body if name != "twice.ply" else ["0 0 0 0", "1 1 1 1"])) is None
    with pytest.raises(InputError):
        read_scan(tmp_path / "twice.ply")  # plyfile refuses a property named twice
    short = write("short.ply", "format ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                  "property float z\nelement face 1\nproperty list uchar int vertex_indices\n", ["0 0 0", "1 1 1", "3 0 1"])
    with pytest.raises(InputError, match="truncated"):
        read_scan(short)  # a face line read as the third vertex leaves the face missing
    write_scan(tmp_path / "name.ply", Scan(xyz=np.zeros((2, 3), np.float32), extra={"höhe": np.ones(2, np.float32)}))
    assert list(read_scan(tmp_path / "name.ply").extra) == ["h_he"]  # a name PLY cannot hold, renamed (warned)
