"""`icm3d evaluate` end to end: pairing, class lists, tables and JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.io import write_scan
from icm3d_cli.pipeline.evaluate import pair_files, scan_key
from icm3d_cli.scan import Scan, Segmentation

runner = CliRunner()


def make_pair(root, name, n=2000, drop=0, seed=0):
    """GT: 5 slabs along x, classes 0..2; prediction: the same with `drop` points unassigned."""
    rng = np.random.default_rng(seed)
    xyz = rng.random((n, 3)).astype(np.float32)
    inst = (xyz[:, 0] * 5).astype(np.int32) + 1
    sem = (inst % 3).astype(np.int32)
    write_scan(root / "gt" / f"{name}.ply", Scan(xyz=xyz, instance=inst, semantic=sem))
    pred = inst.copy()
    pred[:drop] = 0
    write_scan(root / "pred" / f"{name}.icm3d.ply", Scan(xyz=xyz),
               Segmentation(pred, sem, np.where(pred > 0, 0.9, 0.0).astype(np.float32)))
    return inst


@pytest.fixture
def dataset(tmp_path):
    for k in range(2):
        make_pair(tmp_path, f"scene{k}", seed=k)
    (tmp_path / "classes.txt").write_text("chair\ntable\nsofa\n")
    return tmp_path


def test_scan_key():
    from pathlib import Path

    assert scan_key(Path("a/room.icm3d.ply")) == "room"
    assert scan_key(Path("b/room.ply")) == "room"
    assert scan_key(Path("b/room.v2.npz")) == "room.v2"
    assert scan_key(Path("c/room.colored.ply"), prediction=True) == "room"  # export --to colored-ply
    assert scan_key(Path("c/room.colored.ply")) == "room.colored"  # ground truth of that name
    assert scan_key(Path("c/room.colored.icm3d.ply"), prediction=True) == "room.colored"


def test_perfect_prediction_scores_one(dataset):
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "classes.txt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["num_scans"] == 2 and metrics["classes"] == ["chair", "table", "sofa"]
    assert metrics["scannet"]["mAP"] == 1.0 and metrics["class_agnostic"]["AP50"] == 1.0
    assert metrics["s3dis"]["mCov"] == 1.0 and metrics["semantic"]["mIoU"] == 1.0


def test_tables_and_json_file(dataset):
    out = dataset / "metrics.json"
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "classes.txt"), "--json", str(out)])
    assert result.exit_code == 0, result.stderr
    assert "ScanNet AP" in result.stdout and "chair" in result.stdout
    assert json.loads(out.read_text())["scannet"]["AP50"] == 1.0
    again = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                "--classes", str(dataset / "classes.txt"), "--json", str(out)])
    assert again.exit_code == 2 and "--overwrite" in again.stderr


def test_unpaired_files_listed_exit_3(dataset):
    make_pair(dataset, "lonely")
    (dataset / "pred" / "lonely.icm3d.ply").unlink()
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "classes.txt")])
    assert result.exit_code == 3
    assert "ground truth without predictions" in result.stderr and "lonely.ply" in result.stderr


def test_class_list_from_summaries_must_agree(dataset):
    for k, classes in enumerate([["chair", "table", "sofa"], ["chair", "table", "sofa"]]):
        (dataset / "pred" / f"scene{k}.icm3d.json").write_text(json.dumps({"classes": classes}))
    ok = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--json", "-"])
    assert ok.exit_code == 0, ok.stderr
    (dataset / "pred" / "scene1.icm3d.json").write_text(json.dumps({"classes": ["a", "b", "c"]}))
    bad = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt")])
    assert bad.exit_code == 3 and "differs" in bad.stderr


def test_no_class_list_is_usage_error(dataset):
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt")])
    assert result.exit_code == 2 and "--classes" in result.stderr


def test_point_count_mismatch_exit_3(dataset):
    write_scan(dataset / "gt" / "scene0.ply", Scan(xyz=np.zeros((10, 3), np.float32),
               instance=np.ones(10, np.int32), semantic=np.zeros(10, np.int32)), overwrite=True)
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "classes.txt")])
    assert result.exit_code == 3 and "points in the prediction" in result.stderr


def test_exclude_classes_unknown_name(dataset):
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "classes.txt"), "--exclude-classes", "wall"])
    assert result.exit_code == 2 and "wall" in result.stderr


def test_partial_prediction_lowers_coverage(tmp_path):
    inst = make_pair(tmp_path, "s", n=3000, drop=1500)
    (tmp_path / "classes.txt").write_text("a\nb\nc\n")
    result = runner.invoke(app, ["evaluate", str(tmp_path / "pred"), "--gt", str(tmp_path / "gt"),
                                 "--classes", str(tmp_path / "classes.txt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    # each prediction is its GT instance less the dropped points: IoU = the share kept; Cov is the
    # mean of those per class, mCov the mean over the three classes
    kept = np.arange(len(inst)) >= 1500
    share = {k: kept[inst == k].mean() for k in range(1, 6)}
    per_class = [np.mean([share[k] for k in share if k % 3 == c]) for c in range(3)]
    assert metrics["s3dis"]["mCov"] == pytest.approx(np.mean(per_class), abs=1e-9)


def test_pair_files_duplicate_key(tmp_path):
    make_pair(tmp_path, "s")
    write_scan(tmp_path / "gt" / "s.npz", Scan(xyz=np.zeros((3, 3), np.float32)))
    from icm3d_cli.errors import InputError

    with pytest.raises(InputError, match="two ground-truth files"):
        pair_files([tmp_path / "pred"], [tmp_path / "gt"])


def test_drop_colour_reaches_the_model_evaluation_and_needs_it(dataset, monkeypatch):
    import icm3d_cli.pipeline.models as models_module
    import icm3d_cli.pipeline.segment as segment_module
    from tests.pipeline.test_evaluate_model import no_instances, synthetic_model_stand_in

    colours: list = []
    monkeypatch.setattr(models_module, "open_model", lambda name, device="cpu", **_: synthetic_model_stand_in(name))
    monkeypatch.setattr(segment_module, "segment_scan", no_instances(colours))
    result = runner.invoke(app, ["evaluate", "--model", "m", "--data", "synthetic:indoor:1", "--block-workers", "0",
                                 "--drop-colour", "--json", "-"])
    assert result.exit_code == 0, result.stderr
    assert colours == [None] and json.loads(result.stdout)["data"]["colours_dropped"] is True
    alone = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--drop-colour"])
    assert alone.exit_code == 2 and "--drop-colour goes with --model" in alone.stderr


def test_rooms_keep_only_those_scans_of_the_data_and_need_it(dataset, monkeypatch):
    import icm3d_cli.pipeline.models as models_module
    import icm3d_cli.pipeline.segment as segment_module
    from tests.pipeline.test_evaluate_model import no_instances, synthetic_model_stand_in

    monkeypatch.setattr(models_module, "open_model", lambda name, device="cpu", **_: synthetic_model_stand_in(name))
    monkeypatch.setattr(segment_module, "segment_scan", no_instances([]))
    result = runner.invoke(app, ["evaluate", "--model", "m", "--data", "synthetic:indoor:3", "--block-workers", "0",
                                 "--rooms", "synthetic-indoor-9000-00002, synthetic-indoor-9000-00000", "--json", "-"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["data"]["scans"] == ["synthetic-indoor-9000-00000", "synthetic-indoor-9000-00002"]
    none = runner.invoke(app, ["evaluate", "--model", "m", "--data", "synthetic:indoor:3", "--block-workers", "0",
                               "--rooms", "nosuch"])
    assert none.exit_code == 2 and "--rooms nosuch: no room of synthetic:indoor:3" in none.stderr
    typo = runner.invoke(app, ["evaluate", "--model", "m", "--data", "synthetic:indoor:3", "--block-workers", "0",
                               "--rooms", "synthetic-indoor-9000-00000,synthetic-indoor-9999"])
    assert typo.exit_code == 2 and "--rooms synthetic-indoor-9999: no room" in typo.stderr  # not silently left out
    alone = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--rooms", "a"])
    assert alone.exit_code == 2 and "--rooms goes with --model" in alone.stderr


def test_a_missing_model_is_named_with_the_option_that_takes_it():
    result = runner.invoke(app, ["evaluate", "--model", "no-such-model", "--data", "synthetic:indoor:1"])
    assert result.exit_code == 4 and "pass --model MODEL_FOLDER" in result.stderr


def test_model_and_data_go_together(dataset):
    result = runner.invoke(app, ["evaluate", "--model", "indoor-synthetic"])
    assert result.exit_code == 2 and "--model and --data" in result.stderr
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--model", "x", "--data", "synthetic:indoor:1"])
    assert result.exit_code == 2
    result = runner.invoke(app, ["evaluate", "--model", "x", "--data", "synthetic:indoor:1", "--block-workers", "-1"])
    assert result.exit_code == 2 and "--block-workers" in result.stderr


@pytest.mark.slow
def test_evaluate_model_on_a_synthetic_room():
    from pathlib import Path

    model = Path(__file__).resolve().parents[2] / "models" / "indoor-synthetic"
    if not model.is_dir():
        pytest.skip(f"the shipped model {model} is not there")
    result = runner.invoke(app, ["--threads", "1", "evaluate", "--model", str(model), "--data", "synthetic:indoor:1", "--json", "-"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["data"]["scans"] == ["synthetic-indoor-9000-00000"]
    assert metrics["data"]["excluded"] == ["wall", "floor", "ceiling"]
    assert metrics["class_agnostic"]["AP50"] > 0.1  # the shipped model finds objects (0.28 measured)


def test_class_list_in_the_ground_truth_folder_is_not_a_scan(dataset):
    (dataset / "gt" / "classes.txt").write_text("chair\ntable\nsofa\n")
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"),
                                 "--classes", str(dataset / "gt" / "classes.txt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["num_scans"] == 2


def test_a_ground_truth_class_list_of_its_own_is_matched_by_name(dataset):
    """The ground truth's classes.txt lists the classes in another order, and one more: its
    class ids are moved onto the predictions' classes by name (they were scored under the
    predictions' names for the same ids), the extra class is added and warned of."""
    from icm3d_cli.io import read_scan

    own = ["sofa", "chair", "table", "lamp"]
    for k in range(2):
        path = dataset / "gt" / f"scene{k}.ply"
        gt = read_scan(path)
        gt.semantic = np.array([own.index(n) for n in ("chair", "table", "sofa")], np.int32)[gt.semantic]
        write_scan(path, gt, overwrite=True)
        (dataset / "pred" / f"scene{k}.icm3d.json").write_text(json.dumps({"classes": ["chair", "table", "sofa"]}))
    (dataset / "gt" / "classes.txt").write_text("\n".join(own) + "\n")
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["classes"] == ["chair", "table", "sofa", "lamp"]
    assert metrics["scannet"]["mAP"] == 1.0 and metrics["semantic"]["per_class"]["chair"]["IoU"] == 1.0
    assert "differs from the predictions': classes matched by name; lamp none of the predictions' classes" in result.stderr
    for k in range(2):  # predictions without summaries: the ground truth's list is the class list
        (dataset / "pred" / f"scene{k}.icm3d.json").unlink()
    (dataset / "gt" / "classes.txt").write_text("chair\ntable\nsofa\n")
    for k in range(2):
        (dataset / "gt" / f"scene{k}.ply").unlink(), (dataset / "pred" / f"scene{k}.icm3d.ply").unlink()
        make_pair(dataset, f"scene{k}", seed=k)
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.stdout)["classes"] == ["chair", "table", "sofa"]


