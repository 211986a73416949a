"""Finding and opening model folders for inference: shipped names, paths, device and precision."""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from icm3d_cli.errors import ModelError, UsageError
from icm3d_cli.resources import shipped_folder

if TYPE_CHECKING:
    import torch

    from icm3d_cli.data.blocks import BlockConfig
    from icm3d_cli.model.config import ModelConfig

DEFAULT_MODEL = "indoor-synthetic"
TABLETOP_MODEL = "tabletop-synthetic"  # the shipped model for small scenes (segment's scale hint names it)
MODELS_ENV = "ICM3D_MODELS"


def shipped_models_dir() -> Path:
    """The shipped ``models/`` (the installed package's, else this checkout's)."""
    return shipped_folder("models")


def shipped_model_names() -> list[str]:
    """Names of the model folders in the shipped ``models/``, the default first (for help texts)."""
    root = shipped_models_dir()
    names = [p.name for p in root.iterdir() if (p / "config.json").is_file()] if root.is_dir() else []
    return sorted(names, key=lambda n: (n != DEFAULT_MODEL, n))


def resolve_model(name_or_path: str | os.PathLike[str], option: str = "-m") -> Path:
    """A model folder: an existing path as given, else a name looked up in ``$ICM3D_MODELS``
    (folders separated by ``os.pathsep``: ``:``, ``;`` on Windows) and then in the shipped ``models/``. ``option``: the command's
    option that names the model, for the message when it is missing."""
    text = str(name_or_path)
    direct = Path(text).expanduser()
    if direct.is_dir():
        return direct
    roots = [Path(p) for p in os.environ.get(MODELS_ENV, "").split(os.pathsep) if p] + [shipped_models_dir()]
    path_like = "/" in text or os.sep in text  # a path, typed with either separator on Windows
    if direct.is_file() and (path_like or not any((root / text).is_dir() for root in roots)):
        raise ModelError(f"{text!r} is a file: give the model folder that holds it ({direct.parent})")
    if not path_like:
        for root in roots:
            if (root / text).is_dir():
                return root / text
    known = sorted({p.name for r in roots if r.is_dir() for p in r.iterdir() if (p / "config.json").is_file()})
    hint = f"known models: {', '.join(known)}" if known else "no models are installed"
    if path_like or text.startswith("."):
        raise ModelError(f"model folder {text!r} is missing ({hint})")
    where = ", ".join(str(r / text) for r in roots)
    default = " (the default model is not installed yet)" if text == DEFAULT_MODEL else ""
    raise ModelError(f"model folder {text!r} is missing{default}: looked for {where}; {hint}; "
                     f"pass {option} MODEL_FOLDER")


def resolve_device(device: str) -> "torch.device":
    """``auto`` -> CUDA when available, else CPU; a CUDA device that is not there, or a name that
    is none of auto, cpu, cuda, cuda:N, is a usage error."""
    import torch

    device = str(device)  # a torch.device from a script, too
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device != "cpu" and not re.fullmatch(r"cuda(:\d+)?", str(device)):
        raise UsageError(f"--device {device!r}: use auto, cpu, cuda or cuda:N")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {device}: CUDA is not available here (use cpu or auto)")
    return torch.device(device)


def block_config_for(config: "ModelConfig") -> "BlockConfig":
    """The block/feature settings a model was trained with, rebuilt from its config; refuses a
    model whose feature list this version cannot produce."""
    from icm3d_cli.data.blocks import BlockConfig

    names = tuple(config.feature_names)
    blocks = BlockConfig(
        block_size=config.block_size,
        stride=config.block_stride,
        num_points=config.points_per_block,
        voxel_size=config.voxel_size,
        use_rgb="r" in names,
        use_normalized_xyz="x_norm" in names,
        use_grid_xyz="x_grid" in names,
        use_normals="nx" in names,
    )
    if blocks.feature_names != names:
        raise ModelError(f"the model's input features {list(names)} are not ones this icm3d computes "
                         f"(closest: {list(blocks.feature_names)})")
    return blocks


@dataclass
class Model:
    """A model ready for inference: BatchNorm folded, eval mode, on its device."""

    network: "torch.nn.Module"
    config: "ModelConfig"
    blocks: "BlockConfig"
    name: str
    folder: Path
    sha256: str
    device: "torch.device"
    precision: str
    metadata: dict

    @property
    def class_names(self) -> list[str]:
        return list(self.config.class_names)


def open_model(name_or_path: str | os.PathLike[str] = DEFAULT_MODEL, device: str = "cpu", precision: str = "fp32",
               option: str = "-m") -> Model:
    """Load a model folder for inference (raises :class:`ModelError`, exit 4, for a bad one;
    ``option`` as in :func:`resolve_model`)."""
    import torch

    from icm3d_cli.model.checkpoint import WEIGHTS_FILE, load_model, read_model_config
    from icm3d_cli.model.fold import to_inference

    if precision not in ("fp32", "bf16"):
        raise UsageError(f"--precision must be fp32 or bf16, got {precision!r}")
    folder = resolve_model(name_or_path, option)
    dev = resolve_device(device)
    network, config = load_model(folder, device=dev)
    _, doc = read_model_config(folder)
    blocks = block_config_for(config)
    sha = doc.get("weights", {}).get("sha256") or hashlib.sha256((folder / WEIGHTS_FILE).read_bytes()).hexdigest()
    network = to_inference(network, fold=True, dtype=torch.float32)
    return Model(network, config, blocks, folder.name, folder, sha, dev, precision, doc.get("metadata", {}))
