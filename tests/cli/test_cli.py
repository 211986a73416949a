"""The CLI through Typer's CliRunner, and once through a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli import __version__
from icm3d_cli.cli.app import app
from icm3d_cli.io import read_scan, write_scan
from tests.conftest import make_scan

runner = CliRunner()
COMMANDS = ["segment", "train", "evaluate", "export", "info", "convert"]


def run(*args: str):
    return runner.invoke(app, list(args))


def test_version():
    result = run("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"icm3d {__version__}"


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_names_options_and_exit_codes(command):
    result = run(*([command] if command else []), "--help")
    assert result.exit_code == 0
    assert "Exit codes" in result.stdout and "incompatible model" in result.stdout
    assert "--" in result.stdout  # options are listed


def test_segment_help_lists_the_shipped_models(tmp_path, monkeypatch):
    import icm3d_cli.pipeline.models as models
    from icm3d_cli.pipeline.models import shipped_model_names

    help_text = runner.invoke(app, ["segment", "--help"], env={"COLUMNS": "300"}).stdout  # one line per option
    names = shipped_model_names()
    assert names[0] == "indoor-synthetic" and {"scannet-dev", "tabletop-synthetic"} <= set(names)
    assert f"({', '.join(names)})" in help_text
    for name in ("b-model", "indoor-synthetic", "a-model"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text("{}")
    (tmp_path / "no-config").mkdir()
    monkeypatch.setattr(models, "shipped_models_dir", lambda: tmp_path)
    assert shipped_model_names() == ["indoor-synthetic", "a-model", "b-model"]  # the default first
    monkeypatch.setattr(models, "shipped_models_dir", lambda: tmp_path / "absent")
    assert shipped_model_names() == []


def test_bad_global_options_exit_2():
    assert run("--device", "gpu", "info", "x.ply").exit_code == 2
    assert run("--threads", "0", "info", "x.ply").exit_code == 2
    assert run("no-such-command").exit_code == 2


def test_info_table_and_json(tmp_path):
    path = write_scan(tmp_path / "a.ply", make_scan(n=123))
    table = run("info", str(path))
    assert table.exit_code == 0 and "123" in table.stdout
    result = run("info", "--json", str(path))
    row = json.loads(result.stdout)
    assert row["points"] == 123 and row["colours"] is True and row["precision"] == "float32"
    assert row["label_fields"]["instance"] == "instance"


def test_info_table_names_a_few_fields_and_counts_the_rest():
    from icm3d_cli.cli.info import TABLE_FIELDS, _field_list

    names = [f"f{i}" for i in range(TABLE_FIELDS + 4)]
    assert _field_list(names) == ", ".join(names[:TABLE_FIELDS]) + " +4 more (--json lists them)"
    assert _field_list(names[:2]) == "f0, f1" and _field_list([]) == "-"


def test_info_bad_file_one_line_exit_3(tmp_path):
    (tmp_path / "bad.ply").write_text("not a ply\n")
    result = run("info", str(tmp_path / "bad.ply"))
    assert result.exit_code == 3
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "bad.ply" in lines[0]
    assert "Traceback" not in result.stderr


def test_info_batch_goes_on_past_bad_file(tmp_path):
    good = write_scan(tmp_path / "good.ply", make_scan(n=10))
    (tmp_path / "bad.pcd").write_text("garbage")
    result = run("info", "--json", str(tmp_path / "bad.pcd"), str(good))
    assert result.exit_code == 1
    assert json.loads(result.stdout)["file"] == str(good)
    assert "bad.pcd" in result.stderr


def test_info_describes_the_clouds_of_a_folder_and_names_missing_and_empty_ones(tmp_path):
    scans = tmp_path / "scans"
    scans.mkdir()
    write_scan(scans / "a.ply", make_scan(n=10))
    write_scan(scans / "a.icm3d.ply", make_scan(n=11))  # an output is a cloud worth describing too
    (scans / "notes.md").write_text("not a cloud")
    result = run("info", "--json", str(scans))
    assert result.exit_code == 0, result.stderr
    assert [json.loads(line)["points"] for line in result.stdout.splitlines()] == [11, 10]
    (tmp_path / "empty").mkdir()
    missing = run("info", str(tmp_path / "empty"), str(tmp_path / "absent"), str(scans / "a.ply"))
    assert missing.exit_code == 1
    assert "empty: holds no point-cloud files" in missing.stderr and "absent: no such file" in missing.stderr
    assert "2 of 3 files could not be read" in missing.stderr


def test_verbose_shows_traceback(tmp_path):
    (tmp_path / "bad.ply").write_text("not a ply\n")
    result = run("--verbose", "info", str(tmp_path / "bad.ply"))
    assert result.exit_code == 3 and "Traceback" in result.stderr


@pytest.mark.parametrize("typed,meant", [
    (["segment", "a.ply", "--verbose"], ["--verbose", "segment", "a.ply"]),
    (["--threads", "2", "info", "-q", "a.ply"], ["--threads", "2", "-q", "info", "a.ply"]),
    (["--device", "cpu", "segment", "a.ply", "-v", "-o", "out"], ["--device", "cpu", "-v", "segment", "a.ply", "-o", "out"]),
    (["--verbose", "info", "a.ply"], ["--verbose", "info", "a.ply"]),
    (["info", "--", "--verbose"], ["info", "--", "--verbose"]),  # a file named --verbose
    (["--help"], ["--help"]),
])
def test_global_flags_after_the_subcommand_move_in_front_of_it(typed, meant):
    from icm3d_cli.cli.app import hoist_global_flags

    assert hoist_global_flags(typed) == meant


@pytest.mark.parametrize("args,message", [
    (["segment", "x.ply", "--bogus"], "error: No such option: --bogus (see "),
    (["--threads", "0", "info", "x.ply"], "--threads must be at least 1"),
    (["segment", "x.ply", "--block-size", "abc"], "'--block-size'"),
    (["nosuch"], "No such command 'nosuch'"),
])
def test_an_option_mistake_is_one_line_and_exit_2(args, message):
    """As every other error: one line, not the parser's usage block and boxed message."""
    done = subprocess.run([sys.executable, "-m", "icm3d_cli", *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    alone = subprocess.run([sys.executable, "-m", "icm3d_cli"], capture_output=True, text=True, timeout=120)
    assert alone.returncode == 2 and "Usage: " in alone.stdout + alone.stderr  # no command: the help


def test_train_alone_shows_its_help_instead_of_starting_a_run(tmp_path):
    done = subprocess.run([sys.executable, "-m", "icm3d_cli", "train"], capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert done.returncode == 2 and "--data" in done.stdout + done.stderr
    assert not (tmp_path / "runs").exists()


def test_verbose_after_the_subcommand_shows_the_traceback(tmp_path):
    (tmp_path / "bad.ply").write_text("not a ply\n")
    done = subprocess.run([sys.executable, "-m", "icm3d_cli", "info", str(tmp_path / "bad.ply"), "--verbose"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 3 and "Traceback" in done.stderr


@pytest.mark.parametrize("target", ["b.ply", "b.npz", "b.pcd"])
def test_convert_keeps_everything(tmp_path, target):
    scan = make_scan(n=77, dtype=np.float64)
    source = write_scan(tmp_path / "a.ply", scan)
    result = run("convert", str(source), str(tmp_path / target))
    assert result.exit_code == 0, result.stderr
    back = read_scan(tmp_path / target)
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    assert back.xyz.dtype == np.float64
    np.testing.assert_array_equal(back.rgb, scan.rgb)
    np.testing.assert_array_equal(back.instance, scan.instance)
    np.testing.assert_array_equal(back.semantic, scan.semantic)
    assert back.extra.keys() == scan.extra.keys()
    for name, values in scan.extra.items():
        np.testing.assert_array_equal(back.extra[name], values)
        assert back.extra[name].dtype == values.dtype, name


@pytest.mark.parametrize("source_name,fields", [("a.pcd", "instance=seg_id,semantic=cls"), ("a.npy", "instance=6,semantic=7")])
def test_convert_writes_named_label_fields_as_labels(tmp_path, source_name, fields):
    """The route docs/custom-data.md gives for PCD / NPY training data: fields named with --fields
    come out as ``instance`` / ``semantic``, so the converted file is read back with its labels."""
    scan = make_scan(n=40, extra=False)
    if source_name.endswith(".npy"):  # columns x y z r g b, then instance (c6) and semantic (c7)
        table = np.column_stack([scan.xyz, scan.rgb, scan.instance, scan.semantic]).astype(np.float64)
        np.save(tmp_path / source_name, table)
    else:
        plain = type(scan)(xyz=scan.xyz, rgb=scan.rgb, extra={"seg_id": scan.instance, "cls": scan.semantic})
        write_scan(tmp_path / source_name, plain)
        assert read_scan(tmp_path / source_name).instance is None  # the names are not recognised alone
    result = run("convert", "--fields", fields, str(tmp_path / source_name), str(tmp_path / "b.ply"))
    assert result.exit_code == 0, result.stderr
    back = read_scan(tmp_path / "b.ply")
    np.testing.assert_array_equal(back.instance, scan.instance)
    np.testing.assert_array_equal(back.semantic, scan.semantic)
    assert back.field_sources["instance"] == "instance" and back.extra == {}


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_convert_scale_rescales_the_coordinates_only(tmp_path, dtype):
    scan = make_scan(n=30, dtype=dtype)
    scan.xyz *= 1000.0  # millimetres
    source = write_scan(tmp_path / "mm.ply", scan)
    result = run("convert", "--scale", "0.001", str(source), str(tmp_path / "m.ply"))
    assert result.exit_code == 0, result.stderr
    back = read_scan(tmp_path / "m.ply")
    assert back.xyz.dtype == dtype
    np.testing.assert_allclose(back.xyz, scan.xyz * 0.001, rtol=1e-6)
    np.testing.assert_array_equal(back.instance, scan.instance)
    np.testing.assert_array_equal(back.rgb, scan.rgb)
    bad = run("convert", "--scale", "0", str(source), str(tmp_path / "z.ply"))
    assert bad.exit_code == 2 and "--scale" in bad.stderr and not (tmp_path / "z.ply").exists()


def test_convert_refuses_to_overwrite(tmp_path):
    source = write_scan(tmp_path / "a.ply", make_scan(n=5))
    (tmp_path / "b.ply").write_bytes(b"keep me")
    result = run("convert", str(source), str(tmp_path / "b.ply"))
    assert result.exit_code == 2 and "--overwrite" in result.stderr
    assert (tmp_path / "b.ply").read_bytes() == b"keep me"
    assert run("convert", "--overwrite", str(source), str(tmp_path / "b.ply")).exit_code == 0


def test_convert_non_finite_kept(tmp_path):
    scan = make_scan(n=30)
    scan.xyz[:2] = np.nan
    source = write_scan(tmp_path / "a.ply", scan)
    result = run("convert", str(source), str(tmp_path / "b.npz"))
    assert result.exit_code == 0
    assert "2 of 30 points have non-finite coordinates" in result.stderr
    assert read_scan(tmp_path / "b.npz").num_points == 30


def test_convert_unwritable_format(tmp_path):
    source = write_scan(tmp_path / "a.ply", make_scan(n=5))
    result = run("convert", str(source), str(tmp_path / "b.txt"))
    assert result.exit_code == 2 and "cannot write TXT" in result.stderr
    result = run("convert", str(tmp_path / "missing.ply"), str(tmp_path / "noext"))  # found before reading
    assert result.exit_code == 2 and "cannot tell the format to write from its suffix" in result.stderr


def test_real_subprocess(tmp_path):
    """The installed entry points, as a user runs them."""
    source = write_scan(tmp_path / "a.ply", make_scan(n=40))
    done = subprocess.run([sys.executable, "-m", "icm3d_cli", "convert", str(source), str(tmp_path / "a.pcd")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert read_scan(tmp_path / "a.pcd").num_points == 40
    missing = subprocess.run([sys.executable, "-m", "icm3d_cli", "info", str(tmp_path / "none.ply")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 3 and missing.stdout == ""
    assert missing.stderr.strip() == f"error: {tmp_path / 'none.ply'}: no such file"


@pytest.mark.parametrize("argv", [["--help"], ["segment", "--help"], ["train", "--help"], ["export", "--help"]])
def test_help_does_not_import_heavy_modules(argv):
    code = ("import sys\nfrom icm3d_cli.cli.app import app\ntry:\n    app(%r)\nexcept SystemExit:\n    pass\n"
            "print('HEAVY', [m for m in ('torch', 'open3d', 'numpy') if m in sys.modules])" % argv)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "Usage" in done.stdout and done.stdout.strip().splitlines()[-1] == "HEAVY []"
