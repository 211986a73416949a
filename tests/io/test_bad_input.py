"""Bad input: a clear InputError (exit 3), and nothing half-written."""

from __future__ import annotations

import numpy as np
import pytest

from icm3d_cli.errors import EXIT_BAD_INPUT, InputError, OutputExistsError
from icm3d_cli.io import read_scan, write_scan
from tests.conftest import make_scan


def read_error(path, **kw) -> str:
    with pytest.raises(InputError) as info:
        read_scan(path, **kw)
    assert info.value.exit_code == EXIT_BAD_INPUT
    return str(info.value)


def test_missing_file(tmp_path):
    assert "no such file" in read_error(tmp_path / "nope.ply")


def test_unknown_suffix(tmp_path):
    (tmp_path / "a.obj").write_text("v 0 0 0\n")
    msg = read_error(tmp_path / "a.obj")
    assert "unknown file type '.obj'" in msg and "--format" in msg


def test_empty_file(tmp_path):
    (tmp_path / "a.ply").write_bytes(b"")
    assert "empty" in read_error(tmp_path / "a.ply")


@pytest.mark.parametrize("suffix", [".ply", ".npz", ".pcd"])
def test_zero_points(tmp_path, suffix):
    if suffix == ".npz":
        np.savez(tmp_path / "a.npz", xyz=np.zeros((0, 3)))
    elif suffix == ".ply":
        (tmp_path / "a.ply").write_bytes(
            b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        )
    else:
        (tmp_path / "a.pcd").write_text(
            "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\nPOINTS 0\nDATA ascii\n"
        )
    assert "no points" in read_error(tmp_path / f"a{suffix}")


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".npy", ".npz"])
def test_truncated(tmp_path, suffix):
    scan = make_scan(n=500)
    full = tmp_path / f"full{suffix}"
    if suffix == ".npy":
        np.save(full, np.hstack([scan.xyz, scan.rgb]).astype(np.float32))
    else:
        write_scan(full, scan)
    data = full.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) // 2])
    read_error(cut)


@pytest.mark.parametrize("damage,message", [
    ("half the rows", "declares 500 points but the file holds 250 data rows"),
    ("cut mid-row", "data row 301 holds 1 values, not 6"),
    ("a junk row", "data row 8 holds a value that is not a number"),
    ("a short row", "data row 8 holds 2 values"),
    ("rows that make up for each other", "data row 8 holds"),  # as many values in all as the header says
])
def test_a_damaged_ascii_pcd_is_refused_not_read_as_zeros(tmp_path, damage, message, monkeypatch):
    """Open3D reads an ASCII PCD with missing rows as zeros or uninitialised memory. (Checked in
    chunks of 64 lines here, as large files are, so damage after the first chunk is found too.)"""
    import icm3d_cli.io.pcd as pcd

    real = pcd._ascii_table
    monkeypatch.setattr(pcd, "_ascii_table", lambda path, header, chunk=0: real(path, header, chunk=64))
    scan = make_scan(n=500, extra=False)
    write_scan(tmp_path / "full.pcd", scan, ascii=True)
    text = (tmp_path / "full.pcd").read_text()
    head, body = text.split("DATA ascii\n")
    rows = body.splitlines()
    rows = {"half the rows": rows[:250], "cut mid-row": rows[:300] + [rows[300][:5]],
            "a junk row": rows[:7] + ["abc " * len(rows[7].split())] + rows[8:],
            "a short row": rows[:7] + [" ".join(rows[7].split()[:2])] + rows[8:],
            "rows that make up for each other": rows[:7] + [" ".join(rows[7].split()[:-1]), rows[8] + " 1"] + rows[9:]}[damage]
    (tmp_path / "bad.pcd").write_text(head + "DATA ascii\n" + "\n".join(rows) + "\n")
    assert message in read_error(tmp_path / "bad.pcd")
    assert read_scan(tmp_path / "full.pcd").num_points == 500


def test_malformed_text(tmp_path):
    (tmp_path / "a.txt").write_text("1 2 3\n4 5\n6 7 8\n")
    assert "malformed" in read_error(tmp_path / "a.txt")


def test_binary_garbage_as_text(tmp_path):
    (tmp_path / "a.xyz").write_bytes(bytes(range(256)) * 4)
    read_error(tmp_path / "a.xyz")


def test_not_a_ply(tmp_path):
    (tmp_path / "a.ply").write_text("hello world\n")
    assert "not a PLY file" in read_error(tmp_path / "a.ply")
    (tmp_path / "b.ply").write_bytes(bytes(range(256)) * 4)  # binary garbage: no decoding error shown
    message = read_error(tmp_path / "b.ply")
    assert "not a PLY file" in message and "codec" not in message


