"""Training: a few steps on tiny synthetic data, resume equivalence, errors, Ctrl-C, DDP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.config import resolve_config
from icm3d_cli.pipeline.models import open_model
from icm3d_cli.pipeline.train import learning_rate, train

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "configs" / "tiny-test.toml"
runner = CliRunner()


def tiny(*sets: str):
    return resolve_config(TINY, list(sets))


def weights(run: Path) -> dict[str, torch.Tensor]:
    return load_file(str(run / "checkpoints" / "last" / "model.safetensors"))


def lines(run: Path, kind: str) -> list[dict]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in rows if r["kind"] == kind]


def test_few_steps_write_a_loadable_model_with_validation(tmp_path):
    run = tmp_path / "run"
    result = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run)])
    assert result.exit_code == 0, result.stderr
    assert {p.name for p in run.iterdir()} >= {"config.toml", "metrics.jsonl", "curves.png", "checkpoints"}
    model = open_model(run / "checkpoints" / "last")
    assert "chair" in model.class_names and model.config.points_per_block == 1024
    val = lines(run, "val")
    assert [v["step"] for v in val] == [3, 6]
    assert all(v["AP50"] is not None and 0.0 <= v["AP50"] <= 1.0 for v in val)
    assert [t["step"] for t in lines(run, "train")] == [2, 4, 6]
    meta = json.loads((run / "checkpoints" / "last" / "config.json").read_text())["metadata"]["training"]
    assert meta["step"] == 6 and meta["config"]["optim"]["steps"] == 6
    assert (run / "checkpoints" / "best" / "model.safetensors").is_file()


def test_resume_ends_where_an_uninterrupted_run_would(tmp_path):
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    cfg = tiny("validation.every=0", "optim.steps=5")
    train(cfg, whole, log=lambda _: None)
    train(tiny("validation.every=0", "optim.steps=2"), parts, log=lambda _: None)
    train(cfg, parts, resume=True, log=lambda _: None)
    a, b = weights(whole), weights(parts)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [r["step"] for r in lines(parts, "train")] == [r["step"] for r in lines(whole, "train")]


def test_a_run_with_a_mix_in_records_it_and_keeps_the_training_classes(tmp_path):
    run = tmp_path / "run"
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(run), "--mix", "synthetic:tabletop:1",
                                 "--set", "data.mix_share=0.5", "--set", "validation.every=0", "--steps", "2"])
    assert result.exit_code == 0, result.stderr
    assert "mixing in synthetic:tabletop:1: 1 scans, 50% of the blocks; its classes cylinder, bowl, bottle" in result.stderr
    meta = json.loads((run / "checkpoints" / "last" / "config.json").read_text())
    assert meta["metadata"]["training"]["mix"] == {"data": "synthetic:tabletop:1", "share": 0.5}
    assert meta["config"]["class_names"] == open_model(run / "checkpoints" / "last").class_names
    assert "chair" in meta["config"]["class_names"] and "bowl" not in meta["config"]["class_names"]
    bad = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / "bad"), "--mix", "forest:x"])
    assert bad.exit_code == 2 and "forest" in bad.stderr and not (tmp_path / "bad").exists()


def test_a_model_trained_with_normals_segments_a_scan(tmp_path, monkeypatch):
    """``blocks.use_normals``: training reads them, the model folder records them, and segment
    estimates them for a scan it has never seen (the inference path of the feature)."""
    import icm3d_cli.data.blocks as blocks_module
    from tests.cli.test_segment_cli import scan_file

    run = tmp_path / "run"
    result = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run), "--set", "blocks.use_normals=true",
                                 "--set", "validation.every=0", "--steps", "2"])
    assert result.exit_code == 0, result.stderr
    model = open_model(run / "checkpoints" / "last")
    assert model.config.feature_names[-3:] == ("nx", "ny", "nz") and model.blocks.use_normals
    src = scan_file(tmp_path / "room.ply", nan=True)
    estimated, estimate = [], blocks_module.estimate_normals

    def counting(xyz, finite):
        estimated.append(int(finite.sum()))
        return estimate(xyz, finite)

    monkeypatch.setattr(blocks_module, "estimate_normals", counting)
    seg = runner.invoke(app, ["--threads", "1", "segment", str(src), "-m", str(run / "checkpoints" / "last"),
                              "--block-workers", "0"])
    assert seg.exit_code == 0, seg.stderr
    assert len(estimated) == 1 and estimated[0] > 0  # once for the (thinned) scan, on its finite points
    from icm3d_cli.io import read_scan

    labelled = read_scan(tmp_path / "room.icm3d.ply")
    finite = read_scan(src).finite_mask()
    assert (labelled.semantic[finite] >= 0).all() and (labelled.semantic[~finite] == -1).all()  # 2 steps find no objects
    assert (tmp_path / "room.icm3d.json").is_file()


def test_resume_keeps_the_runs_own_config_and_refuses_another_network(tmp_path):
    """--resume with --set changes those keys of the run's config.toml (it fell back to the
    defaults: another network, another dataset); a -c is set aside (warned), and settings that
    give another network are a usage error that leaves the run's config.toml as it was."""
    run = tmp_path / "run"
    start = ["--quiet", "train", "-o", str(run), "--set", "validation.every=0"]
    assert runner.invoke(app, [*start, "-c", str(TINY), "--steps", "1", "--set", "optim.lr=0.0005"]).exit_code == 0
    resumed = runner.invoke(app, [*start, "--resume", "--steps", "2"])
    assert resumed.exit_code == 0, resumed.stderr
    cfg = resolve_config(run / "config.toml", [])
    assert cfg.optim.lr == 0.0005 and cfg.optim.steps == 2 and cfg.model.points_per_block == 1024
    other = runner.invoke(app, ["train", "-o", str(run), "--set", "validation.every=0", "--resume", "--steps", "3",
                                "-c", str(REPO / "configs" / "indoor-synthetic.toml")])  # the same command with -c
    assert other.exit_code == 0 and "-c" in other.stderr and "is not read" in other.stderr
    assert resolve_config(run / "config.toml", []).model.points_per_block == 1024
    before = (run / "config.toml").read_bytes()
    reshaped = runner.invoke(app, [*start, "--resume", "--steps", "4", "--set", "model.num_cubes=7"])
    assert reshaped.exit_code == 2 and "does not fit the settings given" in reshaped.stderr
    assert (run / "config.toml").read_bytes() == before


