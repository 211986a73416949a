"""The training configuration: one typed, frozen structure, TOML in and TOML out.

Sections: ``model`` (:class:`~icm3d_cli.model.config.ModelConfig`; its class list comes from the
data), ``blocks`` (:class:`~icm3d_cli.data.blocks.BlockConfig`), ``augment``
(:class:`~icm3d_cli.data.blocks.AugmentConfig`), ``loss`` (:class:`~icm3d_cli.model.losses.LossWeights`),
``optim``, ``data``, ``validation`` and ``run``. No inheritance chains: a file states what differs
from the defaults, and ``--set section.key=value`` overrides any key. An unknown key is an error
that names it.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from icm3d_cli.data.blocks import AugmentConfig, BlockConfig
from icm3d_cli.errors import UsageError
from icm3d_cli.model.config import ModelConfig, from_plain, to_plain
from icm3d_cli.model.losses import LossWeights
from icm3d_cli.resources import shipped_folder


@dataclass(frozen=True)
class OptimConfig:
    """Adam, learning rate multiplied by ``lr_decay`` every ``lr_decay_steps`` steps (the paper:
    1e-3 halved every 300k iterations, batch 4)."""

    lr: float = 1e-3
    lr_decay: float = 0.5
    lr_decay_steps: int = 3000
    weight_decay: float = 0.0
    batch_size: int = 4
    steps: int = 1000
    grad_clip: float = 10.0
    # BatchNorm layers normalise with their running statistics in training too and never update
    # them (their scale and shift still learn): for fine-tuning on a few scans of another domain
    freeze_batchnorm: bool = False
    # parameter name prefixes (e.g. ["semantic."]) that train; every other layer is frozen,
    # weights and BatchNorm statistics (empty: everything trains)
    train_only: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "lr_decay_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"optim.{name}: must be at least 1, got {getattr(self, name)}")
        if not self.lr_decay > 0:
            raise ValueError(f"optim.lr_decay: must be positive, got {self.lr_decay}")
        if not self.lr >= 0:  # 0 is allowed: the weights stay as they are (BatchNorm statistics still move)
            raise ValueError(f"optim.lr: must be >= 0, got {self.lr}")
        if not (self.weight_decay >= 0 and self.grad_clip >= 0):
            raise ValueError("optim.weight_decay and optim.grad_clip: must be >= 0 (grad_clip 0: no clipping)")


@dataclass(frozen=True)
class DataConfig:
    """``train``/``val``: dataset specs (see ``data.datasets``). Without ``val``, rooms of
    ``train`` are held out: ``val_rooms`` by name or prefix, else ``val_fraction`` of them.
    ``synthetic_seed``/``val_synthetic_seed`` pick the generated scans of synthetic specs.
    ``stuff_as_instances``: keep wall/floor/ceiling as instance targets (default: semantic only).
    ``mix``: a second dataset spec whose scans give ``mix_share`` of the training blocks, their
    classes moved onto ``train``'s (``data.classes.class_mapping``; e.g. synthetic rooms beside a
    few real scans); its synthetic scans come from ``synthetic_seed`` too. Validation and the
    model's class list are ``train``'s alone."""

    train: str = "synthetic:indoor:64"
    val: str = ""
    val_rooms: tuple[str, ...] = ()
    val_fraction: float = 0.15
    synthetic_seed: int = 0
    val_synthetic_seed: int = 1
    stuff_as_instances: bool = False
    cache_scans: int = 64
    mix: str = ""
    mix_share: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.mix_share < 1.0:
            raise ValueError(f"data.mix_share: the share of blocks from data.mix, in (0, 1); got {self.mix_share}")


@dataclass(frozen=True)
class ValidationConfig:
    """Validation every ``every`` steps on at most ``max_scans`` scans; ``best_metric`` (a dotted
    path into the evaluate output, higher is better) picks ``checkpoints/best``."""

    every: int = 250
    max_scans: int = 4
    best_metric: str = "class_agnostic.AP50"
    min_points: int = 100


@dataclass(frozen=True)
class RunConfig:
    """``init_from``: a model folder or shipped model name whose matching weights start the run
    (see ``pipeline.init_weights``); empty = fresh weights from ``seed``. ``init_fresh``: tensor
    name prefixes that keep their fresh weights anyway (``["category."]``: a new instance head)."""

    seed: int = 0
    init_from: str = ""
    init_fresh: tuple[str, ...] = ()
    log_every: int = 10
    workers: int = 1

    def __post_init__(self) -> None:
        if self.workers < 0:
            raise ValueError(f"run.workers: must be >= 0 (0: load blocks in the main process), got {self.workers}")
        if self.log_every < 1:
            raise ValueError(f"run.log_every: must be at least 1, got {self.log_every}")


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    blocks: BlockConfig = field(default_factory=BlockConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossWeights = field(default_factory=lambda: LossWeights(score_pos_weight=15.0))
    optim: OptimConfig = field(default_factory=OptimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict[str, Any]:
        return to_plain(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        """Strict: an unknown key or a value of the wrong type is a usage error naming the key."""
        try:
            return from_plain(cls, data)
        except ValueError as e:  # ConfigError, and the sections' own checks
            raise UsageError(f"config: {e}") from None

    def with_data_classes(self, class_names: tuple[str, ...]) -> "TrainConfig":
        """The config with the model's classes and block settings made to match the data."""
        model = self.model.replace(
            class_names=tuple(class_names), num_classes=len(class_names),
            feature_names=self.blocks.feature_names, in_channels=self.blocks.num_features,
            points_per_block=self.blocks.num_points, block_size=self.blocks.block_size,
            block_stride=self.blocks.stride, voxel_size=self.blocks.voxel_size,
        )
        return dataclasses.replace(self, model=model)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# --- TOML ---------------------------------------------------------------------------------------