def test_ground_truth_class_lists_read_as_training_reads_them_and_an_npz_of_more_classes(dataset):
    """An inline comment in the ground truth's classes.txt is no part of the name (as for
    training folders); a ground-truth NPZ whose class_names hold a class more is matched by name,
    as a classes.txt is; ids beyond the ground truth's list are an input error."""
    from icm3d_cli.io import read_scan

    for k in range(2):
        (dataset / "pred" / f"scene{k}.icm3d.json").write_text(json.dumps({"classes": ["chair", "table", "sofa"]}))
    (dataset / "gt" / "classes.txt").write_text("chair  # seats\ntable\nsofa\n")
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--json", "-"])
    assert result.exit_code == 0 and json.loads(result.stdout)["scannet"]["mAP"] == 1.0 and "differs" not in result.stderr
    (dataset / "gt" / "classes.txt").unlink()
    for k in range(2):
        gt = read_scan(dataset / "gt" / f"scene{k}.ply")
        (dataset / "gt" / f"scene{k}.ply").unlink()
        np.savez(dataset / "gt" / f"scene{k}.npz", xyz=gt.xyz, instance=gt.instance, semantic=gt.semantic + 1,
                 class_names=np.array(["lamp", "chair", "table", "sofa"]))
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt"), "--json", "-"])
    assert result.exit_code == 0, result.stderr
    metrics = json.loads(result.stdout)
    assert metrics["classes"] == ["chair", "table", "sofa", "lamp"] and metrics["scannet"]["mAP"] == 1.0
    np.savez(dataset / "gt" / "scene0.npz", xyz=gt.xyz, instance=gt.instance, semantic=gt.semantic + 3,
             class_names=np.array(["lamp", "chair", "table", "sofa"]))
    result = runner.invoke(app, ["evaluate", str(dataset / "pred"), "--gt", str(dataset / "gt")])
    assert result.exit_code == 3 and "beyond its class list's 4 classes" in result.stderr
