"""Fine-tuning start (tensors copied by name and shape, classifier rows by class name), and the
embed baseline through the training and segment pipelines."""

from __future__ import annotations

import numpy as np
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
    _, other_width = copy_matching(state(4, seed=2), {**source, "semantic.layers.1.linear.weight": torch.ones(3, 7)},
                                   ["chair"], ["table", "box", "chair"])
    assert other_width.classes_matched == () and "semantic.layers.1.linear.bias" in other_width.fresh
    assert torch.equal(target["semantic.layers.1.linear.weight"], state(4, width=6, seed=2)["semantic.layers.1.linear.weight"])  # input untouched
    kept, report = copy_matching(target, source, ["chair"], ["chair"], fresh_prefixes=("backbone.",))
    assert torch.equal(kept["backbone.w"], target["backbone.w"]) and "backbone.w" in report.fresh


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
    assert not (tmp_path / "c").exists()  # nothing written: the same command can simply be rerun
    typo = runner.invoke(app, ["--quiet", "train", *tiny, "-o", str(tmp_path / "d"), "--steps", "1",
                               "--init", str(first / "checkpoints" / "last"), "--set", 'run.init_fresh=["categroy."]'])
    assert typo.exit_code == 2 and "categroy." in typo.stderr


def test_embed_baseline_trains_validates_and_segments(tmp_path):
    import json
    from pathlib import Path

    from icm3d_cli.config import resolve_config
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.segment import segment_scan
    from icm3d_cli.pipeline.train import train

    cfg = resolve_config(Path("configs/tiny-test.toml"), ['model.paradigm="embed"', "optim.steps=3"])
    train(cfg, tmp_path / "run", log=lambda _: None)
    model = open_model(tmp_path / "run" / "checkpoints" / "last")
    assert model.config.paradigm == "embed" and model.network.score is None
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if r["kind"] == "val"] == [3]
    scan = generate_scan("indoor", seed=5, num_points=20000)
    seg, _ = segment_scan(scan, model)
    assert len(seg.instance) == 20000 and seg.instance.max() >= 1


def _outputs_match(a, b) -> None:
    for name in ("sem_logits", "score_logits", "proj_logits", "flat_logits"):
        if getattr(a, name) is not None:
            torch.testing.assert_close(getattr(b, name), getattr(a, name))


@pytest.mark.parametrize("backbone", ["pointnet2", "pointnet"])
def test_appended_input_features_start_out_ignored(backbone):
    """A network with three more input features, started from one without them, computes exactly
    what its source computes (the new input columns start at zero), whatever the new features hold."""
    from icm3d_cli.data.blocks import BlockConfig
    from icm3d_cli.model.network import build_network
    from icm3d_cli.model.neighbours import compute_neighbourhoods
    from icm3d_cli.pipeline.init_weights import FeatureChange
    from tests.model.conftest import make_block, small_pointnet, small_pointnet2

    make = small_pointnet2 if backbone == "pointnet2" else small_pointnet
    old_names, new_names = BlockConfig().feature_names, BlockConfig(use_grid_xyz=True).feature_names
    old_cfg = make(points=512, num_cubes=8)
    new_cfg = old_cfg.replace(in_channels=12, feature_names=new_names)
    torch.manual_seed(0)
    source, target = build_network(old_cfg).eval(), build_network(new_cfg).eval()
    state, report = copy_matching(target.state_dict(), source.state_dict(), list(old_cfg.class_names),
                                  list(old_cfg.class_names), features=FeatureChange(new_names, old_names))
    assert not report.fresh
    target.load_state_dict(state)
    xyz, feats, _, _ = make_block(n=512, seed=1)
    nb = compute_neighbourhoods(xyz, old_cfg)
    extra = torch.randn(1, 512, 3)
    with torch.no_grad():
        _outputs_match(source(torch.from_numpy(feats)[None], nb),
                       target(torch.cat([torch.from_numpy(feats)[None], extra], dim=2), nb))
    _, plain = copy_matching(target.state_dict(), source.state_dict(), list(old_cfg.class_names), list(old_cfg.class_names))
    assert plain.fresh  # without the feature lists the grown layers start fresh


