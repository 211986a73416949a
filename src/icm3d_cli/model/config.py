"""The typed, frozen description of a network and its preprocessing (what ``config.json`` holds).

Everything needed to rebuild a network from its weights lives here: the backbone and its layer
widths, the paradigm, the cube grid resolution ``Ns``, the input feature spec, the classes, the
block settings the data layer must reproduce, and the default decoding thresholds.

``to_dict`` gives plain JSON types (tuples become lists); ``from_dict`` is strict: an unknown key,
a missing required key or a value of the wrong type raises :class:`ConfigError` naming the key
(``"pointnet2.radii"``), so a typo in a TOML file is reported instead of silently ignored.
This module imports no torch.
"""

from __future__ import annotations

import math

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from typing import Any

BACKBONE_NAMES = ("pointnet2", "pointnet")
PARADIGMS = ("project", "flatten", "embed")  # embed: the ASIS-style baseline (see model.cluster)
NMS_KINDS = ("greedy", "matrix")
NORMS = ("batch", "block")  # model.layers: BatchNorm, or each block by its own statistics
# project-paradigm category heads (model.heads): "mlp", the paper's (three branches of 32-channel
# layers, Ns sigmoid outputs each); "centroid" (not in the paper): the same three Ns-wide maps
# drawn from a predicted instance centre, half-width and objectness per point
PROJECT_HEADS = ("mlp", "centroid")

# The feature columns, in order, as data.blocks.BlockConfig.feature_names names them: block-local
# x, y, z; rgb / 255; scan-local coordinates divided by the scan's extent (and, when a model asks
# for them, "x_grid", "y_grid", "z_grid": the position within the block's bounds, in [-1, 1]).
DEFAULT_FEATURES = ("x", "y", "z", "r", "g", "b", "x_norm", "y_norm", "z_norm")
S3DIS_CLASS_NAMES = (
    "ceiling", "floor", "wall", "beam", "column", "window", "door",
    "table", "chair", "sofa", "bookcase", "board", "clutter",
)


class ConfigError(ValueError):
    """A configuration dict that does not describe a valid :class:`ModelConfig`."""


@dataclass(frozen=True)
class PointNet2Spec:
    """Single-scale-grouping PointNet++ (the usual segmentation layout: 4 SA + 4 FP levels).

    ``npoints[l]`` centres are drawn by farthest-point sampling from level ``l`` (level 0 = the
    block's points); each groups the ``nsamples[l]`` nearest points within ``radii[l]``.
    ``fp_mlps[0]`` is the propagation from the coarsest level up one, ``fp_mlps[-1]`` ends at the
    block's points; its last width is the per-point feature size handed to the heads.
    """

    npoints: tuple[int, ...] = (1024, 256, 64, 16)
    radii: tuple[float, ...] = (0.1, 0.2, 0.4, 0.8)
    nsamples: tuple[int, ...] = (32, 32, 32, 32)
    sa_mlps: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512))
    fp_mlps: tuple[tuple[int, ...], ...] = ((256, 256), (256, 256), (256, 128), (128, 128, 128))

    def validate(self) -> None:
        levels = len(self.npoints)
        if levels < 1:
            raise ConfigError("pointnet2.npoints: at least one level is needed")
        for name in ("radii", "nsamples", "sa_mlps", "fp_mlps"):
            if len(getattr(self, name)) != levels:
                raise ConfigError(f"pointnet2.{name}: needs {levels} entries (one per level), got {len(getattr(self, name))}")
        if any(n < 1 for n in self.npoints) or any(b > a for a, b in zip(self.npoints, self.npoints[1:])):
            raise ConfigError("pointnet2.npoints: must be positive and non-increasing")
        if any(r <= 0 for r in self.radii) or any(k < 1 for k in self.nsamples):
            raise ConfigError("pointnet2.radii / nsamples: must be positive")
        for name in ("sa_mlps", "fp_mlps"):
            for widths in getattr(self, name):
                if not widths or any(w < 1 for w in widths):
                    raise ConfigError(f"pointnet2.{name}: every level needs positive widths")

    @property
    def out_channels(self) -> int:
        return self.fp_mlps[-1][-1]


@dataclass(frozen=True)
class PointNetSpec:
    """PointNet segmentation layout: per-point ``local`` MLP, ``global_`` MLP + max-pool over the
    block, then ``seg`` MLP on [local, global]; ``seg[-1]`` is the per-point feature size."""

    local: tuple[int, ...] = (64, 64)
    global_: tuple[int, ...] = (64, 128, 1024)
    seg: tuple[int, ...] = (512, 256, 128)

    def validate(self) -> None:
        for name in ("local", "global_", "seg"):
            widths = getattr(self, name)
            if not widths or any(w < 1 for w in widths):
                raise ConfigError(f"pointnet.{name}: needs at least one positive width")

    @property
    def out_channels(self) -> int:
        return self.seg[-1]


