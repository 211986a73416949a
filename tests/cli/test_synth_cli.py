"""`icm3d synth` writes labelled PLY files any PLY reader opens."""

from __future__ import annotations

import numpy as np
from plyfile import PlyData
from typer.testing import CliRunner

from icm3d_cli.cli.app import app

runner = CliRunner()


def test_synth_writes_labelled_ply_and_classes(tmp_path):
    out = tmp_path / "synth"
    result = runner.invoke(app, ["synth", "indoor", "-n", "2", "-o", str(out), "--seed", "3", "--points", "20000"])
    assert result.exit_code == 0, result.stderr
    files = sorted(out.glob("*.ply"))
    assert [f.name for f in files] == ["indoor-s3-0000.ply", "indoor-s3-0001.ply"]
    classes = (out / "classes.txt").read_text().split()
    assert "wall" in classes and "chair" in classes
    vertex = PlyData.read(str(files[0]))["vertex"].data
    assert {"x", "y", "z", "red", "green", "blue", "instance", "semantic"} <= set(vertex.dtype.names)
    assert vertex.dtype["instance"] == np.dtype("<i4") and vertex.dtype["semantic"] == np.dtype("<i4")
    assert len(vertex) == 20000
    assert vertex["semantic"].max() < len(classes) and (vertex["instance"] > 0).any()


def test_synth_is_deterministic_and_refuses_overwrite(tmp_path):
    args = ["synth", "tabletop", "-n", "1", "--seed", "5", "--points", "5000"]
    assert runner.invoke(app, [*args, "-o", str(tmp_path / "a")]).exit_code == 0
    assert runner.invoke(app, [*args, "-o", str(tmp_path / "b")]).exit_code == 0
    name = "tabletop-s5-0000.ply"
    assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    again = runner.invoke(app, [*args, "-o", str(tmp_path / "a")])
    assert again.exit_code == 2 and "--overwrite" in again.stderr


def test_synth_settings_reach_the_generator_and_are_checked(tmp_path):
    from icm3d_cli.data.synthetic import generate_scan

    out = tmp_path / "cluttered"
    result = runner.invoke(app, ["synth", "indoor", "-o", str(out), "--points", "20000", "--settings", "furniture_per_m2=1,clutter=1.5"])
    assert result.exit_code == 0, result.stderr
    vertex = PlyData.read(str(out / "indoor-s0-0000.ply"))["vertex"].data
    expected = generate_scan("indoor", 0, 0, num_points=20000, furniture_per_m2=1.0, clutter=1.5)
    np.testing.assert_array_equal(vertex["semantic"], expected.semantic)
    np.testing.assert_array_equal(vertex["instance"], expected.instance)
    assert (vertex["semantic"] == -1).any()
    for bad, named in (("clutter=lots", "clutter"), ("wobble=1", "wobble"), ("partial_height=2", "partial_height")):
        result = runner.invoke(app, ["synth", "indoor", "-o", str(tmp_path / "x"), "--settings", bad])
        assert result.exit_code == 2 and named in result.stderr, result.stderr
    both = runner.invoke(app, ["synth", "indoor", "-o", str(tmp_path / "y"), "--points", "100", "--settings", "num_points=100"])
    assert both.exit_code == 2 and "--points" in both.stderr
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_synth_unknown_kind(tmp_path):
    result = runner.invoke(app, ["synth", "forest", "-o", str(tmp_path)])
    assert result.exit_code == 2 and "forest" in result.stderr


def test_synth_point_counts_and_output_folder_are_checked(tmp_path):
    for points in ("0", "-5"):
        result = runner.invoke(app, ["synth", "tabletop", "-o", str(tmp_path / "t"), "--points", points])
        assert result.exit_code == 2 and "--points" in result.stderr
    (tmp_path / "afile").write_text("")
    result = runner.invoke(app, ["synth", "tabletop", "-o", str(tmp_path / "afile"), "--points", "100"])
    assert result.exit_code == 2 and "not a folder" in result.stderr
    assert not (tmp_path / "t").exists()