def test_existing_run_needs_resume(tmp_path):
    run = tmp_path / "run"
    train(tiny("validation.every=0", "optim.steps=1"), run, log=lambda _: None)
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(run), "--steps", "1"])
    assert result.exit_code == 2 and "--resume" in result.stderr


@pytest.mark.parametrize("setting,message", [
    ("optim.lrr=1", "optim.lrr: unknown key"),
    ("nosuch.key=1", "nosuch: unknown key"),
    ("optim.steps=ten", "optim.steps: expected an integer"),
    ("blocks.stride=3.0", "stride"),
    ("model.backbone=resnet", "backbone"),
    ("data.mix_share=1.5", "data.mix_share"),
    ("run.workers=-1", "run.workers: must be >= 0"),
    ("run.log_every=0", "run.log_every"),
])
def test_config_errors_name_the_key(tmp_path, setting, message):
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / "r"), "--set", setting])
    assert result.exit_code == 2 and message in result.stderr
    assert not (tmp_path / "r").exists()


def test_a_shipped_config_is_found_by_name_or_by_its_checkout_path_from_any_folder(tmp_path, monkeypatch):
    from icm3d_cli.config import config_path

    monkeypatch.chdir(tmp_path)
    for given in ("tiny-test", "tiny-test.toml", "configs/tiny-test.toml"):
        assert config_path(Path(given)) == TINY
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "tiny-test.toml").write_text("[optim]\nsteps = 7\n")  # a file of one's own wins
    assert config_path(Path("configs/tiny-test.toml")) == Path("configs/tiny-test.toml")
    assert resolve_config(Path("configs/tiny-test.toml"), []).optim.steps == 7
    result = runner.invoke(app, ["train", "-c", "no-such", "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and "no such config file no-such" in result.stderr and "tiny-test" in result.stderr
    for local in ("./tiny-test", "./tiny-test.toml", "../tiny-test.toml"):  # a path to here means that file only
        assert config_path(local) == Path(local)
    result = runner.invoke(app, ["train", "-c", "./tiny-test", "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and "no such config file ./tiny-test (written as a path" in result.stderr
    assert "-c tiny-test" in result.stderr
    (tmp_path / "tiny-test.toml").write_text("[optim]\nsteps = 5\n")
    assert config_path("./tiny-test.toml") == Path("tiny-test.toml") and config_path("tiny-test.toml") == Path("tiny-test.toml")


def test_a_run_folder_that_cannot_be_one_is_exit_2_before_any_work(tmp_path):
    (tmp_path / "afile").write_text("")
    for out in ("afile", "afile/run"):
        result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / out)])
        assert result.exit_code == 2 and "not a folder" in result.stderr and "internal" not in result.stderr


def test_bad_data_spec_exit_2(tmp_path):
    result = runner.invoke(app, ["train", "--data", "forest:x", "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and "forest" in result.stderr


def test_a_missing_init_model_is_named_with_the_option_that_takes_it(tmp_path):
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / "r"), "--init", "no-such-model"])
    assert result.exit_code == 4 and "'no-such-model' is missing" in result.stderr
    assert "pass --init MODEL_FOLDER" in result.stderr and "-m MODEL_FOLDER" not in result.stderr


def test_a_log_file_gets_plain_progress_lines(tmp_path):
    """Where stderr is no terminal (nohup, CI), progress is a plain line every run.log_every steps."""
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / "r"), "--steps", "3",
                                 "--set", "run.log_every=2", "--set", "validation.every=0"])
    assert result.exit_code == 0, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("step ")]
    assert [line.split()[1] for line in lines] == ["2/3", "3/3"]
    assert all(" total " in line and " eta " in line for line in lines) and "done: 3 steps in" in result.stderr


