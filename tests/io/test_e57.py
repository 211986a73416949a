"""E57 reading: coordinates exact and in the file's common frame (poses, spherical), fields kept,
invalid points left out, several scans in one cloud, bad files refused."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.errors import EXIT_BAD_INPUT, InputError
from icm3d_cli.io import read_scan
from tests.io.e57_files import write_e57

pytest.importorskip("pye57")

runner = CliRunner()


def cartesian(xyz, kind="double", **more):
    fields = {n: (kind, xyz[:, i]) for i, n in enumerate(("cartesianX", "cartesianY", "cartesianZ"))}
    fields.update(more)
    return fields


def test_cartesian_doubles_are_exact_and_fields_kept(tmp_path):
    rng = np.random.default_rng(0)
    xyz = np.c_[500000.0 + rng.random(50) * 30, 5400000.0 + rng.random(50) * 30, rng.random(50) * 3]
    colours = rng.integers(0, 256, (50, 3))
    fields = cartesian(xyz, intensity=("single", rng.random(50)), rowIndex=("int", np.arange(50) + 1000),
                       colorRed=("int", colours[:, 0]), colorGreen=("int", colours[:, 1]),
                       colorBlue=("int", colours[:, 2]), timeStamp=("double", np.arange(50) * 0.25))
    write_e57(tmp_path / "a.e57", [{"fields": fields}])
    scan = read_scan(tmp_path / "a.e57")
    assert scan.xyz.dtype == np.float64 and np.array_equal(scan.xyz, xyz)  # georeferenced: every digit
    assert np.array_equal(scan.rgb, colours.astype(np.uint8))
    assert scan.extra["rowIndex"].dtype == np.uint16 and np.array_equal(scan.extra["rowIndex"], np.arange(50) + 1000)
    assert scan.extra["intensity"].dtype == np.float32
    assert np.array_equal(scan.extra["timeStamp"], np.arange(50) * 0.25)
    assert "scan_index" not in scan.extra  # one scan: nothing to tell apart
    assert scan.units == ("metre", 1.0)


def naive_rotate(q, v):
    """``q v q*`` with quaternion products written out (the reference for the pose)."""
    def mul(a, b):
        aw, ax, ay, az = a
        bw, bx, by, bz = b
        return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)
    norm = math.sqrt(sum(c * c for c in q))
    q = tuple(c / norm for c in q)
    conj = (q[0], -q[1], -q[2], -q[3])
    return np.array(mul(mul(q, (0.0, *v)), conj)[1:])


def test_pose_moves_each_scan_into_the_common_frame(tmp_path):
    rng = np.random.default_rng(1)
    a, b = rng.random((20, 3)) * 5, rng.random((30, 3)) * 5
    turn = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # 90 degrees about z
    tilted = (0.9, 0.3, -0.2, 0.1)  # not of unit length: a pose is normalised
    write_e57(tmp_path / "two.e57", [
        {"fields": cartesian(a), "pose": (turn, (100.0, 200.0, 3.0))},
        {"fields": cartesian(b), "pose": (tilted, (-1.0, 0.5, 0.0))},
    ])
    scan = read_scan(tmp_path / "two.e57")
    expected = np.r_[np.c_[-a[:, 1] + 100.0, a[:, 0] + 200.0, a[:, 2] + 3.0],
                     np.array([naive_rotate(tilted, p) for p in b]) + (-1.0, 0.5, 0.0)]
    np.testing.assert_allclose(scan.xyz, expected, rtol=0, atol=1e-9)
    assert np.array_equal(scan.extra["scan_index"], np.r_[np.zeros(20), np.ones(30)])


def test_spherical_coordinates(tmp_path):
    rae = np.array([[2.0, math.pi / 2, 0.0], [1.0, 0.0, math.pi / 2], [3.0, math.pi, -math.pi / 6],
                    [4.0, math.pi / 4, math.pi / 3]])
    fields = {"sphericalRange": ("double", rae[:, 0]), "sphericalAzimuth": ("double", rae[:, 1]),
              "sphericalElevation": ("double", rae[:, 2])}
    write_e57(tmp_path / "s.e57", [{"fields": fields}])
    r, az, el = rae.T
    expected = np.c_[r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]
    np.testing.assert_allclose(read_scan(tmp_path / "s.e57").xyz, expected, atol=1e-12)
    np.testing.assert_allclose(expected[:3], [[0, 2, 0], [0, 0, 1], [-3 * math.cos(math.pi / 6), 0, -1.5]], atol=1e-12)


def test_scaled_integer_coordinates(tmp_path):
    xyz = np.round(np.random.default_rng(2).random((40, 3)) * 10, 3)  # millimetre steps
    write_e57(tmp_path / "i.e57", [{"fields": cartesian(xyz, kind=("scaled", 0.001))}])
    np.testing.assert_allclose(read_scan(tmp_path / "i.e57").xyz, xyz, atol=1e-9)


def test_invalid_points_are_left_out_and_counted(tmp_path, caplog):
    xyz = np.random.default_rng(3).random((10, 3))
    state = np.array([0, 1, 0, 2, 0, 0, 0, 1, 0, 0])
    write_e57(tmp_path / "v.e57", [{"fields": cartesian(xyz, cartesianInvalidState=("int", state),
                                                        intensity=("single", np.arange(10)))}])
    with caplog.at_level(logging.WARNING, logger="icm3d"):
        scan = read_scan(tmp_path / "v.e57")
    assert np.array_equal(scan.xyz, xyz[state == 0])
    assert np.array_equal(scan.extra["intensity"], np.flatnonzero(state == 0).astype(np.float32))
    assert "cartesianInvalidState" not in scan.extra
    assert "3 of 10 points have no valid position" in caplog.text


def test_colour_limits_and_missing_fields_across_scans(tmp_path, caplog):
    rng = np.random.default_rng(4)
    wide = np.array([[0, 65535, 32768], [65535, 0, 257]])
    first = cartesian(rng.random((2, 3)), colorRed=("int", wide[:, 0]), colorGreen=("int", wide[:, 1]),
                      colorBlue=("int", wide[:, 2]), intensity=("single", [0.5, 0.25]))
    second = cartesian(rng.random((3, 3)), colorRed=("int", [10, 20, 30]), colorGreen=("int", [1, 2, 3]),
                       colorBlue=("int", [0, 0, 255]))
    write_e57(tmp_path / "c.e57", [{"fields": first, "colour_limits": (0, 65535)},
                                   {"fields": second, "colour_limits": (0, 255)}])
    with caplog.at_level(logging.WARNING, logger="icm3d"):
        scan = read_scan(tmp_path / "c.e57")
    assert np.array_equal(scan.rgb, [[0, 255, 128], [255, 0, 1], [10, 1, 0], [20, 2, 0], [30, 3, 255]])
    assert np.array_equal(scan.extra["intensity"], [0.5, 0.25, 0, 0, 0])
    assert "field intensity is missing from scan 1; 0 there" in caplog.text


def test_a_scan_without_valid_points_keeps_the_others_numbered(tmp_path):
    xyz = np.random.default_rng(5).random((4, 3))
    write_e57(tmp_path / "e.e57", [
        {"fields": cartesian(xyz, cartesianInvalidState=("int", [2, 2, 2, 2]))},
        {"fields": cartesian(xyz, cartesianInvalidState=("int", [0, 0, 0, 0]))},
    ])
    scan = read_scan(tmp_path / "e.e57")
    assert scan.num_points == 4 and np.array_equal(scan.extra["scan_index"], [1, 1, 1, 1])


def read_error(path) -> str:
    with pytest.raises(InputError) as info:
        read_scan(path)
    assert info.value.exit_code == EXIT_BAD_INPUT
    return str(info.value)


def test_bad_files_are_input_errors(tmp_path):
    (tmp_path / "text.e57").write_text("x y z\n1 2 3\n")
    assert "not an E57 file" in read_error(tmp_path / "text.e57")
    write_e57(tmp_path / "whole.e57", [{"fields": cartesian(np.random.default_rng(6).random((500, 3)))}])
    data = (tmp_path / "whole.e57").read_bytes()
    (tmp_path / "cut.e57").write_bytes(data[: len(data) // 2])
    assert "truncated or damaged" in read_error(tmp_path / "cut.e57")
    write_e57(tmp_path / "none.e57", [{"fields": cartesian(np.zeros((3, 3)), cartesianInvalidState=("int", [1, 1, 2]))}])
    assert "no valid points" in read_error(tmp_path / "none.e57")
    write_e57(tmp_path / "odd.e57", [{"fields": {"intensity": ("single", [1.0, 2.0])}}])
    assert "neither cartesian nor spherical coordinates" in read_error(tmp_path / "odd.e57")


def test_without_pye57_the_message_names_the_extra(tmp_path, monkeypatch):
    import builtins

    write_e57(tmp_path / "a.e57", [{"fields": cartesian(np.zeros((2, 3)))}])
    real = builtins.__import__
    monkeypatch.setattr(builtins, "__import__",
                        lambda name, *a, **k: (_ for _ in ()).throw(ImportError(name)) if name == "pye57" else real(name, *a, **k))
    assert "pip install 'icm3d[e57]'" in read_error(tmp_path / "a.e57")


def test_info_and_convert(tmp_path):
    xyz = np.c_[np.arange(5) + 700000.25, np.arange(5) + 0.5, np.zeros(5)]
    write_e57(tmp_path / "site.e57", [{"fields": cartesian(xyz, intensity=("single", np.arange(5)))}])
    info = runner.invoke(app, ["info", "--json", str(tmp_path / "site.e57")])
    assert info.exit_code == 0, info.output
    row = json.loads(info.stdout)
    assert row["points"] == 5 and row["units"] == {"name": "metre", "metres": 1.0}
    assert row["precision"] == "float64" and row["extra_fields"] == {"intensity": "float32"}
    out = runner.invoke(app, ["convert", str(tmp_path / "site.e57"), str(tmp_path / "site.ply")])
    assert out.exit_code == 0, out.output
    back = read_scan(tmp_path / "site.ply")
    assert back.xyz.dtype == np.float64 and np.array_equal(back.xyz, xyz)
    assert np.array_equal(back.extra["intensity"], np.arange(5, dtype=np.float32))


def test_chunks_read_every_point_once_in_order(tmp_path, monkeypatch):
    import icm3d_cli.io.e57 as e57

    rng = np.random.default_rng(7)
    xyz = rng.random((1003, 3))
    state = (rng.random(1003) < 0.1).astype(int)
    write_e57(tmp_path / "k.e57", [{"fields": cartesian(xyz, cartesianInvalidState=("int", state),
                                                        rowIndex=("int", np.arange(1003)))}])
    monkeypatch.setattr(e57, "CHUNK", 7)  # many chunks, the last one short
    scan = read_scan(tmp_path / "k.e57")
    assert np.array_equal(scan.xyz, xyz[state == 0])
    assert np.array_equal(scan.extra["rowIndex"], np.flatnonzero(state == 0))


def test_normals_turn_with_the_pose_and_float_colours_keep_their_scale(tmp_path):
    xyz = np.zeros((3, 3))
    normals = np.eye(3)
    turn = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # 90 degrees about z
    fields = cartesian(xyz, **{"nor:normalX": ("single", normals[:, 0]), "nor:normalY": ("single", normals[:, 1]),
                               "nor:normalZ": ("single", normals[:, 2])})
    fields.update({"colorRed": ("single", [0.0, 0.5, 1.0]), "colorGreen": ("single", [0.25, 0.25, 0.25]),
                   "colorBlue": ("single", [1.0, 0.0, 0.75])})
    write_e57(tmp_path / "n.e57", [{"fields": fields, "pose": (turn, (5.0, 0.0, 0.0))}])
    scan = read_scan(tmp_path / "n.e57")
    turned = np.c_[scan.extra["nx"], scan.extra["ny"], scan.extra["nz"]]
    np.testing.assert_allclose(turned, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-6)  # no translation
    np.testing.assert_allclose(scan.xyz, [[5, 0, 0]] * 3, atol=1e-12)
    assert np.array_equal(scan.rgb, [[0, 64, 255], [128, 64, 0], [255, 64, 191]])  # 0-1 floats: times 255


def test_a_file_without_scans_says_so(tmp_path):
    import pye57

    pye57.E57(str(tmp_path / "empty.e57"), mode="w").close()
    assert "holds no scans" in read_error(tmp_path / "empty.e57")