def shipped_configs_dir() -> Path:
    """The shipped ``configs/`` (the installed package's, else this checkout's)."""
    return shipped_folder("configs")


def config_path(given: str | Path) -> Path:
    """The file ``-c`` names: a path as given, else one of the shipped configs, by name
    (``tiny-test``, ``tiny-test.toml``) or by its path in the checkout (``configs/tiny-test.toml``),
    so the documented commands work from any folder. A name written as a path to here
    (``./tiny-test.toml``) means that file only."""
    text = str(given)
    path = Path(text).expanduser()
    if path.is_file() or path.is_absolute() or text.startswith(("./", "../", "~", ".\\", "..\\")):
        return path
    shipped = shipped_configs_dir()
    parts = path.parts[1:] if path.parts[:1] == ("configs",) else path.parts
    if len(parts) == 1:
        name = parts[0] if parts[0].endswith(".toml") else parts[0] + ".toml"
        if (shipped / name).is_file():
            return shipped / name
    return path


def shipped_config_names() -> list[str]:
    root = shipped_configs_dir()
    return sorted(p.stem for p in root.glob("*.toml")) if root.is_dir() else []


def load_toml(path: str | Path) -> dict[str, Any]:
    given = str(path)
    path = config_path(path)
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        names = shipped_config_names()
        stem = Path(given).name.removesuffix(".toml")
        if stem in names and given.startswith((".", "~")):
            hint = f" (written as a path, it means that file only; the shipped config is -c {stem})"
        else:
            hint = f" (shipped configs, by name: {', '.join(names)})" if names else ""
        raise UsageError(f"no such config file {given}{hint}") from None
    except IsADirectoryError:
        raise UsageError(f"config {path} is a folder, not a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"{path}: invalid TOML ({e})") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``optim.lr=3e-4`` -> (["optim", "lr"], 0.0003); the value is read as TOML, else a string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise UsageError(f"--set expects KEY=VALUE, got {text!r}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return [p for p in key.strip().split(".")], value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    out = _merge({}, data)
    for text in overrides:
        path, value = parse_override(text)
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UsageError(f"--set {text}: {part} is not a section")
        node[path[-1]] = value
    return out


def resolve_config(config_file: str | Path | None, overrides: list[str]) -> TrainConfig:
    """Defaults, then the file, then ``--set`` overrides, validated."""
    data = load_toml(config_file) if config_file else {}
    return TrainConfig.from_dict(apply_overrides(data, overrides))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def to_toml(data: dict[str, Any], prefix: str = "") -> str:
    """Nested dicts of scalars and lists as TOML (tables after the plain keys of each level)."""
    plain = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    lines = ([f"[{prefix}]"] if prefix and plain else []) + plain
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in data.items():
        if isinstance(v, dict):
            out += ("\n" if out else "") + to_toml(v, f"{prefix}.{k}" if prefix else k)
    return out
