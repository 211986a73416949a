"""Fine-tuning start: tensors copied by name and shape, the semantic classifier row by class name."""

from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

from icm3d_cli.cli.app import app
from icm3d_cli.pipeline.init_weights import copy_matching

runner = CliRunner()


def state(classes: int, width: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "backbone.w": torch.randn(8, 3, generator=g),
        "category.w": torch.randn(width, 8, generator=g),
        "semantic.layers.0.linear.weight": torch.randn(5, 8, generator=g),
        "semantic.layers.1.linear.weight": torch.randn(classes, 5, generator=g),
        "semantic.layers.1.linear.bias": torch.randn(classes, generator=g),
    }


def test_same_shapes_copied_classifier_rows_by_name_rest_fresh():
    source, target = state(3, width=4, seed=1), state(4, width=6, seed=2)
    out, report = copy_matching(target, source, ["chair", "wall", "otherfurniture", "table"], ["table", "box", "chair"])
    assert torch.equal(out["backbone.w"], source["backbone.w"])
    assert torch.equal(out["category.w"], target["category.w"])  # another width: fresh
    w, b = out["semantic.layers.1.linear.weight"], out["semantic.layers.1.linear.bias"]
    assert torch.equal(w[0], source["semantic.layers.1.linear.weight"][2])  # chair
    assert torch.equal(w[3], source["semantic.layers.1.linear.weight"][0])  # table
    assert torch.equal(w[1], target["semantic.layers.1.linear.weight"][1])  # wall: not in the source
    assert torch.equal(b[2], target["semantic.layers.1.linear.bias"][2])
    assert report.classes_matched == ("chair", "table")
    assert report.fresh == ("category.w",) and report.copied == 4
    assert torch.equal(target["semantic.layers.1.linear.weight"], state(4, width=6, seed=2)["semantic.layers.1.linear.weight"])  # input untouched


def test_train_init_from_copies_weights_and_bad_folder_exit_4(tmp_path):
    from safetensors.torch import load_file

    tiny = ["-c", "configs/tiny-test.toml", "--set", "validation.every=0", "--set", "optim.lr=0"]
    first, second = tmp_path / "a", tmp_path / "b"
    assert runner.invoke(app, ["--quiet", "train", *tiny, "-o", str(first), "--steps", "1"]).exit_code == 0
    result = runner.invoke(app, ["--quiet", "train", *tiny, "-o", str(second), "--steps", "1", "--seed", "5",
                                 "--init", str(first / "checkpoints" / "last")])
    assert result.exit_code == 0, result.stderr
    a = load_file(str(first / "checkpoints" / "last" / "model.safetensors"))
    b = load_file(str(second / "checkpoints" / "last" / "model.safetensors"))
    params = [k for k in a if k.endswith("weight") and "bn" not in k]
    assert params and all(torch.equal(a[k], b[k]) for k in params)  # lr 0: the copied weights survive
    bad = runner.invoke(app, ["--quiet", "train", *tiny, "-o", str(tmp_path / "c"), "--steps", "1",
                              "--init", str(tmp_path / "nothing")])
    assert bad.exit_code == 4 and "nothing" in bad.stderr
