"""``icm3d segment`` end to end through the CLI: outputs, order, batches, resume, determinism."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.io import read_scan, write_scan
from icm3d_cli.scan import Scan
from tests.pipeline.test_segment_models import box_room, make_model_folder

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]
TRAINED = REPO / "models" / "indoor-synthetic"
TABLETOP = REPO / "models" / "tabletop-synthetic"


def run(*args: str):
    return runner.invoke(app, ["--threads", "1", *map(str, args)])


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return make_model_folder(tmp_path_factory.mktemp("models") / "tiny")


def scan_file(path: Path, seed: int = 0, nan: bool = False) -> Path:
    scan, _, _ = box_room(seed=seed, room=(2.0, 1.5), boxes=3, density=1000.0, encode=False)
    rng = np.random.default_rng(seed)
    scan.extra = {"intensity": rng.random(scan.num_points).astype(np.float32)}
    if nan:
        scan.xyz[::50, 2] = np.nan
    write_scan(path, scan)
    return path


@pytest.fixture
def folder(tmp_path) -> Path:
    d = tmp_path / "scans"
    d.mkdir()
    scan_file(d / "a.ply", 0, nan=True)
    scan_file(d / "b.ply", 1)
    (d / "broken.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00")
    return d


def test_missing_default_model_exits_4_naming_the_folder(tmp_path, monkeypatch):
    from icm3d_cli.pipeline import models

    monkeypatch.setattr(models, "shipped_models_dir", lambda: tmp_path / "models")
    monkeypatch.delenv("ICM3D_MODELS", raising=False)
    result = run("segment", scan_file(tmp_path / "x.ply"))
    assert result.exit_code == 4
    assert "model folder 'indoor-synthetic' is missing" in result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""
    assert not (tmp_path / "x.icm3d.ply").exists()


def test_one_file_every_point_labelled_in_order_with_its_fields(tmp_path, model):
    src = scan_file(tmp_path / "room.ply", nan=True)
    result = run("segment", src, "-m", model)
    assert result.exit_code == 0, result.stderr
    from plyfile import PlyData

    original = read_scan(src)
    vertex = PlyData.read(str(tmp_path / "room.icm3d.ply"))["vertex"]
    names = [p.name for p in vertex.properties]
    assert names[:6] == ["x", "y", "z", "red", "green", "blue"] and names[-3:] == ["instance", "semantic", "score"]
    assert "intensity" in names
    assert np.array_equal(np.c_[vertex["x"], vertex["y"], vertex["z"]], original.xyz, equal_nan=True)
    assert np.array_equal(vertex["intensity"], original.extra["intensity"])
    finite = original.finite_mask()
    assert (vertex["instance"][finite] > 0).all() and (vertex["instance"][~finite] == 0).all()
    assert (vertex["semantic"][~finite] == -1).all()
    doc = json.loads((tmp_path / "room.icm3d.json").read_text())
    assert doc["num_points"] == original.num_points and doc["model"]["name"] == "tiny"
    assert doc["num_non_finite"] == int((~finite).sum()) and doc["classes"][0] == "floor"
    for row in doc["instances"]:
        assert set(row) == {"id", "class_id", "class_name", "score", "num_points", "centroid", "bbox_min", "bbox_max"}
        mask = vertex["instance"] == row["id"]
        assert row["num_points"] == int(mask.sum())
        assert np.allclose(row["centroid"], original.xyz[mask].astype(np.float64).mean(0), atol=1e-5)
        assert np.allclose(row["bbox_min"], original.xyz[mask].min(0), atol=1e-5)
    assert not (tmp_path / "summary.json").exists()  # one file: no batch summary


def test_a_summary_that_cannot_be_written_is_not_reported_as_written(tmp_path, model, monkeypatch):
    import icm3d_cli.pipeline.segment_batch as batch

    for name in ("a", "b"):
        scan_file(tmp_path / f"{name}.ply", seed=ord(name))

    def refused(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(batch, "write_summary", refused)
    result = run("segment", tmp_path, "-m", model)
    assert result.exit_code == 0, result.stderr
    assert "cannot write" in result.stderr and "summary.json (Permission denied)" in result.stderr
    assert "wrote" not in result.stderr.split("summary.json (Permission denied)")[1]


def test_folder_with_a_corrupt_file_resume_and_overwrite(folder, model):
    first = run("segment", folder, "-m", model)
    assert first.exit_code == 1
    assert "broken.ply" in first.stderr and "1 of 3 files failed" in first.stderr
    assert "Traceback" not in first.stderr
    for name in ("a", "b"):
        assert (folder / f"{name}.icm3d.ply").is_file() and (folder / f"{name}.icm3d.json").is_file()
    assert not (folder / "broken.icm3d.ply").exists()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["failed"] == [str(folder / "broken.ply")] and summary["num_ok"] == 2
    rows = {Path(r["input"]).name: r for r in summary["files"]}
    assert rows["broken.ply"]["status"] == "failed" and "broken.ply" in rows["broken.ply"]["error"]
    assert rows["a.ply"]["points"] > 0 and rows["a.ply"]["instances"] >= 1 and rows["a.ply"]["error"] is None
    assert not list(folder.glob(".*tmp*"))  # no temporary files left behind

    stamp = (folder / "a.icm3d.ply").stat().st_mtime_ns
    os.utime(folder / "a.icm3d.ply", ns=(stamp - 10**9, stamp - 10**9))
    again = run("segment", folder, "-m", model)
    assert again.exit_code == 1  # the broken file still fails
    assert "skipped" in again.stderr
    assert (folder / "a.icm3d.ply").stat().st_mtime_ns == stamp - 10**9
    summary = json.loads((folder / "summary.json").read_text())
    assert {r["status"] for r in summary["files"]} == {"skipped", "failed"}
    assert all(r["points"] for r in summary["files"] if r["status"] == "skipped")

    (folder / "broken.ply").unlink()
    redo = run("segment", folder, "-m", model, "--overwrite")
    assert redo.exit_code == 0, redo.stderr
    assert (folder / "a.icm3d.ply").stat().st_mtime_ns != stamp - 10**9
    assert json.loads((folder / "summary.json").read_text())["num_ok"] == 2


def test_an_interrupted_file_is_redone(folder, model, tmp_path):
    (folder / "broken.ply").unlink()
    assert run("segment", folder, "-m", model).exit_code == 0
    (folder / "b.icm3d.json").unlink()  # as if killed between the PLY and the JSON
    result = run("segment", folder, "-m", model)
    assert result.exit_code == 0
    assert "wrote" in result.stderr and "b.icm3d.ply" in result.stderr
    assert (folder / "b.icm3d.json").is_file()


def test_every_input_failing_exits_with_their_code(tmp_path, model):
    bad = tmp_path / "bad.ply"
    bad.write_text("not a ply")
    assert run("segment", bad, "-m", model).exit_code == 3
    assert run("segment", tmp_path / "missing.ply", "-m", model).exit_code == 3
    assert run("segment", str(tmp_path / "*.xyz"), "-m", model).exit_code == 3


def test_same_input_and_model_give_identical_outputs(tmp_path, model):
    """Also with a block worker started for the second run (this scan is done before it starts:
    tests/pipeline/test_block_workers.py has one that shares the blocks)."""
    src = scan_file(tmp_path / "s.ply", seed=3)
    for out, helpers in (("one", "0"), ("two", "1")):
        result = run("segment", src, "-m", model, "-o", tmp_path / out, "--preview", "--block-workers", helpers)
        assert result.exit_code == 0, result.stderr
    for suffix in (".ply", ".png"):
        assert (tmp_path / "one" / f"s.icm3d{suffix}").read_bytes() == (tmp_path / "two" / f"s.icm3d{suffix}").read_bytes()
    a, b = (json.loads((tmp_path / out / "s.icm3d.json").read_text()) for out in ("one", "two"))
    assert "helper_samples" not in a["timings"] and "helper_samples" in b["timings"]
    assert a.pop("timings").keys() == b.pop("timings").keys() - {"helper_samples"}
    assert a == b


def test_out_dir_keeps_subfolders_and_globs_skip_own_outputs(tmp_path, model):
    scan_file(tmp_path / "in" / "x" / "r.ply")
    scan_file(tmp_path / "in" / "y" / "r.ply", seed=1)
    result = run("segment", tmp_path / "in", "--recursive", "-m", model, "-o", tmp_path / "out")
    assert result.exit_code == 0, result.stderr
    assert (tmp_path / "out" / "x" / "r.icm3d.ply").is_file() and (tmp_path / "out" / "y" / "r.icm3d.ply").is_file()
    assert (tmp_path / "out" / "summary.json").is_file()
    flat = run("segment", tmp_path / "in", "-m", model, "-o", tmp_path / "out2")
    assert flat.exit_code == 3 and "in subfolders: add --recursive" in flat.stderr
    collide = run("segment", tmp_path / "in" / "x" / "r.ply", tmp_path / "in" / "y" / "r.ply", "-m", model, "-o", tmp_path / "flat")
    assert collide.exit_code == 2 and "would both write" in collide.stderr
    scan_file(tmp_path / "g" / "s.ply")
    assert run("segment", str(tmp_path / "g" / "*.ply"), "-m", model).exit_code == 0
    again = run("segment", str(tmp_path / "g" / "*.ply"), "-m", model)
    assert again.exit_code == 0 and "s.icm3d.icm3d" not in again.stderr
    assert not (tmp_path / "g" / "s.icm3d.icm3d.ply").exists()


def test_color_by_instance_recolours_and_keeps_the_input_colours(tmp_path, model):
    src = scan_file(tmp_path / "c.ply")
    assert run("segment", src, "-m", model, "--color-by", "instance").exit_code == 0
    from icm3d_cli.render import label_colours

    out = read_scan(tmp_path / "c.icm3d.ply")
    original = read_scan(src)
    assert np.array_equal(out.rgb, label_colours(out.extra["instance"] if "instance" in out.extra else out.instance))
    assert np.array_equal(np.c_[out.extra["input_red"], out.extra["input_green"], out.extra["input_blue"]], original.rgb)


def test_usage_errors_and_the_units_warning(tmp_path, model):
    src = scan_file(tmp_path / "u.ply")
    assert run("segment", src, "-m", model, "--color-by", "rainbow").exit_code == 2
    assert run("segment", src, "-m", model, "--workers", "0").exit_code == 2
    assert run("segment", src, "-m", model, "--score-threshold", "2").exit_code == 2
    assert run("segment", src, "-m", model, "--precision", "fp8").exit_code == 2
    negative = run("segment", src, "-m", model, "--voxel-size", "-1")
    assert negative.exit_code == 2 and "0 (keep every point) or positive" in negative.stderr
    bad_helpers = run("segment", src, "-m", model, "--block-workers", "-1")
    assert bad_helpers.exit_code == 2 and "--block-workers" in bad_helpers.stderr
    assert run("segment", src, "-m", tmp_path / "nomodel").exit_code == 4
    assert list(tmp_path.glob("*.icm3d.*")) == []
    scan = read_scan(src)
    scan.xyz = scan.xyz * 1000.0
    write_scan(tmp_path / "mm.ply", scan)
    result = run("segment", tmp_path / "mm.ply", "-m", model, "--block-size", "1000", "--stride", "500", "--voxel-size", "20")
    assert result.exit_code == 0 and "--scale 0.001" in result.stderr
    quiet = run("segment", tmp_path / "mm.ply", "-m", model, "--scale", "0.001", "--overwrite")
    assert quiet.exit_code == 0 and "--scale" not in quiet.stderr


def test_a_small_scan_with_a_room_model_names_the_tabletop_model(tmp_path, model):
    src = scan_file(tmp_path / "t.ply")  # 2.0 x 1.5 m, boxes under 1.5 m; the test model cuts 1 m blocks
    small = run("segment", src, "-m", model, "-o", tmp_path / "small")
    assert small.exit_code == 0 and "for a tabletop scene try -m tabletop-synthetic" in small.stderr
    assert (tmp_path / "small" / "t.icm3d.ply").is_file()  # a hint, not a refusal
    larger = run("segment", src, "-m", model, "--scale", "2", "-o", tmp_path / "larger")
    assert larger.exit_code == 0 and "tabletop" not in larger.stderr


def test_a_score_threshold_for_a_model_that_decodes_by_votes_is_flagged(tmp_path, model):
    src = scan_file(tmp_path / "v.ply")
    votes = run("segment", src, "-m", TRAINED, "--score-threshold", "0.5", "-o", tmp_path / "votes")
    assert votes.exit_code == 0 and "--score-threshold has no effect" in votes.stderr
    scored = run("segment", src, "-m", model, "--score-threshold", "0.5", "-o", tmp_path / "scored")
    assert scored.exit_code == 0 and "no effect" not in scored.stderr


@pytest.mark.slow
def test_workers_give_the_same_outputs_as_one_process(tmp_path, model):
    for i in range(3):
        scan_file(tmp_path / "in" / f"w{i}.ply", seed=i)
    assert run("segment", tmp_path / "in", "-m", model, "-o", tmp_path / "serial").exit_code == 0
    result = run("segment", tmp_path / "in", "-m", model, "-o", tmp_path / "pool", "--workers", "2")
    assert result.exit_code == 0, result.stderr
    for i in range(3):
        assert (tmp_path / "serial" / f"w{i}.icm3d.ply").read_bytes() == (tmp_path / "pool" / f"w{i}.icm3d.ply").read_bytes()


def test_output_folders_that_cannot_be_written_are_usage_errors_naming_the_file(tmp_path, model):
    src = scan_file(tmp_path / "s.ply", seed=4)
    (tmp_path / "afile").write_text("")
    result = run("segment", src, "-m", model, "-o", tmp_path / "afile")
    assert result.exit_code == 2 and "not a folder" in result.stderr and "internal" not in result.stderr
    huge = tmp_path / "mm.npy"
    np.save(huge, np.random.default_rng(0).random((500, 3)) * [4000, 3000, 2500])  # millimetres
    mixed = run("segment", huge, src, "-m", model, "-o", tmp_path / "out")
    assert mixed.exit_code == 1
    row = [r for r in json.loads((tmp_path / "out" / "summary.json").read_text())["files"] if r["status"] == "failed"]
    assert row[0]["error"].startswith(str(huge)) and "too large to tile" in row[0]["error"]
    if os.geteuid() != 0:  # root may write anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        try:
            denied = run("segment", src, "-m", model, "-o", locked)
            assert denied.exit_code == 2 and "permission" in denied.stderr
        finally:
            locked.chmod(0o755)

def test_outputs_of_another_input_with_the_same_name_are_not_taken_as_done(tmp_path, model):
    first = scan_file(tmp_path / "a" / "w.ply", seed=1)
    second = tmp_path / "b" / "w.npy"
    second.parent.mkdir()
    np.save(second, read_scan(first).xyz)
    assert run("segment", first, "-m", model, "-o", tmp_path / "out").exit_code == 0
    clash = run("segment", second, "-m", model, "-o", tmp_path / "out")
    assert clash.exit_code == 2 and "written for w.ply" in clash.stderr
    assert run("segment", first, "-m", model, "-o", tmp_path / "out").exit_code == 0  # its own: skipped

@pytest.mark.slow
def test_an_export_run_from_another_folder_never_replaces_the_segmented_scan(tmp_path, model, monkeypatch):
    """segment records the scan's absolute path (``input_path``) beside the path it was given, so
    an export run from another folder still knows the scan it must not replace (``--to npz`` of
    ``room.npz`` would be named like it, so it is named ``room.icm3d.npz``), even with --overwrite."""
    scans = tmp_path / "site"
    scans.mkdir()
    scan_file(scans / "room.npz")
    before = (scans / "room.npz").read_bytes()
    monkeypatch.chdir(tmp_path)
    assert run("segment", "site/room.npz", "-m", model, "-o", "labelled").exit_code == 0
    doc = json.loads((tmp_path / "labelled" / "room.icm3d.json").read_text())
    assert doc["input"] == "site/room.npz" and doc["input_path"] == str((scans / "room.npz").resolve())
    monkeypatch.chdir(scans)
    beside = run("export", "../labelled/room.icm3d.ply", "--to", "npz", "-o", ".", "--overwrite")
    assert beside.exit_code == 0 and (scans / "room.icm3d.npz").is_file()  # not room.npz, the scan itself
    assert (scans / "room.npz").read_bytes() == before
    assert run("export", "../labelled/room.icm3d.ply", "--to", "npz", "-o", "exported").exit_code == 0


def parallel_batch(tmp_path: Path, model: Path, files: int) -> tuple[list[str], Path]:
    """``files`` small scans in ``tmp_path/in``, and the command (a real process) that segments
    them two at a time into the returned output folder."""
    import sys

    for i in range(files):
        scan_file(tmp_path / "in" / f"c{i}.ply", seed=i)
    out = tmp_path / "out"
    return [sys.executable, "-m", "icm3d_cli", "--threads", "1", "segment", str(tmp_path / "in"), "-m", str(model),
            "-o", str(out), "--workers", "2"], out


def stop_batch_after_a_file(args: list[str], out: Path, sig: int) -> tuple[int, str]:
    """Run ``args`` in a session of its own, send ``sig`` to its whole process group (as a terminal's
    Ctrl-C or a scheduler does) once a first file's JSON is in ``out``; ``(returncode, stderr)``,
    once no process holds its pipes any more."""
    import signal
    import subprocess
    import time

    # a test run started in the background by a non-interactive shell (`cmd &`) has SIGINT
    # ignored, and the command would inherit that: give it the default disposition a terminal has
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not list(out.glob("*.icm3d.json")):
            time.sleep(0.05)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, err


def test_ctrl_c_in_a_parallel_batch_finishes_the_files_in_progress_and_leaves_no_process(tmp_path, model):
    """Ctrl-C signals the whole process group: the file workers ignore it and finish the files
    they hold, the command exits 130 without warnings, no worker outlives it (an orphan would
    keep the pipes open), and running the command again does the rest."""
    import signal
    import subprocess

    args, out = parallel_batch(tmp_path, model, 8)
    returncode, err = stop_batch_after_a_file(args, out, signal.SIGINT)
    assert returncode == 130, err[-2000:]
    assert "Traceback" not in err and "leaked" not in err, err[-2000:]
    done = sorted(p.name for p in out.glob("*.icm3d.ply"))
    assert 1 <= len(done) < 8, done
    for name in done:
        assert read_scan(out / name).num_points == read_scan(tmp_path / "in" / name.replace(".icm3d", "")).num_points
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary files left
    stopped = json.loads((out / "summary.json").read_text())  # every file, those never reached "not run"
    assert stopped["num_files"] == 8 and stopped["num_ok"] + stopped["num_not_run"] == 8 and stopped["num_not_run"] >= 1
    assert all((out / Path(r["output"]).name).is_file() for r in stopped["files"] if r["status"] == "ok")
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["num_files"] == 8 and summary["num_skipped"] == len(done) and summary["num_ok"] == 8 - len(done)

def objects_found(gt_instance: np.ndarray, gt_semantic: np.ndarray, stuff: list[int], pred_instance: np.ndarray,
                  min_points: int) -> tuple[int, int]:
    """``(found, total)``: ground-truth objects of at least ``min_points`` points (stuff classes left
    out) that one predicted instance matches at IoU >= 0.5."""
    gt_inst = np.where(np.isin(gt_semantic, stuff), 0, gt_instance)
    found = total = 0
    for g in np.unique(gt_inst[gt_inst > 0]):
        mask = gt_inst == g
        if mask.sum() < min_points:
            continue
        total += 1
        ids, counts = np.unique(pred_instance[mask & (pred_instance > 0)], return_counts=True)
        if len(ids) and counts.max() / np.sum(mask | (pred_instance == ids[counts.argmax()])) >= 0.5:
            found += 1
    return found, total


@pytest.mark.slow
@pytest.mark.skipif(not TRAINED.is_dir(), reason=f"the trained model {TRAINED} is not there yet")
def test_the_trained_model_finds_the_objects_of_the_example_room(tmp_path):
    """The shipped model on the example room (seed 9001, never trained on) finds objects: at least
    35 % of the furniture instances at IoU >= 0.5 (the default model finds 6 of 14, the first one,
    indoor-synthetic-v1, 4; an untrained one none). Raise the bar as the shipped model improves."""
    from icm3d_cli.data.classes import INDOOR_STUFF

    room = REPO / "examples" / "room.ply"
    assert run("segment", room, "-o", tmp_path).exit_code == 0
    gt = read_scan(room)
    pred = read_scan(tmp_path / "room.icm3d.ply")
    names = [n.strip() for n in (REPO / "examples" / "classes.txt").read_text().splitlines() if n.strip()]
    stuff = [i for i, n in enumerate(names) if n in INDOOR_STUFF]
    found, total = objects_found(gt.instance, gt.semantic, stuff, pred.instance, 200)
    assert total > 0 and found / total >= 0.35, f"found {found} of {total} objects"
    summary = json.loads((tmp_path / "room.icm3d.json").read_text())
    for info in summary["instances"]:  # the summary names the class its points carry most
        counts = np.bincount(pred.semantic[pred.instance == info["id"]], minlength=len(summary["classes"]))
        assert info["class_id"] == int(counts.argmax()), info


@pytest.mark.slow
@pytest.mark.skipif(not TABLETOP.is_dir(), reason=f"the trained model {TABLETOP} is not there yet")
def test_the_tabletop_model_finds_the_objects_of_an_unseen_tabletop(tmp_path):
    """The shipped tabletop model on a synthetic tabletop of seed 9001 (never trained on): at least
    10 % of its objects of 100 points or more at IoU >= 0.5 (it finds 2 of 10, a weak model: its card; an
    untrained model none). Raise the bar as the shipped model improves."""
    from icm3d_cli.data.classes import TABLETOP_STUFF
    from icm3d_cli.data.synthetic import generate_scan

    scan = generate_scan("tabletop", 9001, 0)
    write_scan(tmp_path / "table.ply", scan)
    assert run("segment", tmp_path / "table.ply", "-m", "tabletop-synthetic", "-o", tmp_path / "out").exit_code == 0
    pred = read_scan(tmp_path / "out" / "table.icm3d.ply")
    stuff = [i for i, n in enumerate(scan.class_names) if n in TABLETOP_STUFF]
    found, total = objects_found(scan.instance, scan.semantic, stuff, pred.instance, 100)
    assert total > 0 and found / total >= 0.1, f"found {found} of {total} objects"


def test_the_real_entry_point_exits_with_the_right_code_after_torch_is_loaded(tmp_path, model):
    """``icm3d`` skips the interpreter teardown once torch is loaded (``cli.app._exit``): the
    outputs must be complete and the exit codes those of the command."""
    import subprocess
    import sys

    src = scan_file(tmp_path / "s.ply", seed=5)
    bad = tmp_path / "bad.ply"
    bad.write_text("not a ply")
    args = [sys.executable, "-m", "icm3d_cli", "--threads", "1", "segment", "-m", str(model)]
    done = subprocess.run([*args, str(src), "-o", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    doc = json.loads((tmp_path / "out" / "s.icm3d.json").read_text())
    assert doc["num_points"] == read_scan(src).num_points == read_scan(tmp_path / "out" / "s.icm3d.ply").num_points
    some = subprocess.run([*args, str(src), str(bad), "-o", str(tmp_path / "out2")], capture_output=True, text=True,
                          timeout=300)
    assert some.returncode == 1 and "bad.ply" in some.stderr
    assert json.loads((tmp_path / "out2" / "summary.json").read_text())["num_failed"] == 1


def test_up_turns_a_camera_frame_cloud_upright_and_outputs_keep_its_coordinates(tmp_path, model):
    """The same room stored in a depth camera's frame (x right, y down, z forward) with ``--up -y``
    gives the network what the z-up file gives it (coordinates on a 1/1024 m grid: every step
    exact), so the labels are the same; without it they are not. An organised cloud taken as
    z-up is hinted at."""
    from icm3d_cli.errors import UsageError
    from icm3d_cli.pipeline.segment import UP_ROTATIONS, up_rotation, upright

    named = {up: np.eye(3)[["xyz".index(up[-1])]][0] * (-1.0 if up.startswith("-") else 1.0) for up in UP_ROTATIONS}
    tilted = {"0,-0.8,-0.6": np.array([0, -0.8, -0.6]), "1,2,3": np.array([1.0, 2, 3]) / np.sqrt(14),
              "0,0,-2": np.array([0, 0, -1.0]), "0.3,0,-1": np.array([0.3, 0, -1]) / np.sqrt(1.09)}
    for up, axis in {**named, **tilted}.items():  # proper rotations taking the file's up to +z
        r = up_rotation(up)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0) and np.allclose(r @ axis, [0, 0, 1]), up
    assert np.array_equal(up_rotation("-y"), np.asarray(UP_ROTATIONS["-y"], dtype=np.float64))
    for bad in ("w", "0,0,0", "1,2", "a,b,c", "nan,0,1"):
        with pytest.raises(UsageError, match="--up must be"):
            up_rotation(bad)
    scan, _, _ = box_room(seed=3, room=(2.0, 1.5), boxes=3, density=1000.0, encode=False)
    scan.xyz = np.round(scan.xyz.astype(np.float64) * 1024) / 1024
    write_scan(tmp_path / "upright.ply", scan)
    camera = Scan(xyz=scan.xyz @ np.asarray(UP_ROTATIONS["-y"], dtype=np.float64), rgb=scan.rgb)
    assert np.array_equal(upright(camera.xyz, "-y"), scan.xyz)
    write_scan(tmp_path / "camera.ply", camera)
    for name, extra in (("upright", []), ("camera", ["--up", "-y"])):
        assert run("segment", tmp_path / f"{name}.ply", "-m", model, "-o", tmp_path / name, *extra).exit_code == 0
    plain = run("segment", tmp_path / "camera.ply", "-m", model, "-o", tmp_path / "plain")
    assert plain.exit_code == 0
    a, b, c = (read_scan(tmp_path / d / f"{f}.icm3d.ply") for d, f in (("upright", "upright"), ("camera", "camera"), ("plain", "camera")))
    assert len(np.unique(a.semantic)) > 1 and np.array_equal(a.semantic, b.semantic) and np.array_equal(a.instance, b.instance)
    assert not np.array_equal(a.semantic, c.semantic)
    assert np.array_equal(b.xyz, camera.xyz)  # the output keeps the file's own frame
    doc = json.loads((tmp_path / "camera" / "camera.icm3d.json").read_text())
    assert doc["settings"]["up"] == "-y"
    assert run("segment", tmp_path / "camera.ply", "--up", "w").exit_code == 2
    height = 10
    width = camera.num_points // height
    image = np.concatenate([camera.xyz, camera.rgb], axis=1)[: height * width].reshape(height, width, 6)
    np.save(tmp_path / "frame.npy", image)  # an organised (H, W, 6) depth-camera array
    hinted = run("segment", tmp_path / "frame.npy", "-m", model, "-o", tmp_path / "frame")
    assert hinted.exit_code == 0 and f"organised {width} x {height} cloud" in hinted.stderr and "--up -y" in hinted.stderr
    told = run("segment", tmp_path / "frame.npy", "-m", model, "-o", tmp_path / "frame2", "--up", "-y")
    assert told.exit_code == 0 and "organised" not in told.stderr


def test_a_folder_where_the_summary_goes_is_refused_before_any_work(tmp_path, model):
    for name in ("a", "b"):
        scan_file(tmp_path / "in" / f"{name}.ply", seed=ord(name))
    (tmp_path / "out" / "summary.json").mkdir(parents=True)
    result = run("segment", tmp_path / "in", "-m", model, "-o", tmp_path / "out")
    assert result.exit_code == 2 and "summary.json: is a folder" in result.stderr
    assert not list((tmp_path / "out").glob("*.icm3d.*"))  # nothing segmented first, then refused


def test_a_name_too_long_for_the_file_system_fails_that_file_on_every_run(tmp_path, model):
    scan_file(tmp_path / "in" / "short.ply", seed=1)
    scan_file(tmp_path / "in" / "short2.ply", seed=2)
    (tmp_path / "in" / "short2.ply").rename(tmp_path / "in" / ("a" * 248 + ".ply"))  # its X.icm3d.ply cannot exist
    for attempt in range(2):  # the rerun that resumes a batch, too: not an internal error
        result = run("segment", tmp_path / "in", "-m", model, "-o", tmp_path / "out")
        assert result.exit_code == 1 and "internal error" not in result.stderr, result.stderr
        assert "1 of 2 files failed" in result.stderr
    assert (tmp_path / "out" / "short.icm3d.ply").is_file()


def test_sigterm_stops_a_parallel_batch_at_once_and_leaves_no_process(tmp_path, model):
    """SIGTERM (a scheduler's time limit, ``kill``) to the whole group: no waiting for the files in
    progress (a SIGKILL follows), exit 143, the summary names what was not run, no output half-written
    (a file cut short may leave its hidden temporary)."""
    import signal

    args, out = parallel_batch(tmp_path, model, 4)
    returncode, err = stop_batch_after_a_file(args, out, signal.SIGTERM)
    assert returncode == 143, err[-2000:]
    assert "Traceback" not in err and "finishing" not in err and "terminated (SIGTERM)" in err, err[-2000:]
    stopped = json.loads((out / "summary.json").read_text())
    assert stopped["num_ok"] >= 1 and stopped["num_ok"] + stopped["num_not_run"] == 4
    for row in stopped["files"]:  # what is listed ok is whole; a file cut short left no output of its name
        name = Path(row["output"]).name
        assert (out / name).is_file() == (row["status"] == "ok"), row
        if row["status"] == "ok":
            assert read_scan(out / name).num_points > 0


def test_format_reruns_of_another_model_strides_and_hidden_folders(tmp_path):
    """--format reads a file without a suffix; a rerun with another model or settings says its
    outputs are the earlier run's (it skipped them silently); a stride too small for the scan is
    the option's fault (exit 2), one larger than the block is refused before any file; --recursive
    leaves hidden folders alone."""
    import shutil

    src = scan_file(tmp_path / "room.ply")
    shutil.copy(src, tmp_path / "noext")
    first = run("--threads", "1", "segment", tmp_path / "noext", "--format", "ply", "-o", tmp_path / "o",
                "--block-workers", "0")
    assert first.exit_code == 0, first.stderr
    again = run("segment", tmp_path / "noext", "--format", "ply", "-o", tmp_path / "o", "-m", "scannet-dev")
    assert again.exit_code == 0 and "its outputs were made with another model (indoor-synthetic)" in again.stderr
    same = run("segment", tmp_path / "noext", "--format", "ply", "-o", tmp_path / "o")
    assert same.exit_code == 0 and "made with" not in same.stderr and "skipped" in same.stderr
    tiny = run("segment", src, "--stride", "0.0005", "-o", tmp_path / "t")
    assert tiny.exit_code == 2 and "a stride of 0.0005 m (--stride" in tiny.stderr and "units" not in tiny.stderr
    wide = run("segment", src, "--stride", "2", "-o", tmp_path / "w")
    assert wide.exit_code == 2 and "larger than the block size" in wide.stderr and not (tmp_path / "w").exists()
    nested = tmp_path / "tree"
    (nested / ".hidden").mkdir(parents=True)
    shutil.copy(src, nested / ".hidden" / "h.ply")
    from icm3d_cli.pipeline.batch import expand_inputs

    assert expand_inputs([nested], recursive=True) == []


def test_the_api_takes_one_path_a_direction_as_numbers_and_names_misplaced_options(tmp_path):
    from icm3d_cli import api
    from icm3d_cli.errors import InputError, ModelError, UsageError
    from icm3d_cli.pipeline.segment import SegmentOptions
    from icm3d_cli.pipeline.segment_batch import BatchOptions

    src = scan_file(tmp_path / "room.ply")
    result = api.segment_files(str(src), batch=BatchOptions(out_dir=str(tmp_path / "o")))  # one path, strings
    assert [r.status for r in result.results] == ["ok"] and (tmp_path / "o" / "room.icm3d.ply").is_file()
    assert api.export_clouds(str(tmp_path / "o" / "room.icm3d.ply"), "npz", tmp_path / "e")[0].name == "room.npz"
    assert SegmentOptions.from_options(up=(0, -1, 0)).up == "0.0,-1.0,0.0"
    xyz = np.random.default_rng(0).random((500, 3))
    with pytest.raises(UsageError, match="precision is an option of api.load_model"):
        api.segment(xyz, precision="bf16")
    with pytest.raises(UsageError, match="workers must be an api.BlockWorkers"):
        api.segment(xyz, workers=2)
    with pytest.raises(UsageError, match="use auto, cpu, cuda or cuda:N"):
        api.load_model(device="gpu")
    with pytest.raises(ModelError, match="is a file: give the model folder"):
        api.load_model(str(Path(api.load_model().folder) / "config.json"))
    with pytest.raises(InputError, match="real numbers"):
        api.segment(xyz.astype(complex))
    with pytest.raises(InputError, match="rgb must hold numbers"):
        api.segment(xyz, np.full((500, 3), "a"))


def test_a_bad_stride_leaves_an_earlier_summary_and_models_and_directions_from_scripts(tmp_path, monkeypatch):
    from icm3d_cli import api
    from icm3d_cli.errors import UsageError
    from icm3d_cli.pipeline.models import resolve_model
    from icm3d_cli.pipeline.segment import SegmentOptions

    scans = tmp_path / "scans"
    scans.mkdir()
    scan_file(scans / "a.ply"), scan_file(scans / "b.ply", 1)
    assert run("--threads", "1", "segment", scans, "--block-workers", "0").exit_code == 0
    before = (scans / "summary.json").read_bytes()
    with pytest.raises(UsageError, match="larger than the block size"):
        api.segment_files(scans, options=SegmentOptions(block_size=1.0, stride=2.0))
    assert (scans / "summary.json").read_bytes() == before
    assert SegmentOptions(up=(0, -1, 0)).up == "0.0,-1.0,0.0"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "indoor-synthetic").write_text("a file named like the model")
    assert resolve_model("indoor-synthetic").is_dir()