def test_learning_rate_steps_down():
    cfg = tiny("optim.lr=0.001", "optim.lr_decay=0.5", "optim.lr_decay_steps=10")
    assert [learning_rate(cfg, s) for s in (0, 9, 10, 25)] == [0.001, 0.001, 0.0005, 0.00025]


def test_a_start_that_fails_before_a_checkpoint_leaves_a_folder_a_new_start_can_use(tmp_path):
    run = tmp_path / "run"
    unlabelled = tmp_path / "unl"
    unlabelled.mkdir()
    for i in range(2):
        np.savez(unlabelled / f"s{i}.npz", xyz=np.random.default_rng(i).random((500, 3)).astype(np.float32))
    (unlabelled / "classes.txt").write_text("wall\nchair\n")
    failed = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run), "--data", f"folder:{unlabelled}",
                                 "--set", "data.val=\"\""])
    assert failed.exit_code == 3
    resumed = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run), "--resume"])
    assert resumed.exit_code == 2 and "holds no checkpoint" in resumed.stderr
    nowhere = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(tmp_path / "none"), "--resume"])
    assert nowhere.exit_code == 2 and not (tmp_path / "none").exists()
    fresh = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run), "--set", "validation.every=0"])
    assert fresh.exit_code == 0, fresh.stderr
    again = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run)])
    assert again.exit_code == 2 and "already holds a run" in again.stderr


@pytest.mark.parametrize("override", ["optim.steps=0", "optim.steps=-3", "optim.batch_size=0", "optim.lr=-1e-3"])
def test_steps_batch_and_rate_must_be_positive(override, tmp_path):
    result = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(tmp_path / "r"), "--set", override])
    assert result.exit_code == 2 and override.split("=")[0] in result.stderr
    assert not (tmp_path / "r").exists()