@dataclass(frozen=True)
class ModelConfig:
    """Architecture, preprocessing and decoding defaults of one model.

    The cube grid: ``num_cubes`` (Ns) cubes per axis spanning the axis-aligned bounds (min/max) of
    the block's points; cube ``(a, b, c)`` has flat index ``a*Ns^2 + b*Ns + c``.
    """

    backbone: str = "pointnet2"
    paradigm: str = "project"
    num_cubes: int = 20
    in_channels: int = 9
    feature_names: tuple[str, ...] = DEFAULT_FEATURES
    num_classes: int = 13
    class_names: tuple[str, ...] = S3DIS_CLASS_NAMES
    # block settings the data layer reproduces (metres, points per network input)
    points_per_block: int = 4096
    block_size: float = 1.0
    block_stride: float = 0.5
    voxel_size: float = 0.04  # inference: scans thinned to one point per cube of this edge (0: none)
    pointnet2: PointNet2Spec = field(default_factory=PointNet2Spec)
    pointnet: PointNetSpec = field(default_factory=PointNetSpec)
    # normalisation after each hidden layer (model.layers): "batch" (BatchNorm, folded away at
    # inference) or "block" (each block by its own statistics, in training and inference alike)
    norm: str = "batch"
    # heads: hidden widths (the paper: three 32-channel layers for project, two for flatten)
    project_widths: tuple[int, ...] = (32, 32, 32)
    project_head: str = "mlp"
    # centroid head only: cubes added to every box half-width at inference (not in training), so
    # that an instance's points whose predicted centres scatter around it still fall in one
    # cube's mask; a decoding setting (tools/ship_model.py --set), like mask_threshold
    centroid_box_margin: float = 0.0
    # centroid head only: added to every point's objectness logit at inference (not in training);
    # below 0 a point must be surer it belongs to an object to light any column (keeps more of the
    # walls and clutter a model lets through out of the masks); a decoding setting like the margin
    centroid_objectness_shift: float = 0.0
    # centroid head, training only: the maps are drawn from the offsets without passing their
    # gradient back, so the offsets learn from the offset loss alone (the Dice loss's gradient on
    # them, through the boxes' edges, is several times the offset loss's and points its own way;
    # detached, they learnt no faster here: docs/BENCHMARKS.md)
    centroid_detach_offset: bool = False
    # centroid head: its MLP also sees each point's position from the middle of the block's cube
    # grid (metres), so an offset can depend on where the point lies without the backbone carrying
    # that (the backbones fine-tuned here barely respond to the x / y input features: docs/BENCHMARKS.md)
    centroid_point_xyz: bool = False
    flatten_widths: tuple[int, ...] = (32, 32)
    score_widths: tuple[int, ...] = (64, 32)
    semantic_widths: tuple[int, ...] = (64,)
    # embed paradigm (baseline, not ICM-3D): per-point embedding of embed_dim channels, trained
    # with the discriminative loss and grouped by mean-shift of this bandwidth
    embed_widths: tuple[int, ...] = (64,)
    embed_dim: int = 5
    bandwidth: float = 0.6
    cube_neighbours: int = 32
    score_cube_coords: bool = True
    # targets
    centre_sampling: float = 0.2
    # instances with fewer rows than this in a training block are left out of its instance
    # targets (their points count as no instance, their cubes as negatives): slivers cut by the
    # block's border, whose centroid the block cannot show. 0 keeps every instance (the paper)
    target_min_rows: int = 0
    # decoding defaults
    score_threshold: float = 0.3
    mask_threshold: float = 0.5
    min_points: int = 10
    # whole scans: merged instances with fewer (thinned) points than this are dropped and their
    # points vote again (merge rule 8); 0 = min_points. It drops small pieces that blocks cut off
    # objects (precision on the tuning scans: docs/BENCHMARKS.md, "A new default model")
    scan_min_points: int = 0
    nms_iou: float = 0.3
    nms: str = "greedy"
    max_candidates: int = 500
    # "score": candidates from the cube score head (the paper); "votes": cubes the category
    # outputs point to (see model.decode), for a model whose score head is not yet reliable
    candidates: str = "score"
    # votes only: 0 = every cube with enough votes is a candidate; r > 0 = the votes are summed
    # over a box of (2r + 1)^3 cubes and only the cubes where they peak are candidates (meant as
    # one per cluster of predicted centres; it lowered run Q's block recall: docs/BENCHMARKS.md)
    vote_radius: int = 0
    # classes whose points take no instance: a point the semantic head gives one of these classes
    # is left out of every candidate's mask and vote (as training leaves stuff out of the instance
    # targets); names from class_names, e.g. ["wall", "floor"]; empty = masks ignore semantics
    stuff_classes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.validate()

    def stuff_ids(self) -> tuple[int, ...]:
        """Indices of ``stuff_classes`` in ``class_names``; a name that is not a class is a
        :class:`ConfigError` (checked here, not in ``validate``: a training config names its
        classes only once the data is open)."""
        unknown = [c for c in self.stuff_classes if c not in self.class_names]
        if unknown:
            raise ConfigError(f"stuff_classes: {', '.join(unknown)} not among the model's classes")
        return tuple(self.class_names.index(c) for c in self.stuff_classes)

    def validate(self) -> None:
        if self.backbone not in BACKBONE_NAMES:
            raise ConfigError(f"backbone: unknown backbone {self.backbone!r} (known: {', '.join(BACKBONE_NAMES)})")
        if self.paradigm not in PARADIGMS:
            raise ConfigError(f"paradigm: must be one of {', '.join(PARADIGMS)}, got {self.paradigm!r}")
        if self.candidates not in ("score", "votes"):
            raise ConfigError(f"candidates: must be score or votes, got {self.candidates!r}")
        if self.scan_min_points < 0:
            raise ConfigError(f"scan_min_points: must be >= 0, got {self.scan_min_points}")
        if self.vote_radius < 0:
            raise ConfigError(f"vote_radius: must be >= 0, got {self.vote_radius}")
        if self.nms not in NMS_KINDS:
            raise ConfigError(f"nms: must be one of {', '.join(NMS_KINDS)}, got {self.nms!r}")
        if self.project_head not in PROJECT_HEADS:
            raise ConfigError(f"project_head: must be one of {', '.join(PROJECT_HEADS)}, got {self.project_head!r}")
        if self.project_head != "mlp" and self.paradigm != "project":
            raise ConfigError(f"project_head: {self.project_head!r} needs paradigm = \"project\", got {self.paradigm!r}")
        if not self.centroid_box_margin >= 0:
            raise ConfigError(f"centroid_box_margin: must be >= 0, got {self.centroid_box_margin}")
        if not math.isfinite(self.centroid_objectness_shift):
            raise ConfigError(f"centroid_objectness_shift: must be a finite number, got {self.centroid_objectness_shift}")
        if self.norm not in NORMS:
            raise ConfigError(f"norm: must be one of {', '.join(NORMS)}, got {self.norm!r}")
        for name in ("num_cubes", "in_channels", "num_classes", "points_per_block", "cube_neighbours",
                     "min_points", "max_candidates", "embed_dim"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if len(self.feature_names) != self.in_channels:
            raise ConfigError(f"feature_names: {len(self.feature_names)} names for in_channels={self.in_channels}")
        if len(self.class_names) != self.num_classes:
            raise ConfigError(f"class_names: {len(self.class_names)} names for num_classes={self.num_classes}")
        if self.bandwidth <= 0:
            raise ConfigError(f"bandwidth: must be positive, got {self.bandwidth}")
        if not self.voxel_size >= 0:
            raise ConfigError(f"voxel_size: must be >= 0, got {self.voxel_size}")
        for name in ("project_widths", "flatten_widths", "score_widths", "semantic_widths", "embed_widths"):
            if any(w < 1 for w in getattr(self, name)):
                raise ConfigError(f"{name}: widths must be positive")
        if not self.project_widths or not self.flatten_widths or not self.score_widths:
            raise ConfigError("project_widths / flatten_widths / score_widths: need at least one layer")
        if not 0.0 < self.centre_sampling <= 1.0:
            raise ConfigError(f"centre_sampling: must be in (0, 1], got {self.centre_sampling}")
        if self.target_min_rows < 0:
            raise ConfigError(f"target_min_rows: must be >= 0, got {self.target_min_rows}")
        for name in ("score_threshold", "mask_threshold", "nms_iou"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}: must be in [0, 1], got {getattr(self, name)}")
        self.pointnet2.validate()
        self.pointnet.validate()
        if self.backbone == "pointnet2" and self.pointnet2.npoints[0] > self.points_per_block:
            raise ConfigError("pointnet2.npoints: the first level samples more points than points_per_block")

    @property
    def num_cube_total(self) -> int:
        return self.num_cubes ** 3

    @property
    def feature_channels(self) -> int:
        """Per-point feature size the backbone hands to the heads."""
        return self.pointnet2.out_channels if self.backbone == "pointnet2" else self.pointnet.out_channels

    def to_dict(self) -> dict[str, Any]:
        return to_plain(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        return from_plain(cls, data, "")

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)


def to_plain(value: Any) -> Any:
    """A (nested) frozen dataclass as plain JSON/TOML types: dicts, lists, scalars."""
    if dataclasses.is_dataclass(value):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    return value


def from_plain(cls: type, data: Any, prefix: str = "") -> Any:
    """Strict inverse of :func:`to_plain` for any frozen dataclass: unknown keys and values of the
    wrong type raise :class:`ConfigError` naming the dotted key; missing keys keep their defaults."""
    where = prefix.rstrip(".") or "config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table/object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            raise ConfigError(f"{prefix}{key}: unknown key (known: {', '.join(fields)})")
    kwargs = {name: _convert(hints[name], data[name], prefix + name) for name in fields if name in data}
    try:
        return cls(**kwargs)
    except TypeError as exc:  # pragma: no cover - every field has a default
        raise ConfigError(f"{where}: {exc}") from None


def _convert(hint: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return from_plain(hint, value, key + ".")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        args = typing.get_args(hint)
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, key) for v in value)
    if origin in (typing.Union, types.UnionType):  # pragma: no cover - no optional fields yet
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value