def test_ply_without_vertices(tmp_path):
    (tmp_path / "a.ply").write_bytes(b"ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    assert "no vertex element" in read_error(tmp_path / "a.ply")


def test_unequal_lengths(tmp_path):
    np.savez(tmp_path / "a.npz", xyz=np.zeros((10, 3)), instance=np.zeros(9, int))
    assert "unequal lengths" in read_error(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", xyz=np.zeros((10, 3)), normals=np.zeros((9, 3)))
    assert "9 rows for 10 points" in read_error(tmp_path / "b.npz")


def test_non_integer_labels(tmp_path):
    np.savez(tmp_path / "a.npz", xyz=np.zeros((3, 3)), instance=np.array([0.5, 1, 2]))
    assert "non-integer" in read_error(tmp_path / "a.npz")


def test_unknown_fields_override(tmp_path):
    write_scan(tmp_path / "a.ply", make_scan(n=10))
    assert "no such field" in read_error(tmp_path / "a.ply", fields="instance=nothing")


def test_a_label_column_read_as_colour_is_explained(tmp_path):
    """x y z instance semantic extra: columns 3-5 fit 0-255, so they are read as colours."""
    table = np.column_stack([np.random.default_rng(0).random((20, 3)), np.arange(20) % 4, np.arange(20) % 3, np.ones(20)])
    np.save(tmp_path / "six.npy", table)
    message = read_error(tmp_path / "six.npy", fields="instance=3")
    assert "no such field (other fields: none besides the coordinates and colours)" in message
    assert "else as colours when their values fit 0-255" in message


def test_pickled_npy_refused(tmp_path):
    np.save(tmp_path / "a.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    assert "holds pickled Python objects, which icm3d never loads" in read_error(tmp_path / "a.npy")
    write_scan(tmp_path / "b.ply", make_scan(n=5))  # not NumPy at all: not NumPy's "load it unsafely" hint
    message = read_error(tmp_path / "b.ply", fmt="npz")
    assert "is not a NumPy .npy or .npz file" in message and "allow_pickle" not in message


def test_non_finite_points_kept_with_warning(tmp_path, caplog):
    scan = make_scan(n=50)
    scan.xyz[[3, 7, 11]] = np.nan
    scan.xyz[20, 1] = np.inf
    path = write_scan(tmp_path / "a.ply", scan)
    with caplog.at_level("WARNING", logger="icm3d"):
        back = read_scan(path)
    assert "4 of 50 points have non-finite coordinates" in caplog.text
    assert back.num_points == 50
    assert (~back.finite_mask()).sum() == 4


def test_existing_output_not_overwritten(tmp_path):
    target = tmp_path / "a.ply"
    target.write_bytes(b"precious")
    with pytest.raises(OutputExistsError):
        write_scan(target, make_scan(n=10))
    assert target.read_bytes() == b"precious"
    write_scan(target, make_scan(n=10), overwrite=True)
    assert read_scan(target).num_points == 10


def test_failed_write_leaves_nothing(tmp_path, monkeypatch):
    import icm3d_cli.io.ply as ply

    def broken(path, columns, ascii=False, organised=None, target=None):
        path.write_bytes(b"ply\nformat binary_little_endian 1.0\n")  # half a file, then a crash
        raise OSError("disk full")

    monkeypatch.setattr(ply, "write_ply", broken)
    with pytest.raises(OSError):
        write_scan(tmp_path / "a.ply", make_scan(n=10))
    assert list(tmp_path.iterdir()) == []


def test_las_without_laspy(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_laspy(name, *args, **kwargs):
        if name == "laspy":
            raise ImportError("no laspy")
        return real_import(name, *args, **kwargs)

    (tmp_path / "a.las").write_bytes(b"LASF" + bytes(300))
    monkeypatch.setattr(builtins, "__import__", no_laspy)
    assert "pip install 'icm3d[las]'" in read_error(tmp_path / "a.las")


def test_colours_that_are_no_colours_are_read_as_black_with_a_warning(caplog):
    from icm3d_cli.io.fields import to_uint8_colours

    with caplog.at_level("WARNING", logger="icm3d"):
        out = to_uint8_colours(np.array([[np.nan, 0.5, -1.0], [1.0, 1.0, 1.0]]))
    np.testing.assert_array_equal(out, [[0, 128, 0], [255, 255, 255]])
    assert "2 colour values are non-finite or negative" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="icm3d"):
        to_uint8_colours(np.array([[0.2, 0.5, 1.0]]))
    assert caplog.text == ""


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_a_truncated_las_says_so(tmp_path, suffix):
    laspy = pytest.importorskip("laspy")
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = [0.001] * 3
    las = laspy.LasData(header)
    n = 20_000
    las.x, las.y, las.z = np.random.default_rng(0).random((3, n)) * 10
    las.write(str(tmp_path / f"full{suffix}"))
    data = (tmp_path / f"full{suffix}").read_bytes()
    (tmp_path / f"cut{suffix}").write_bytes(data[: len(data) // 2])
    message = read_error(tmp_path / f"cut{suffix}")
    assert ("truncated: its header declares 20,000 points but the file holds" in message if suffix == ".las"
            else "truncated or damaged LAZ: its header declares 20,000 points" in message)
