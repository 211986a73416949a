"""ModelConfig round trips and strictness; model folders save/load and refuse bad files."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from icm3d_cli.errors import ModelError
from icm3d_cli.model.checkpoint import CONFIG_FILE, WEIGHTS_FILE, load_model, save_model
from icm3d_cli.model.config import ConfigError, ModelConfig
from icm3d_cli.model.network import build_network, infer
from icm3d_cli.model.neighbours import compute_neighbourhoods

from .conftest import make_block, small_pointnet2


def test_config_round_trip_and_json():
    config = small_pointnet2(num_cubes=12, paradigm="flatten", nms="matrix")
    data = json.loads(json.dumps(config.to_dict()))
    again = ModelConfig.from_dict(data)
    assert again == config and again.pointnet2.radii == config.pointnet2.radii
    assert isinstance(again.class_names, tuple)
    assert ModelConfig.from_dict({}) == ModelConfig()
    # folders written before a field existed load with its default (voxel_size came later)
    older = {k: v for k, v in config.to_dict().items() if k != "voxel_size"}
    assert ModelConfig.from_dict(older).voxel_size == ModelConfig().voxel_size


@pytest.mark.parametrize("data, key", [
    ({"num_cube": 20}, "num_cube"),
    ({"pointnet2": {"radius": [0.1]}}, "pointnet2.radius"),
    ({"num_cubes": "20"}, "num_cubes"),
    ({"score_cube_coords": 1}, "score_cube_coords"),
    ({"backbone": "dgcnn"}, "backbone"),
    ({"class_names": ["a"]}, "class_names"),
    ({"pointnet2": {"radii": [0.1, 0.2]}}, "pointnet2.radii"),
    ({"voxel_size": -0.01}, "voxel_size"),
])
def test_config_rejects_bad_keys_naming_them(data, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ModelConfig.from_dict(data)


@pytest.fixture
def saved(tmp_path):
    config = small_pointnet2(num_cubes=8)
    torch.manual_seed(0)
    net = build_network(config)
    xyz, feats, *_ = make_block(n=1024, seed=9)
    net.train()
    nb = compute_neighbourhoods(xyz, config)
    f = torch.from_numpy(feats)[None]
    with torch.no_grad():
        net(f, nb)  # non-default BatchNorm statistics
    net.eval()
    folder = save_model(tmp_path / "m", net, config, {"trained_on": "synthetic"})
    return folder, net, config, f, nb


def test_save_load_gives_identical_outputs(saved):
    folder, net, config, f, nb = saved
    loaded, cfg = load_model(folder)
    assert cfg == config and not loaded.training
    a, b = infer(net, f, nb), infer(loaded, f, nb)
    assert torch.equal(a.proj, b.proj) and torch.equal(a.cube_score, b.cube_score) and torch.equal(a.sem_prob, b.sem_prob)
    doc = json.loads((folder / CONFIG_FILE).read_text())
    assert doc["format_version"] == 1 and doc["metadata"] == {"trained_on": "synthetic"}


def test_float16_folder_is_half_the_size_and_close(saved, tmp_path):
    folder, net, config, f, nb = saved
    half = save_model(tmp_path / "h", net, config, weights_dtype="float16")
    assert (half / WEIGHTS_FILE).stat().st_size < 0.6 * (folder / WEIGHTS_FILE).stat().st_size
    assert json.loads((half / CONFIG_FILE).read_text())["weights"]["dtype"] == "float16"
    loaded, _ = load_model(half)
    assert all(p.dtype == torch.float32 for p in loaded.parameters())
    a, b = infer(net, f, nb), infer(loaded, f, nb)
    # float16 weights keep ~3.3 digits: outputs differ by about 1e-5 (measured 8e-6), far below
    # what these untrained outputs span (proj 0.48-0.53)
    for key in ("proj", "sem_prob", "cube_score"):
        torch.testing.assert_close(getattr(a, key), getattr(b, key), atol=1e-4, rtol=0)
    assert not torch.equal(a.proj, b.proj)  # the weights were rounded, not kept in float32
    doc = json.loads((half / CONFIG_FILE).read_text())
    doc["weights"]["dtype"] = "float32"  # the header says float16: refused, never reinterpreted
    (half / CONFIG_FILE).write_text(json.dumps(doc))
    _refused(half, "float16")
    doc["weights"]["dtype"] = "int8"
    (half / CONFIG_FILE).write_text(json.dumps(doc))
    _refused(half, "int8")


def _refused(folder, match):
    with pytest.raises(ModelError, match=match) as info:
        load_model(folder)
    assert info.value.exit_code == 4
    return str(info.value)


def test_pickle_file_is_refused_without_unpickling(saved, tmp_path, monkeypatch):
    folder, net, *_ = saved
    torch.save(net.state_dict(), folder / WEIGHTS_FILE)

    def boom(*a, **k):  # any unpickling attempt fails the test
        raise AssertionError("unpickled")

    monkeypatch.setattr(pickle, "loads", boom)
    monkeypatch.setattr(pickle, "load", boom)
    monkeypatch.setattr(torch, "load", boom)
    _refused(folder, "not a valid safetensors file")
    (folder / WEIGHTS_FILE).write_bytes(pickle.dumps({"x": 1}))
    _refused(folder, "not a valid safetensors file")


def test_truncated_file_is_refused(saved):
    folder = saved[0]
    path = folder / WEIGHTS_FILE
    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])
    _refused(folder, "safetensors")
    path.write_bytes(blob[:5])
    _refused(folder, "safetensors")


def test_edited_header_is_refused(saved):
    folder = saved[0]
    path = folder / WEIGHTS_FILE
    blob = bytearray(path.read_bytes())
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + n])
    name = next(k for k in header if k != "__metadata__" and header[k]["dtype"] == "F32" and len(header[k]["shape"]) == 2)
    header[name]["shape"] = header[name]["shape"][::-1]  # same byte count, wrong shape
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (n - len(text)) if len(text) <= n else b""
    assert len(text) == n
    path.write_bytes(bytes(blob[:8]) + text + bytes(blob[8 + n :]))
    _refused(folder, "do not match config.json")
    blob[8 + n + 10] ^= 0xFF  # original header, one weight byte flipped
    path.write_bytes(bytes(blob))
    _refused(folder, "checksum")


def test_config_that_does_not_match_weights_is_refused(saved):
    folder = saved[0]
    doc = json.loads((folder / CONFIG_FILE).read_text())
    doc["config"]["num_cubes"] = 9
    (folder / CONFIG_FILE).write_text(json.dumps(doc))
    msg = _refused(folder, "do not match config.json")
    assert "score" in msg or "category" in msg
    doc["config"]["num_cubes"] = 8
    doc["config"]["backbone"] = "pointnet"
    (folder / CONFIG_FILE).write_text(json.dumps(doc))
    _refused(folder, "missing")


def test_bad_config_files_are_refused(saved):
    folder = saved[0]
    path = folder / CONFIG_FILE
    doc = json.loads(path.read_text())
    path.write_text("{not json")
    _refused(folder, "not valid JSON")
    path.write_text(json.dumps({**doc, "format_version": 99}))
    _refused(folder, "version")
    path.write_text(json.dumps({**doc, "config": {**doc["config"], "colour": 1}}))
    _refused(folder, "colour")
    path.write_text(json.dumps({**doc, "config": {**doc["config"], "stuff_classes": ["lava"]}}))
    _refused(folder, "stuff_classes: lava")
    path.unlink()
    _refused(folder, "missing config.json")


def test_wrong_shape_weights_with_matching_checksum_are_refused(saved, tmp_path):
    folder, net, config, *_ = saved
    other = build_network(small_pointnet2(num_cubes=8, score_widths=(16, 8)))
    doc = json.loads((folder / CONFIG_FILE).read_text())
    # a self-consistent folder (fresh checksum) whose weights belong to another architecture
    tmp = save_model(tmp_path / "other", other, small_pointnet2(num_cubes=8, score_widths=(16, 8)))
    (tmp / CONFIG_FILE).write_text(json.dumps({**json.loads((tmp / CONFIG_FILE).read_text()), "config": doc["config"]}))
    _refused(tmp, r"score\.layers\.0\.linear\.weight is \(16")


def test_saving_a_folded_network_is_refused(saved, tmp_path):
    from icm3d_cli.model.fold import fold_batchnorm

    _, net, config, *_ = saved
    with pytest.raises(ModelError, match="folded"):
        save_model(tmp_path / "f", fold_batchnorm(net), config)