def test_ctrl_c_saves_last_and_exits_130(tmp_path, monkeypatch):
    import icm3d_cli.model.losses as losses

    real = losses.compute_losses
    calls = {"n": 0}

    def interrupting(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(losses, "compute_losses", interrupting)
    run = tmp_path / "run"
    result = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "-o", str(run), "--set", "validation.every=0"])
    assert result.exit_code == 130
    trainer = json.loads((run / "checkpoints" / "last" / "trainer.json").read_text())
    assert trainer["step"] == 2


def test_sigterm_saves_last_and_exits_143_with_no_traceback(tmp_path):
    """A cluster's time limit (or ``kill``) sends SIGTERM to every process of the job: the run
    saves ``last`` as on Ctrl-C, its loader workers ignore the signal (were they to die first,
    the loader would raise instead), and the exit code says SIGTERM."""
    import signal
    import time

    run = tmp_path / "run"
    args = [sys.executable, "-m", "icm3d_cli", "--threads", "1", "train", "-c", str(TINY), "-o", str(run),
            "--steps", "2000", "--set", "validation.every=0", "--set", "run.workers=1", "--set", "run.log_every=1"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        metrics = run / "metrics.jsonl"
        while time.monotonic() < deadline and not (metrics.exists() and metrics.read_text().count("\n") >= 2):
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGTERM)  # the whole group, workers included, as a scheduler does
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 143, err[-2000:]
    assert "Traceback" not in err and "terminated: saved" in err and "error: terminated (SIGTERM)" in err, err[-2000:]
    trainer = json.loads((run / "checkpoints" / "last" / "trainer.json").read_text())
    assert 2 <= trainer["step"] < 2000




def test_ctrl_c_while_waiting_for_a_batch_shuts_the_loader_workers_down_first(tmp_path, monkeypatch):
    """Ctrl-C mostly lands while the main process waits for the DataLoader worker; the
    interrupt's traceback then holds the loader's iterator. Its workers must be shut down (and
    their queues released) before the interrupt leaves ``train``: the CLI's exit skips
    finalisers, and the resource tracker would print a warning about leaked semaphores."""
    import multiprocessing

    from torch.utils.data import dataloader

    real = dataloader._MultiProcessingDataLoaderIter._next_data
    calls = {"n": 0}

    def interrupted_wait(self):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self)

    monkeypatch.setattr(dataloader._MultiProcessingDataLoaderIter, "_next_data", interrupted_wait)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt) as caught:
        train(tiny("validation.every=0", "run.workers=1"), run)
    assert caught.value is not None  # the traceback is still held here, as in the CLI
    assert multiprocessing.active_children() == []
    assert json.loads((run / "checkpoints" / "last" / "trainer.json").read_text())["step"] == 2

