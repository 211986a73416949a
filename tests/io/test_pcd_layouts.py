"""PCD files as PCL writes them (written byte by byte here): packed colours of TYPE F and U,
ASCII colours printed as their bits' integer, padding fields ``_``, fields of COUNT > 1,
organised clouds with NaN points."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.errors import InputError
from icm3d_cli.io import read_scan

W, H = 8, 5  # an organised 8 x 5 "depth image"


def _header(fields, sizes, types, counts, data, width=W, height=H, viewpoint="0 0 0 1 0 0 0"):
    return ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
            f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
            f"COUNT {' '.join(map(str, counts))}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT {viewpoint}\n"
            f"POINTS {width * height}\nDATA {data}\n").encode()


def _camera_frame(seed=0):
    rng = np.random.default_rng(seed)
    xyz = (rng.random((W * H, 3)) + [0, 0, 0.5]).astype(np.float32)
    xyz[[3, 17, 30]] = np.nan  # invalid depth
    rgb = rng.integers(0, 256, (W * H, 3)).astype(np.uint32)
    packed = (np.uint32(255) << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]  # alpha 255, as PCL sets it
    return xyz, rgb.astype(np.uint8), packed.astype(np.uint32)


def _check(scan, xyz, rgb):
    assert scan.num_points == W * H
    nan = ~np.isfinite(scan.xyz).all(axis=1)
    assert np.array_equal(nan, ~np.isfinite(xyz).all(axis=1))
    assert np.array_equal(scan.xyz[~nan], xyz[~nan])
    assert np.array_equal(scan.rgb, rgb)


def test_binary_point_xyzrgb_with_padding_fields_as_pcl_writes_it(tmp_path):
    """PointXYZRGB from a ROS PointCloud2: ``x y z _ rgb _`` with 4 and 12 padding bytes (Open3D
    corrupted its heap on these and killed the process)."""
    xyz, rgb, packed = _camera_frame()
    record = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("p0", "u1", (4,)), ("rgb", "<u4"), ("p1", "u1", (12,))])
    rows = np.zeros(W * H, record)
    rows["x"], rows["y"], rows["z"], rows["rgb"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], packed
    path = tmp_path / "pad.pcd"
    path.write_bytes(_header(["x", "y", "z", "_", "rgb", "_"], [4, 4, 4, 1, 4, 1], ["F", "F", "F", "U", "F", "U"],
                             [1, 1, 1, 4, 1, 12], "binary") + rows.tobytes())
    scan = read_scan(path)
    _check(scan, xyz, rgb)
    assert "_" not in scan.extra and not any(k.startswith("__") for k in scan.extra)


def test_ascii_packed_colour_printed_as_an_integer_and_as_a_float(tmp_path):
    """PCL's ASCII writer prints a TYPE F ``rgb`` as the integer of its 32 bits; other writers print
    the float. Both are the packed colour (before: read as a float number, every colour wrong)."""
    xyz, rgb, packed = _camera_frame(1)
    as_int = "\n".join(f"{x!r} {y!r} {z!r} {int(p)}" for (x, y, z), p in zip(xyz.tolist(), packed.tolist()))
    no_alpha = packed & np.uint32(0x00FFFFFF)  # alpha 0: the float is a tiny subnormal, printable
    as_float = "\n".join(f"{x!r} {y!r} {z!r} {float(f)!r}" for (x, y, z), f in
                         zip(xyz.tolist(), no_alpha.view(np.float32).astype(np.float64).tolist()))
    for name, body in (("int", as_int), ("float", as_float)):
        path = tmp_path / f"{name}.pcd"
        path.write_bytes(_header(["x", "y", "z", "rgb"], [4] * 4, ["F"] * 4, [1] * 4, "ascii")
                         + body.encode() + b"\n")
        _check(read_scan(path), xyz, rgb)


def test_fields_of_several_values_become_columns_of_their_own(tmp_path):
    xyz, rgb, packed = _camera_frame(2)
    hist = np.random.default_rng(3).random((W * H, 33)).astype(np.float32)
    label = np.arange(W * H, dtype=np.uint32) % 4
    record = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4"), ("fpfh", "<f4", (33,)), ("label", "<u4")])
    rows = np.zeros(W * H, record)
    rows["x"], rows["y"], rows["z"] = xyz.T
    rows["rgb"], rows["fpfh"], rows["label"] = packed.view(np.float32), hist, label
    path = tmp_path / "count.pcd"
    path.write_bytes(_header(["x", "y", "z", "rgb", "fpfh", "label"], [4] * 6, ["F", "F", "F", "F", "F", "U"],
                             [1, 1, 1, 1, 33, 1], "binary") + rows.tobytes())
    scan = read_scan(path)
    _check(scan, xyz, rgb)
    assert np.array_equal(np.stack([scan.extra[f"fpfh_{j}"] for j in range(33)], axis=1), hist)
    assert np.array_equal(scan.semantic, label)  # PCL's label: a label alias, as documented


def test_damaged_or_unsupported_pcd_headers_are_input_errors_not_crashes(tmp_path):
    xyz, rgb, packed = _camera_frame()
    record = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    rows = np.zeros(W * H, record)
    rows["x"], rows["y"], rows["z"], rows["rgb"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], packed
    good = _header(["x", "y", "z", "rgb"], [4] * 4, ["F", "F", "F", "U"], [1] * 4, "binary")
    cases = {
        "truncated": (good + rows.tobytes()[:-10], "truncated"),
        "no z": (_header(["x", "y", "rgb"], [4] * 3, ["F", "F", "U"], [1] * 3, "binary") + rows.tobytes(), "no z field"),
        "sizes": (_header(["x", "y", "z", "rgb"], [4] * 3, ["F", "F", "F", "U"], [1] * 4, "binary") + rows.tobytes(), "disagree"),
        "type": (_header(["x", "y", "z", "rgb"], [4, 4, 4, 3], ["F", "F", "F", "U"], [1] * 4, "binary") + rows.tobytes(), "U 3"),
        "padded compressed": (_header(["x", "y", "z", "_"], [4] * 4, ["F", "F", "F", "U"], [1] * 4, "binary_compressed")
                              + b"\0" * 64, "padding fields"),
    }
    for name, (data, message) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.pcd"
        path.write_bytes(data)
        with pytest.raises(InputError, match=message):
            read_scan(path)


def test_a_viewpoint_that_is_not_the_identity_is_named(tmp_path, caplog):
    xyz, rgb, packed = _camera_frame()
    rows = np.zeros(W * H, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")]))
    rows["x"], rows["y"], rows["z"], rows["rgb"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], packed
    path = tmp_path / "vp.pcd"
    path.write_bytes(_header(["x", "y", "z", "rgb"], [4] * 4, ["F", "F", "F", "U"], [1] * 4, "binary",
                             viewpoint="0.1 -0.6 0.45 0.9239 -0.3827 0 0") + rows.tobytes())
    with caplog.at_level("WARNING", logger="icm3d"):
        _check(read_scan(path), xyz, rgb)
    assert "VIEWPOINT" in caplog.text and "not applied" in caplog.text


def test_an_organised_cloud_stays_organised_through_segment_output_and_export(tmp_path):
    """WIDTH x HEIGHT of a depth camera's PCD is kept by every writer (PLY as a comment, NPZ as
    ``organised``), so the exported PCD still suits PCL's organised algorithms; NaN points stay."""
    from icm3d_cli.cli.app import app
    from icm3d_cli.io import write_scan
    from icm3d_cli.scan import Segmentation
    from typer.testing import CliRunner

    xyz, rgb, packed = _camera_frame(4)
    rows = np.zeros(W * H, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")]))
    rows["x"], rows["y"], rows["z"], rows["rgb"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], packed
    path = tmp_path / "frame.pcd"
    path.write_bytes(_header(["x", "y", "z", "rgb"], [4] * 4, ["F", "F", "F", "U"], [1] * 4, "binary") + rows.tobytes())
    scan = read_scan(path)
    assert scan.organised == (W, H)
    info = CliRunner().invoke(app, ["info", "--json", str(path)])
    assert info.exit_code == 0 and '"organised": [8, 5]' in info.stdout
    for suffix in (".ply", ".npz", ".pcd"):
        back = read_scan(write_scan(tmp_path / f"copy{suffix}", scan))
        assert back.organised == (W, H), suffix
        _check(back, xyz, rgb)
    assert read_scan(write_scan(tmp_path / "part.ply", scan.subset(np.arange(10)))).organised is None
    instance = (np.arange(W * H) % 3).astype(np.int32)
    instance[~np.isfinite(xyz).all(axis=1)] = 0
    seg = Segmentation(instance, np.where(instance > 0, 7, -1).astype(np.int32), np.full(W * H, 0.5, np.float32))
    write_scan(tmp_path / "frame.icm3d.ply", scan, seg)  # what segment writes
    result = CliRunner().invoke(app, ["export", str(tmp_path / "frame.icm3d.ply"), "--to", "pcd", "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.stderr
    head = (tmp_path / "out" / "frame.pcd").read_bytes()[:400].decode("ascii", "replace")
    assert f"WIDTH {W}\nHEIGHT {H}\n" in head and f"POINTS {W * H}\n" in head
    exported = read_scan(tmp_path / "out" / "frame.pcd")
    _check(exported, xyz, rgb)
    assert np.array_equal(exported.instance, instance)


def test_binary_pcd_written_here_reads_in_open3d_as_its_own(tmp_path):
    """The binary writer is icm3d's: Open3D's tensor and legacy readers take its files as
    their own (the same attributes, dtypes and values as Open3D's writer gives)."""
    import open3d as o3d

    from icm3d_cli.io import write_scan
    from icm3d_cli.scan import Scan

    rng = np.random.default_rng(5)
    n = 50
    scan = Scan(xyz=rng.random((n, 3)).astype(np.float32), rgb=rng.integers(0, 256, (n, 3), dtype=np.uint8),
                instance=rng.integers(0, 4, n).astype(np.int32), semantic=rng.integers(-1, 5, n).astype(np.int32),
                extra={"normal_x": rng.random(n).astype(np.float32), "normal_y": rng.random(n).astype(np.float32),
                       "normal_z": rng.random(n).astype(np.float32), "ring": rng.integers(0, 64, n).astype(np.uint16)})
    ours = o3d.t.io.read_point_cloud(str(write_scan(tmp_path / "ours.pcd", scan)))
    assert o3d.t.io.write_point_cloud(str(tmp_path / "theirs.pcd"), ours)
    theirs = o3d.t.io.read_point_cloud(str(tmp_path / "theirs.pcd"))
    assert set(ours.point) == set(theirs.point) >= {"positions", "colors", "normals", "instance", "semantic", "ring"}
    for name in ours.point:
        assert ours.point[name].dtype == theirs.point[name].dtype, name
        assert np.array_equal(ours.point[name].numpy(), theirs.point[name].numpy()), name
    assert np.array_equal(ours.point.colors.numpy(), scan.rgb)  # and every value is the scan's own
    assert np.array_equal(ours.point.positions.numpy(), scan.xyz)
    assert np.array_equal(ours.point.instance.numpy().ravel(), scan.instance)
    assert np.array_equal(ours.point.semantic.numpy().ravel(), scan.semantic)
    assert np.array_equal(ours.point.ring.numpy().ravel(), scan.extra["ring"])
    assert np.array_equal(ours.point.normals.numpy(), np.stack([scan.extra[f"normal_{a}"] for a in "xyz"], axis=1))
    legacy = o3d.io.read_point_cloud(str(tmp_path / "ours.pcd"))
    assert np.allclose(np.asarray(legacy.points), scan.xyz) and np.allclose(np.asarray(legacy.colors) * 255, scan.rgb)


def test_an_organised_depth_image_array_reads_row_by_row(tmp_path):
    xyz, rgb, _ = _camera_frame(6)
    image = np.concatenate([xyz, rgb.astype(np.float32)], axis=1).reshape(H, W, 6)
    np.save(tmp_path / "frame.npy", image)
    scan = read_scan(tmp_path / "frame.npy")
    assert scan.organised == (W, H)
    _check(scan, xyz, rgb)
    np.savez(tmp_path / "frame.npz", xyz=xyz.reshape(H, W, 3), rgb=rgb.reshape(H, W, 3))
    scan = read_scan(tmp_path / "frame.npz")
    assert scan.organised == (W, H)
    _check(scan, xyz, rgb)


def _ascii(tmp_path, name, fields, sizes, types, rows, points=None, extra_header=""):
    n = len(rows) if points is None else points
    text = ("VERSION 0.7\n" f"FIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\nTYPE {' '.join(types)}\n"
            f"COUNT {' '.join('1' for _ in fields)}\n{extra_header}POINTS {n}\nDATA ascii\n" + "".join(r + "\n" for r in rows))
    path = tmp_path / name
    path.write_text(text)
    return path


def test_ascii_pcd_edge_cases_read_exactly_or_are_input_errors(tmp_path):
    """64-bit integers beyond float64's 2^53 read exactly; a header with POINTS but no WIDTH
    (PCD 0.5/0.6) is one row; a VIEWPOINT of the wrong length is ignored; an integer field
    holding nan or a fraction, and a number NumPy cannot parse, are input errors."""
    big = _ascii(tmp_path, "big.pcd", ["x", "y", "z", "id", "t"], [4, 4, 4, 8, 8], ["F", "F", "F", "U", "I"],
                 ["1 2 3 9007199254740993 -9223372036854775808", "4 5 6 18446744073709551615 1700000000123456789"],
                 extra_header="WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0\n")
    scan = read_scan(big)
    assert scan.extra["id"].dtype == np.uint64 and scan.extra["id"].tolist() == [9007199254740993, 2**64 - 1]
    assert scan.extra["t"].tolist() == [-2**63, 1700000000123456789]
    assert scan.num_points == 2 and scan.organised is None
    from icm3d_cli.io import write_scan

    again = read_scan(write_scan(tmp_path / "again.pcd", scan, ascii=True))
    assert again.extra["id"].tolist() == scan.extra["id"].tolist() and again.extra["t"].tolist() == scan.extra["t"].tolist()
    for name, value, message in (("nan", "nan", "not a whole number"), ("frac", "1.5", "not a whole number"),
                                 ("under", "1_0", "not a number"), ("big", "99999999999", "not a whole number")):
        path = _ascii(tmp_path, f"{name}.pcd", ["x", "y", "z", "instance"], [4, 4, 4, 4], ["F", "F", "F", "I"],
                      ["1 2 3 1", f"4 5 6 {value}"])
        with pytest.raises(InputError, match=message):
            read_scan(path)
    empty = tmp_path / "empty.pcd"
    empty.write_bytes(_header(["x", "y", "z"], [4] * 3, ["F"] * 3, [1] * 3, "binary", width=0, height=1))
    with pytest.raises(InputError, match="no points"):
        read_scan(empty)


def test_the_pcd_writer_stores_what_pcd_can_and_names_what_it_cannot(tmp_path):
    from icm3d_cli.cli.app import app
    from icm3d_cli.io import write_scan
    from icm3d_cli.scan import Scan
    from typer.testing import CliRunner

    n = 6
    xyz = np.arange(3 * n, dtype=np.float32).reshape(n, 3)
    scan = Scan(xyz=xyz, extra={"half": np.arange(n, dtype=np.float16) / 4, "höhe": np.arange(n, dtype=np.int16),
                                "two words": np.ones(n, np.uint8)})
    for ascii in (False, True):
        back = read_scan(write_scan(tmp_path / f"w{int(ascii)}.pcd", scan, ascii=ascii))
        assert back.extra["half"].dtype == np.float32 and np.array_equal(back.extra["half"], scan.extra["half"])
        assert np.array_equal(back.extra["höhe"], scan.extra["höhe"]) and "two_words" in back.extra
    np.savez(tmp_path / "odd.npz", xyz=xyz, c=np.ones(n, complex))
    for suffix in ("pcd", "ply"):
        result = CliRunner().invoke(app, ["convert", str(tmp_path / "odd.npz"), str(tmp_path / f"odd.{suffix}")])
        assert result.exit_code == 3 and f"which {suffix.upper()} cannot store" in result.stderr and "internal" not in result.stderr
        assert not (tmp_path / f"odd.{suffix}").exists() and not list(tmp_path.glob(".odd*"))
