"""Model folders for the segment tests (random and oracle networks, small scans), and the tests of
``pipeline/models.py``: finding and opening model folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icm3d_cli.errors import ModelError, UsageError
from icm3d_cli.model.config import ModelConfig, PointNetSpec
from icm3d_cli.scan import Scan

CLASSES = ("floor", "box", "chair", "table", "lamp")


def small_config(points: int = 256, **changes) -> ModelConfig:
    spec = PointNetSpec(local=(16,), global_=(16, 32), seg=(32,))
    values = dict(backbone="pointnet", points_per_block=points, num_cubes=8, pointnet=spec,
                  num_classes=len(CLASSES), class_names=CLASSES)
    return ModelConfig(**(values | changes))


def make_model_folder(folder: Path, candidates: bool = True, seed: int = 0, **changes) -> Path:
    """A random model folder. With ``candidates`` the last biases of the score and category heads
    are set high, so every cube is a candidate whose mask covers the block: every block then
    yields one instance and every finite point is labelled."""
    import torch

    from icm3d_cli.model.checkpoint import save_model
    from icm3d_cli.model.network import build_network

    changes.setdefault("num_cubes", 4)  # 64 candidates: decoding stays cheap
    config = small_config(**changes)
    torch.manual_seed(seed)
    net = build_network(config)
    if candidates:
        with torch.no_grad():
            net.score.layers[-1].linear.bias.fill_(8.0)
            net.category.layers[-1].linear.bias.fill_(6.0)
    return save_model(folder, net, config, {"note": "random test model"})


@pytest.fixture(scope="session")
def model_folder(tmp_path_factory) -> Path:
    return make_model_folder(tmp_path_factory.mktemp("models") / "tiny")


def oracle_network(config: ModelConfig):
    """A stand-in network that "predicts" the ground truth hidden in the colours: red = instance
    id, green = class. Each instance of a block gets the cube of its centroid, as ICM-3D's targets
    say, so everything around the network (tiling, decoding, merging, thinning, carrying labels
    back) is checked against a known answer."""
    import torch
    from torch import nn

    from icm3d_cli.model.network import NetworkOutputs

    ns = config.num_cubes

    class Oracle(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.dummy = nn.Parameter(torch.zeros(1))

        def forward(self, features, nb):
            b, n, _ = features.shape
            inst = torch.round(features[..., 3] * 255).long()
            cls = torch.round(features[..., 4] * 255).long()
            proj = torch.full((b, n, 3, ns), -20.0)
            score = torch.full((b, ns ** 3), -20.0)
            sem = torch.nn.functional.one_hot(cls.clamp(0, config.num_classes - 1), config.num_classes).float() * 20
            for i in range(b):
                for k in torch.unique(inst[i]).tolist():
                    if k == 0:
                        continue
                    rows = inst[i] == k
                    centroid = nb.xyz[i][rows].mean(0)
                    abc = torch.clamp(((centroid - nb.grid_min[i]) / nb.cube_size[i]).floor().long(), 0, ns - 1)
                    for axis in range(3):
                        proj[i, rows, axis, abc[axis]] = 20.0
                    score[i, (abc[0] * ns + abc[1]) * ns + abc[2]] = 20.0
            return NetworkOutputs(score_logits=score, sem_logits=sem, proj_logits=proj)

    return Oracle()


def oracle_model(folder: Path, points: int = 512, **changes):
    """A :class:`Model` whose network is :func:`oracle_network` (``folder`` gives it a name)."""
    import torch

    from icm3d_cli.pipeline.models import Model, block_config_for

    config = small_config(**({"points": points, "num_cubes": 10, "cube_neighbours": 4} | changes))
    return Model(oracle_network(config), config, block_config_for(config), "oracle", folder, "0" * 64,
                 torch.device("cpu"), "fp32", {})


def box_room(seed: int = 0, room=(3.0, 2.0), boxes: int = 5, density: float = 1500.0,
             encode: bool = True) -> tuple[Scan, np.ndarray, np.ndarray]:
    """A floor (class 0, no instance) with boxes (classes 1..4) standing on it. Returns the scan
    (float64 xyz; with ``encode`` the colours hold the ground truth for the oracle) and the
    ground-truth instance and semantic arrays."""
    from tests.pipeline.builders import box_scene

    rng = np.random.default_rng(seed)
    xyz, instance, _ = box_scene(rng, room=room, boxes=boxes, density=density, gap=0.1)
    semantic = np.where(instance > 0, 1 + instance % 4, 0).astype(np.int32)
    rgb = np.zeros((len(xyz), 3), np.uint8)
    if encode:
        rgb[:, 0], rgb[:, 1] = instance, semantic
    else:
        rgb[:] = rng.integers(0, 256, (len(xyz), 3))
    return Scan(xyz=xyz.astype(np.float64), rgb=rgb), instance.astype(np.int32), semantic


# --- tests of pipeline/models.py -----------------------------------------------------------------


def test_open_model_by_path_and_by_name_on_the_models_path(model_folder, monkeypatch):
    from icm3d_cli.pipeline.models import open_model, resolve_model

    monkeypatch.setenv("ICM3D_MODELS", str(model_folder.parent))
    assert resolve_model("tiny") == model_folder
    model = open_model(model_folder)
    assert model.name == "tiny" and model.class_names == list(CLASSES)
    assert len(model.sha256) == 64 and model.metadata == {"note": "random test model"}
    assert not model.network.training


def test_missing_default_model_names_the_folder(monkeypatch, tmp_path):
    import icm3d_cli.pipeline.models as models
    from icm3d_cli.pipeline.models import DEFAULT_MODEL, resolve_model

    monkeypatch.setenv("ICM3D_MODELS", str(tmp_path))
    monkeypatch.setattr(models, "shipped_models_dir", lambda: tmp_path / "no-shipped-models")
    with pytest.raises(ModelError, match="model folder 'indoor-synthetic' is missing") as err:
        resolve_model(DEFAULT_MODEL)
    assert err.value.exit_code == 4 and "-m MODEL_FOLDER" in str(err.value)
    with pytest.raises(ModelError, match="is missing"):
        resolve_model(tmp_path / "nowhere")


def test_shipped_models_by_name():
    from icm3d_cli.data.classes import INDOOR_CLASSES, SCANNET20_CLASSES, TABLETOP_CLASSES
    from icm3d_cli.pipeline.models import DEFAULT_MODEL, open_model, shipped_models_dir

    shipped = shipped_models_dir()
    for name, classes in (("indoor-synthetic", INDOOR_CLASSES), ("scannet-dev", SCANNET20_CLASSES),
                          ("tabletop-synthetic", TABLETOP_CLASSES)):
        if not (shipped / name).is_dir():
            pytest.skip(f"the shipped model {name} is not there")
        model = open_model(name)
        assert model.folder.resolve() == (shipped / name).resolve() and tuple(model.class_names) == tuple(classes)
        assert (shipped / name / "README.md").is_file()  # every shipped model has its card
    assert DEFAULT_MODEL == "indoor-synthetic"
    assert "Terms of Use" in (shipped / "scannet-dev" / "README.md").read_text()


def test_bad_precision_and_device_are_usage_errors(model_folder):
    from icm3d_cli.pipeline.models import open_model

    with pytest.raises(UsageError, match="precision"):
        open_model(model_folder, precision="fp8")
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(UsageError, match="CUDA is not available"):
            open_model(model_folder, device="cuda")


def test_a_model_with_features_icm3d_cannot_make_is_refused(tmp_path):
    from icm3d_cli.pipeline.models import block_config_for

    config = small_config(in_channels=4, feature_names=("x", "y", "z", "intensity"))
    with pytest.raises(ModelError, match="input features"):
        block_config_for(config)


@pytest.mark.parametrize("option", ["use_grid_xyz", "use_normals"])
def test_a_model_trained_with_extra_features_gets_them_back(option):
    from icm3d_cli.data.blocks import BlockConfig
    from icm3d_cli.pipeline.models import block_config_for

    names = BlockConfig(**{option: True}).feature_names
    blocks = block_config_for(small_config(in_channels=len(names), feature_names=names))
    assert getattr(blocks, option) and blocks.feature_names == names