def test_ctrl_c_during_the_last_validation_saves_last_and_resume_finishes_the_run(tmp_path, monkeypatch):
    import icm3d_cli.pipeline.train as trainer

    real = trainer.validate
    calls = {"n": 0}

    def interrupted_validation(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:  # validation.every=3 of 6 steps: the second one is the run's last
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(trainer, "validate", interrupted_validation)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(tiny(), run, log=lambda _: None)
    assert json.loads((run / "checkpoints" / "last" / "trainer.json").read_text())["step"] == 6
    assert [v["step"] for v in lines(run, "val")] == [3]
    with open(run / "metrics.jsonl", "a") as log_file:  # and a line cut off as by a killed run
        log_file.write('{"kind": "train", "st')
    train(tiny(), run, resume=True, log=lambda _: None)  # only the last validation is left to do
    assert [v["step"] for v in lines(run, "val")] == [3, 6]
    said = []
    train(tiny(), run, resume=True, log=said.append)  # a finished run: nothing is repeated
    assert [v["step"] for v in lines(run, "val")] == [3, 6] and "already ended at step 6" in said[-1]


def _labelled_folder(folder: Path, *, semantic_top: int = 3, scale: float = 1.0) -> Path:
    from icm3d_cli.io import write_scan
    from icm3d_cli.scan import Scan

    folder.mkdir()
    (folder / "classes.txt").write_text("wall\nchair\ntable\n")
    rng = np.random.default_rng(0)
    n = 3000
    for name, top, factor in (("a", 3, 1.0), ("b", semantic_top, scale)):
        xyz = rng.uniform(0, 3, (n, 3)).astype(np.float32) * factor
        write_scan(folder / f"{name}.ply", Scan(xyz=xyz, instance=(np.arange(n) % 4).astype(np.int32),
                                                semantic=(np.arange(n) % top).astype(np.int32)))
    return folder


@pytest.mark.parametrize("workers", [0, 1])
@pytest.mark.parametrize("bad,message", [("labels", "b.ply: semantic label 3 is outside 0..2"),
                                         ("millimetres", "b.ply: the scan spans 2,99")])
def test_a_bad_training_scan_is_one_line_and_exit_3_with_or_without_workers(tmp_path, workers, bad, message):
    data = _labelled_folder(tmp_path / "d", semantic_top=5 if bad == "labels" else 3,
                            scale=1000.0 if bad == "millimetres" else 1.0)
    result = runner.invoke(app, ["--quiet", "train", "-c", str(TINY), "--data", f"folder:{data}", "--set", 'data.val=""',
                                 "--set", "data.val_fraction=0", "--workers", str(workers), "--steps", "6",
                                 "-o", str(tmp_path / "r")])
    assert result.exit_code == 3 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    if bad == "millimetres":
        assert "--scale 0.001" in result.stderr


def test_a_fine_tune_validates_its_starting_model_so_best_is_never_worse(tmp_path):
    first, second = tmp_path / "a", tmp_path / "b"
    train(tiny("validation.every=0", "optim.steps=1"), first, log=lambda _: None)
    train(tiny("optim.steps=3", f'run.init_from="{first / "checkpoints" / "last"}"'), second, log=lambda _: None)
    val = lines(second, "val")
    assert [v["step"] for v in val] == [0, 3]
    best = json.loads((second / "checkpoints" / "best" / "trainer.json").read_text())
    scores = {v["step"]: v["value"] for v in val}
    assert best["best_step"] == max(scores, key=lambda k: (scores[k], -k)) and best["best"] == max(scores.values())


@pytest.mark.slow
def test_two_rank_ddp_keeps_identical_weights(tmp_path):
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
         "-m", "icm3d_cli", "--quiet", "train", "-c", str(TINY), "-o", str(run),
         "--set", "validation.every=0", "--steps", "3"],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    ddp = lines(run, "ddp")
    assert ddp == [{"kind": "ddp", "step": 3, "ranks": 2, "weights_identical": True}]


@pytest.mark.parametrize("path", sorted((REPO / "configs").glob("*.toml")), ids=lambda p: p.name)
def test_every_ready_config_is_valid(path):
    """The configs in configs/ parse strictly (no stale key), and the network they describe runs
    on the blocks they describe (features as training makes them, normals included)."""
    from icm3d_cli.data.blocks import tile
    from icm3d_cli.model.network import build_network, infer
    from icm3d_cli.model.neighbours import compute_batch
    from tests.conftest import make_scan

    config = resolve_config(path, [])
    assert config.optim.steps > 0
    model = config.with_data_classes(("wall", "floor", "chair")).model
    assert model.in_channels == config.blocks.num_features
    scan = make_scan(n=3000)
    scan.xyz = (scan.xyz / np.array([8.0, 6.0, 3.0]) * [1.2, 1.2, 2.0]).astype(np.float32)  # about one block
    _, xyz, features = next(tile(scan, config.blocks, seed=0).batches(1))
    network = build_network(model).eval()
    pred = infer(network, torch.from_numpy(features), compute_batch(list(xyz), model))
    assert features.shape[-1] == model.in_channels and pred.sem_prob.shape[-1] == 3
    assert torch.isfinite(pred.sem_prob).all()