@pytest.mark.parametrize("backbone", ["pointnet2", "pointnet"])
def test_dropped_colours_start_out_as_the_source_on_a_scan_without_colours(backbone):
    """A no-colour network started from a colour one computes what its source computes when the
    colours are absent (r = g = b = NO_COLOUR); a colour network started from a no-colour one
    computes what its source does whatever the colours; columns move by name, not position."""
    from icm3d_cli.data.blocks import NO_COLOUR, BlockConfig
    from icm3d_cli.model.network import build_network
    from icm3d_cli.model.neighbours import compute_neighbourhoods
    from icm3d_cli.pipeline.init_weights import FeatureChange
    from tests.model.conftest import make_block, small_pointnet, small_pointnet2

    make = small_pointnet2 if backbone == "pointnet2" else small_pointnet
    colour_names = BlockConfig(use_grid_xyz=True).feature_names  # x y z r g b ..._norm ..._grid
    plain_names = BlockConfig(use_rgb=False, use_grid_xyz=True).feature_names
    colour_cfg = make(points=512, num_cubes=8).replace(in_channels=12, feature_names=colour_names)
    plain_cfg = colour_cfg.replace(in_channels=9, feature_names=plain_names)
    torch.manual_seed(0)
    colour, plain = build_network(colour_cfg).eval(), build_network(plain_cfg).eval()
    classes = list(colour_cfg.class_names)
    xyz, feats, _, _ = make_block(n=512, seed=1)
    nb = compute_neighbourhoods(xyz, colour_cfg)
    rest = torch.cat([torch.from_numpy(feats)[None, :, :3], torch.randn(1, 512, 6)], dim=2)  # the 9 non-colour features
    grey = torch.cat([rest[:, :, :3], torch.full((1, 512, 3), NO_COLOUR), rest[:, :, 3:]], dim=2)
    state, report = copy_matching(plain.state_dict(), colour.state_dict(), classes, classes,
                                  features=FeatureChange(plain_names, colour_names))
    assert not report.fresh
    dropped = build_network(plain_cfg).eval()
    dropped.load_state_dict(state)
    with torch.no_grad():
        _outputs_match(colour(grey, nb), dropped(rest, nb))
    state, report = copy_matching(colour.state_dict(), plain.state_dict(), classes, classes,
                                  features=FeatureChange(colour_names, plain_names))
    assert not report.fresh
    added = build_network(colour_cfg).eval()
    added.load_state_dict(state)
    painted = torch.cat([rest[:, :, :3], torch.rand(1, 512, 3), rest[:, :, 3:]], dim=2)
    with torch.no_grad():
        _outputs_match(plain(rest, nb), added(painted, nb))


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """A one-step run of the tiny config: the BatchNorm, nine-feature model to fine-tune from."""
    from pathlib import Path

    from icm3d_cli.config import resolve_config
    from icm3d_cli.pipeline.train import train

    out = tmp_path_factory.mktemp("plain")
    train(resolve_config(Path("configs/tiny-test.toml"), ["optim.steps=1", "validation.every=0"]), out, log=lambda _: None)
    return out / "checkpoints" / "last"


def fine_tune(plain_run, out, *overrides: str):
    """Two steps of the tiny config from ``plain_run`` with ``overrides``: the opened model and the log."""
    from pathlib import Path

    from icm3d_cli.config import resolve_config
    from icm3d_cli.pipeline.models import open_model
    from icm3d_cli.pipeline.train import train

    logs: list[str] = []
    config = resolve_config(Path("configs/tiny-test.toml"), [
        "optim.steps=2", "validation.every=0", *overrides, f'run.init_from="{plain_run}"'])
    train(config, out, log=logs.append)
    return open_model(out / "checkpoints" / "last"), logs