def test_frozen_batchnorm_keeps_its_statistics_while_the_rest_learns(tmp_path):
    """``optim.freeze_batchnorm``: a fine-tune leaves every BatchNorm running statistic of its
    start as it was (and counts no batches), while the weights move; without it they move too."""
    start, frozen, plain = tmp_path / "start", tmp_path / "frozen", tmp_path / "plain"
    train(tiny("validation.every=0", "optim.steps=2"), start, log=lambda _: None)
    init = f"run.init_from={start / 'checkpoints' / 'last'}"
    train(tiny("validation.every=0", "optim.steps=3", init, "optim.freeze_batchnorm=true"), frozen, log=lambda _: None)
    train(tiny("validation.every=0", "optim.steps=3", init), plain, log=lambda _: None)
    a, f, p = weights(start), weights(frozen), weights(plain)
    stats = [k for k in a if k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    learnt = [k for k in a if k not in stats]
    assert stats and learnt
    assert all(torch.equal(a[k], f[k]) for k in stats)
    means = [k for k in stats if k.endswith("running_mean")]  # num_batches_tracked always moves
    assert means and any(not torch.equal(a[k], p[k]) for k in means)
    assert not all(torch.equal(a[k], f[k]) for k in learnt)


def test_train_only_moves_the_named_layers_and_nothing_else(tmp_path):
    """``optim.train_only``: a fine-tune of the semantic head alone changes its weights (and its
    BatchNorm statistics) and leaves every other tensor of its start exactly as it was."""
    start, head = tmp_path / "start", tmp_path / "head"
    train(tiny("validation.every=0", "optim.steps=2"), start, log=lambda _: None)
    init = f"run.init_from={start / 'checkpoints' / 'last'}"
    train(tiny("validation.every=0", "optim.steps=3", init, 'optim.train_only=["semantic."]'), head, log=lambda _: None)
    a, b = weights(start), weights(head)
    moved = {k for k in a if not torch.equal(a[k], b[k])}
    assert moved and all(k.startswith("semantic.") for k in moved)
    assert {k for k in moved if k.endswith("running_mean")}  # its own statistics still update
    bad = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(tmp_path / "bad"), "--set", 'optim.train_only=["semantc."]'])
    assert bad.exit_code == 2 and "semantc." in bad.stderr and "semantic." in bad.stderr
    assert not (tmp_path / "bad").exists()


def test_a_bad_scan_met_late_saves_last_before_the_error(tmp_path, monkeypatch):
    """A file that fails when a block is first drawn from it, steps into a run: `last` holds the
    steps before it (they were lost), the error is the file's, and --resume goes on."""
    from icm3d_cli.errors import InputError
    from icm3d_cli.pipeline import train_data

    original = train_data.BlockDataset.__getitem__

    def failing(self, i):
        return train_data.ScanFailure(InputError("malformed PLY (early end-of-file)", tmp_path / "broken.ply")) if i >= 4 \
            else original(self, i)

    monkeypatch.setattr(train_data.BlockDataset, "__getitem__", failing)
    run = tmp_path / "run"
    result = runner.invoke(app, ["train", "-c", str(TINY), "-o", str(run), "--set", "validation.every=0"])
    assert result.exit_code == 3 and "broken.ply: malformed PLY" in result.stderr
    assert "saved" in result.stderr and json.loads((run / "checkpoints" / "last" / "trainer.json").read_text())["step"] == 2
    monkeypatch.setattr(train_data.BlockDataset, "__getitem__", original)
    resumed = runner.invoke(app, ["--quiet", "train", "-o", str(run), "--resume"])
    assert resumed.exit_code == 0, resumed.stderr