def test_grid_feature_model_fine_tuned_from_a_plain_one_trains_and_segments(plain_run, tmp_path):
    """``blocks.use_grid_xyz`` through training (started from a nine-feature run) and segment."""
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.segment import segment_scan

    model, logs = fine_tune(plain_run, tmp_path / "grid", "blocks.use_grid_xyz=true")
    assert any("fresh" not in line and "tensors copied" in line for line in logs), logs
    assert model.config.feature_names[-3:] == ("x_grid", "y_grid", "z_grid") and model.blocks.use_grid_xyz
    seg, _ = segment_scan(generate_scan("indoor", seed=5, num_points=20000), model)
    assert len(seg.instance) == 20000


def test_no_colour_model_fine_tuned_from_a_colour_one_trains_and_ignores_colours(plain_run, tmp_path):
    """``blocks.use_rgb = false`` through training (started from a colour run, every tensor
    copied) and segment: the same labels for a scan with and without its colours."""
    from dataclasses import replace

    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.pipeline.segment import segment_scan

    model, logs = fine_tune(plain_run, tmp_path / "grey", "blocks.use_rgb=false")
    assert any("fresh" not in line and "tensors copied" in line for line in logs), logs
    assert "r" not in model.config.feature_names and not model.blocks.use_rgb
    scan = generate_scan("indoor", seed=5, num_points=20000)
    seg, _ = segment_scan(scan, model)
    grey, _ = segment_scan(replace(scan, rgb=None), model)
    np.testing.assert_array_equal(seg.instance, grey.instance)
    np.testing.assert_array_equal(seg.semantic, grey.semantic)


def test_block_norm_model_fine_tuned_from_a_batch_norm_one_trains_and_segments(plain_run, tmp_path):
    """``model.norm = "block"`` through training (its affine weights copied from a BatchNorm run,
    the running statistics left behind), the model folder, and segment, which must agree with
    its padded-rows reference (block statistics weigh every padded row)."""
    from icm3d_cli.data.synthetic import generate_scan
    from icm3d_cli.model.layers import BlockNorm
    from icm3d_cli.pipeline.segment import SegmentOptions, segment_scan

    model, logs = fine_tune(plain_run, tmp_path / "block", 'model.norm="block"')
    assert any("tensors copied" in line for line in logs), logs
    assert model.config.norm == "block" and any(isinstance(m, BlockNorm) for m in model.network.modules())
    scan = generate_scan("indoor", seed=5, num_points=20000)
    seg, _ = segment_scan(scan, model)
    padded, _ = segment_scan(scan, model, SegmentOptions(pad_blocks=True))
    assert len(seg.instance) == 20000
    np.testing.assert_array_equal(seg.instance, padded.instance)


def test_the_fine_tune_config_is_the_default_model_and_copies_all_of_it():
    """``configs/finetune-indoor-synthetic.toml`` (docs/custom-data.md) builds the shipped default
    model's network and decoding exactly, so ``--init`` copies every tensor of it: a fine-tune
    starts where the default model is, not with a fresh instance head."""
    from pathlib import Path

    from icm3d_cli.config import resolve_config
    from icm3d_cli.model.checkpoint import load_model
    from icm3d_cli.model.network import build_network
    from icm3d_cli.pipeline.init_weights import init_from_model
    from icm3d_cli.pipeline.models import DEFAULT_MODEL, resolve_model

    config = resolve_config(Path("configs/finetune-indoor-synthetic.toml"), [])
    assert config.run.init_from == DEFAULT_MODEL
    shipped_net, shipped = load_model(resolve_model(DEFAULT_MODEL))
    model = config.with_data_classes(shipped.class_names).model
    assert model == shipped
    network = build_network(model)
    report = init_from_model(network, list(model.class_names), config.run.init_from, (), model.feature_names)
    assert report.fresh == () and report.classes_matched == tuple(shipped.class_names)
    for name, value in shipped_net.state_dict().items():
        assert torch.equal(network.state_dict()[name], value), name
