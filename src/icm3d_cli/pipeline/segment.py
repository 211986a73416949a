"""One scan through the network: voxel thinning → tiles → neighbourhoods → network → decode →
block merging → labels on every original point, in the original order.

The network sees the scan thinned to one point per ``voxel_size`` cube (the first point of each
cube, in file order), so the cost grows with the scanned area, not with the raw point count; the
labels of each kept point go back to every point of its cube. The voxel size is the model's
(``BlockConfig.voxel_size``, 4 cm by default; scaled with ``--block-size``), or ``--voxel-size``.
4 cm rather than a finer 2 cm because it was both faster and more accurate for the shipped model
(docs/BENCHMARKS.md, "Voxel size"): a 1 m column then fits one 4096-point sample, where 2 cm
splits dense columns into several sparser samples whose partial instances merging must rejoin.
Points with non-finite coordinates are in no block and stay unlabelled (instance 0, semantic -1,
score 0). ``min_points`` counts thinned points (voxels), as the network saw them.
"""

from __future__ import annotations

import numbers
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from icm3d_cli.errors import InputError, UsageError
from icm3d_cli.metrics.overlap import majority_label
from icm3d_cli.pipeline.merge import BlockPrediction, merge_blocks
from icm3d_cli.pipeline.models import DEFAULT_MODEL, TABLETOP_MODEL
from icm3d_cli.scan import InstanceInfo, Scan, Segmentation

if TYPE_CHECKING:
    from icm3d_cli.data.blocks import BlockConfig
    from icm3d_cli.pipeline.block_workers import BlockWorkers
    from icm3d_cli.pipeline.models import Model

Progress = Callable[[int, int], None]

MAX_WINDOWS = 4_000_000  # tiling more windows than this (a square km at 0.5 m) is a unit mistake
UNIT_EXTENT = 200.0  # a scan wider than this many metres is probably in mm or cm
# scale hints: a room model (blocks of at least ROOM_BLOCK m) on a scan no wider than SMALL_SCAN
# and no higher than LOW_SCAN (a room's walls stand higher), or a smaller-block model on a scan
# wider than LARGE_SCAN
ROOM_BLOCK, SMALL_SCAN, LOW_SCAN, LARGE_SCAN = 1.0, 3.0, 1.5, 8.0
OUTDOOR_SCAN = 60.0  # metres across: wider than the halls the indoor models could be used in
INDOOR_MODELS = (DEFAULT_MODEL, "indoor-synthetic-v1", "scannet-dev")  # the shipped room models


_INTEGER_OPTIONS = ("min_points", "scan_min_points", "batch_size", "seed")


@dataclass(frozen=True)
class SegmentOptions:
    """Inference settings; ``None`` means the model's own default (block size, stride, score
    threshold, NMS IoU, minimum instance size, voxel size; the model's voxel size scales with
    ``block_size`` when that is overridden).
    ``scale`` multiplies the coordinates before processing (0.001 for millimetres) and ``up``
    names the file's axis that points up (``-y`` for a depth camera's frame, z forward and y
    down; :func:`upright` turns it to +z, as the models were trained); outputs keep the input's
    own coordinates. ``pad_blocks`` runs sparse windows through the network on all
    their padded rows (the reference; by default each sample runs alone on its distinct points,
    with the same predictions: :mod:`.windows`; ``batch_size`` then does not apply)."""

    block_size: float | None = None
    stride: float | None = None
    score_threshold: float | None = None
    nms_iou: float | None = None
    min_points: int | None = None
    scan_min_points: int | None = None
    voxel_size: float | None = None
    merge_voxel_size: float = 0.05
    merge_overlap: float = 0.2
    batch_size: int = 2
    pad_blocks: bool = False
    seed: int = 0
    scale: float = 1.0
    up: str = "z"

    @classmethod
    def from_options(cls, **options: Any) -> SegmentOptions:
        """The options of a keyword call (the Python API): an unknown name is a :class:`UsageError`
        naming the known ones, not a ``TypeError``."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            elsewhere = {"precision": "api.load_model", "device": "api.load_model", "color_by": "BatchOptions"}
            where = f" ({unknown[0]} is an option of {elsewhere[unknown[0]]})" if unknown[0] in elsewhere else ""
            raise UsageError(f"unknown segment option {unknown[0]!r}{where}; the options are: {', '.join(known)}")
        return cls(**options)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.default is None:
                continue
            if f.name == "up":
                if not isinstance(value, str) and np.ndim(value) == 1:  # (0, -1, 0) from a script: a direction
                    value = ",".join(repr(float(v)) for v in np.asarray(value, dtype=np.float64))
                    object.__setattr__(self, "up", value)
                up_rotation(value)  # a usage error unless an axis name or a direction
                continue
            if f.name == "pad_blocks":
                ok = isinstance(value, (bool, np.bool_))
            elif f.name in _INTEGER_OPTIONS:
                ok = isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
            else:
                ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
            if not ok:
                kind = "true or false" if f.name == "pad_blocks" else "a whole number" if f.name in _INTEGER_OPTIONS else "a number"
                raise UsageError(f"{f.name} must be {kind}, got {value!r}")
            plain = bool if f.name == "pad_blocks" else int if f.name in _INTEGER_OPTIONS else float
            object.__setattr__(self, f.name, plain(value))  # NumPy scalars -> JSON-ready Python numbers
        for name in ("block_size", "stride", "voxel_size"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > (0 if name != "voxel_size" else -1e-12)):
                least = "positive" if name != "voxel_size" else "0 (keep every point) or positive"
                raise UsageError(f"--{name.replace('_', '-')} must be {least}, got {value}")
        for name in ("score_threshold", "nms_iou"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise UsageError(f"--{name.replace('_', '-')} must be in [0, 1], got {value}")
        if self.min_points is not None and self.min_points < 1:
            raise UsageError(f"--min-points must be at least 1, got {self.min_points}")
        if self.scan_min_points is not None and self.scan_min_points < 0:
            raise UsageError(f"--scan-min-points must be at least 0, got {self.scan_min_points}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise UsageError(f"--scale must be a positive number, got {self.scale}")
        if self.batch_size < 1:
            raise UsageError(f"batch size must be at least 1, got {self.batch_size}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def resolved(self, model: Model) -> dict[str, Any]:
        """Every setting as used with ``model`` (model defaults filled in), for the JSON summary."""
        blocks = self.block_config(model)
        cfg = model.config
        return {
            "block_size": blocks.block_size,
            "stride": blocks.stride,
            "points_per_block": blocks.num_points,
            "voxel_size": self.voxel(model),
            "score_threshold": cfg.score_threshold if self.score_threshold is None else self.score_threshold,
            "nms_iou": cfg.nms_iou if self.nms_iou is None else self.nms_iou,
            "min_points": self.min_instance_points(model),
            "scan_min_points": self.scan_min_instance_points(model),
            "mask_threshold": cfg.mask_threshold,
            "merge_voxel_size": self.merge_voxel_size,
            "merge_overlap": self.merge_overlap,
            "scale": self.scale,
            "up": self.up,
            "seed": self.seed,
            "precision": model.precision,
        }

    def block_config(self, model: Model) -> BlockConfig:
        blocks = model.blocks
        if self.block_size is None and self.stride is None:
            return blocks
        size = self.block_size or blocks.block_size
        stride = self.stride or min(blocks.stride, size)
        if stride > size:
            raise UsageError(f"--stride {stride} is larger than the block size {size}")
        return replace(blocks, block_size=size, stride=stride)

    def voxel(self, model: Model) -> float:
        if self.voxel_size is not None:
            return float(self.voxel_size)
        blocks = model.blocks
        return blocks.voxel_size * self.block_config(model).block_size / blocks.block_size

    def min_instance_points(self, model: Model) -> int:
        return int(model.config.min_points if self.min_points is None else self.min_points)

    def scan_min_instance_points(self, model: Model) -> int:
        """The least points of a merged instance: this option, else the model's, where 0 means
        ``min_instance_points``."""
        value = model.config.scan_min_points if self.scan_min_points is None else self.scan_min_points
        return int(value) or self.min_instance_points(model)


DENSE_CELLS_PER_POINT = 8  # voxel_thin uses a lookup table while the grid has at most this many cells per point


def voxel_thin(xyz: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """``(keep, owner)``: indices of one representative point per voxel (the first in input
    order) and, for every input point, the position in ``keep`` of its representative.
    ``xyz`` must be finite; ``voxel_size <= 0`` keeps every point.

    Voxels are ``floor((xyz - min) / voxel_size)`` per axis (in ``xyz``'s precision). While the
    grid is small (a room: a few cells per point) each point's first occurrence is found with
    one pass over a cell table instead of sorting the points: a 10-million-point room thins in
    about a second instead of several."""
    n = len(xyz)
    if voxel_size <= 0 or n == 0:
        return np.arange(n), np.arange(n)
    lo = xyz.min(axis=0)
    key = np.zeros(n, np.int64)
    total = 1
    for axis in range(3):
        cell = np.floor((xyz[:, axis] - lo[axis]) / voxel_size).astype(np.int64)
        size = int(cell.max()) + 1
        total *= size
        if total >= 2**62:
            raise InputError(f"the scan is too large for {voxel_size} m voxels; check its units (--scale)")
        key *= size
        key += cell
        del cell
    if total <= max(DENSE_CELLS_PER_POINT * n, 1 << 16):
        first = np.full(total, n, np.int64)
        np.minimum.at(first, key, np.arange(n))
        keep = np.sort(first[first < n])  # representatives in input order
        position = first  # reused as the table cell -> position in keep
        position[key[keep]] = np.arange(len(keep))
        return keep, position[key]
    _, first, owner = np.unique(key, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # representatives in input order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[owner.reshape(-1)]


# The proper rotation (rows: the network's x, y, z in the file's axes) that turns the named axis of
# a file up, to +z: "-y" for a camera frame (x right, y down, z forward).
UP_ROTATIONS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "z": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "-z": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "y": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "-y": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
    "x": ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
    "-x": ((0, 0, 1), (0, 1, 0), (-1, 0, 0)),
}


def up_rotation(up: object) -> np.ndarray:
    """The rotation ``(3, 3)`` float64 that turns the file's up direction to +z: ``up`` an axis
    name of :data:`UP_ROTATIONS`, or a direction ``"X,Y,Z"`` in the file's coordinates (a tilted
    camera's up, from its pose), turned by the smallest rotation that takes it to +z."""
    if isinstance(up, str) and up.strip() in UP_ROTATIONS:
        return np.asarray(UP_ROTATIONS[up.strip()], dtype=np.float64)
    try:
        u = np.array([float(v) for v in str(up).split(",")], dtype=np.float64)
    except ValueError:
        u = np.zeros(0)
    if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) == 0:
        raise UsageError(f"--up must be an axis ({', '.join(UP_ROTATIONS)}) or a direction X,Y,Z in the file's "
                         f"coordinates, got {up!r}")
    u /= np.linalg.norm(u)
    v, c = np.cross(u, [0.0, 0.0, 1.0]), float(u[2])
    if c < -1 + 1e-12:  # straight down: half a turn about x
        return np.asarray(UP_ROTATIONS["-z"], dtype=np.float64)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)  # Rodrigues' formula for u -> z


def upright(xyz: np.ndarray, up: str) -> np.ndarray:
    """``xyz (N, 3)`` turned so that the file's ``up`` is +z (exact for an axis name: the
    rotation only swaps and negates coordinates)."""
    if up == "z":
        return xyz
    return xyz @ up_rotation(up).astype(xyz.dtype).T


OUTLYING = 0.001  # the share of points at either end of each axis that the hints look past
SAMPLE_ROWS = 1_000_000  # rows the hints' extent is taken over, evenly spaced through the scan


def robust_extent(xyz: np.ndarray, scale: float = 1.0, share: float = OUTLYING) -> np.ndarray | None:
    """Per-axis extent ``(3,)`` float64 of the finite rows of ``xyz`` times ``scale`` without the
    ``share`` most outlying of them at either end of each axis (a laser scanner's strays through a
    window or a door, a glitched point: a room stays a room); None if none is finite. Taken over
    at most :data:`SAMPLE_ROWS` evenly spaced rows (enough for a hint)."""
    sample = xyz[:: max(1, -(-len(xyz) // SAMPLE_ROWS))]
    sample = sample[np.isfinite(sample).all(axis=1)].astype(np.float64)
    if not len(sample):
        return None
    k = int(share * len(sample))
    low = np.partition(sample, k, axis=0)[k]
    high = np.partition(sample, len(sample) - 1 - k, axis=0)[len(sample) - 1 - k]
    return (high - low) * scale


def declared_metres(units: tuple[str, float] | None, scale: float) -> bool:
    """True when the file declares its unit (``units``: name, metres per unit) and the coordinates
    times ``scale`` are metres (``scale`` is that many metres per unit)."""
    return units is not None and abs(scale - units[1]) <= 1e-6 * units[1]


def unit_warning(xyz: np.ndarray, scale: float = 1.0, units: tuple[str, float] | None = None) -> str | None:
    """A warning when the file declares coordinates in another unit than metres (``units``, from a
    LAS file's coordinate system) and ``--scale`` does not turn them into metres, or, when it
    declares none, when the extent of finite ``xyz`` times ``scale`` suggests millimetres or
    centimetres; else None."""
    if units is not None:
        name, metres = units
        if declared_metres(units, scale):
            return None  # metres, as declared or as --scale makes them
        if scale == 1.0:
            return (f"its coordinate system declares {name} ({metres:.10g} m): pass --scale {metres:.10g} "
                    "(outputs keep the input's coordinates)")
        return (f"its coordinate system declares {name} ({metres:.10g} m), but --scale {scale:g} does not turn "
                f"that into metres: pass --scale {metres:.10g}")
    extent = robust_extent(xyz, scale)
    if extent is None:
        return None
    widest = float(extent.max())
    if widest <= UNIT_EXTENT:
        return None
    mm, cm = "millimetres, pass --scale 0.001", "centimetres, pass --scale 0.01"
    first, second = (mm, cm) if widest > 10 * UNIT_EXTENT else (cm, mm)
    size = " x ".join(f"{e:,.0f}" for e in extent)
    return (f"the scan spans {size} units, too large for metres: if it is in {first}; if in {second} "
            f"(outputs keep the input's coordinates)")


def scale_hint(xyz: np.ndarray, block_size: float, voxel_size: float, model_name: str, scale: float = 1.0,
               tabletop_model: str = TABLETOP_MODEL, room_model: str = DEFAULT_MODEL, up: str = "z") -> str | None:
    """A hint when the scan's extent (times ``scale``) and the model's blocks are of different
    worlds: a room model (1 m blocks, centimetre voxels) on a scan no more than 3 m across and
    1.5 m high (a table seen from a robot's camera, floor around it included; a room's walls stand
    higher), whose objects would be a few voxels each, or a smaller-block model on a scan over
    8 m across; else None. ``up``: the file's axis that points up. Extents leave out the 0.1 %
    most outlying points (:func:`robust_extent`)."""
    extent = robust_extent(xyz, scale)
    if extent is None:
        return None
    extent = np.abs(up_rotation(up)) @ extent  # across the floor, and high (an upper bound when tilted)
    widest = float(extent[:2].max())
    size = f"{_length(extent[0])} x {_length(extent[1])} m"
    blocks = f"{block_size:g} m blocks thinned to {voxel_size * 100:g} cm"
    if block_size >= ROOM_BLOCK and widest <= SMALL_SCAN and extent[2] <= LOW_SCAN and model_name != tabletop_model:
        return (f"the scan is only {size} across and {_length(extent[2])} m high, and {model_name} cuts {blocks}, made for rooms: "
                f"for a tabletop scene try -m {tabletop_model}")
    if block_size < ROOM_BLOCK and widest > LARGE_SCAN and model_name != room_model:
        return (f"the scan spans {size} and {model_name} cuts {blocks}, made for small scenes: "
                f"for rooms try -m {room_model}")
    if widest > OUTDOOR_SCAN and model_name in INDOOR_MODELS:
        return (f"the scan spans {size}: {model_name} was trained on indoor rooms only, and on outdoor or aerial "
                "scenes (ground, buildings, trees) its instances and classes mean nothing; train a model on "
                "labelled scans of your own kind (docs/custom-data.md)")
    return None


def _length(metres: float) -> str:
    """A length for a message: one decimal, or two significant digits below a metre (a 1 cm scan
    is not "0.0 x 0.0 m")."""
    return f"{metres:.1f}" if metres >= 0.95 else f"{metres:.2g}"


FLOAT32_STEP = 0.005  # metres: float32 coordinates this coarse or coarser are worth a warning


def coarse_float_warning(xyz: np.ndarray, scale: float = 1.0) -> str | None:
    """A warning when ``xyz`` is stored in single (or half) precision so far from the origin that
    its values are rounded to steps over 5 mm (float32 at 1e6 m: 6 cm); else None. The file
    already holds the rounded values, so the fix lies where it was written."""
    if not np.issubdtype(xyz.dtype, np.floating) or xyz.dtype.itemsize >= 8:
        return None
    mask = np.isfinite(xyz).all(axis=1)
    if not mask.any():
        return None
    largest = float(np.abs(xyz[mask]).max())
    step = float(np.spacing(xyz.dtype.type(largest))) * scale
    if step <= FLOAT32_STEP:
        return None
    size = f"{step * 1000:.0f} mm" if step < 0.01 else f"{step * 100:.0f} cm"
    return (f"its coordinates are {xyz.dtype} and reach {largest:,.0f}, so they are stored in steps of about {size}: "
            f"fine detail is already lost; store such coordinates as doubles (PLY double, LAS), or subtract an offset first")


def scan_warnings(xyz: np.ndarray, model: Model, options: SegmentOptions,
                  organised: tuple[int, int] | None = None, units: tuple[str, float] | None = None,
                  coloured: bool = True) -> list[str]:
    """What segment warns of before it runs on ``xyz``: units that do not look like metres (or
    that the file declares, ``units``), a model made for another scale or kind of scene,
    coordinates stored too coarsely, an organised cloud (a depth camera's image,
    ``organised``) taken as z-up, and a scan without colours (``coloured``) for a model that
    takes them."""
    found = [unit_warning(xyz, options.scale, units) or scale_hint(xyz, options.block_config(model).block_size,
                                                             options.voxel(model), model.name, options.scale,
                                                             up=options.up),
             coarse_float_warning(xyz, options.scale), camera_frame_hint(organised, options.up),
             colour_hint(model, options, coloured)]
    return [message for message in found if message]


def colour_hint(model: Model, options: SegmentOptions, coloured: bool) -> str | None:
    """A model that takes colours, given a scan without them, sees every point grey: its results
    are weaker (the shipped models lean on colour; their cards give the figures without)."""
    if coloured or not options.block_config(model).use_rgb:
        return None
    return (f"it has no colours, and {model.name} was trained with them: it sees every point grey and finds fewer "
            "objects (its model card gives its figures without colours)")


def camera_frame_hint(organised: tuple[int, int] | None, up: str) -> str | None:
    """A depth camera's organised cloud is usually in the camera's frame (z forward, y down),
    while the models expect z up: a hint unless ``--up`` was given."""
    if organised is None or up != "z":
        return None
    return (f"it is an organised {organised[0]} x {organised[1]} cloud (a depth camera's image), usually in the "
            "camera's frame (x right, y down, z forward), while the models expect z up: if so, pass --up -y for a "
            "level camera, or --up X,Y,Z (the up direction in the camera's coordinates, from its pose) for a tilted one")


def check_area(xyz: np.ndarray, blocks: BlockConfig, metres: bool = False, model_stride: float | None = None) -> None:
    """Refuse a scan whose tiling would need more than MAX_WINDOWS windows: a units mistake, or
    (``metres``: the file declares them, and --scale agrees) a site too large for one run, or
    (a stride below ``model_stride``, the model's) a --stride or --block-size too small for it."""
    def windows(extent: np.ndarray, stride: float) -> float:
        return (extent[0] / stride + 2) * (extent[1] / stride + 2)

    extent = xyz.max(axis=0).astype(np.float64) - xyz.min(axis=0)
    if windows(extent, blocks.stride) <= MAX_WINDOWS:
        return
    if model_stride is not None and blocks.stride < model_stride and windows(extent, model_stride) <= MAX_WINDOWS:
        raise UsageError(f"a stride of {blocks.stride:g} m (--stride, or --block-size {blocks.block_size:g} m) would tile this "
                         f"{extent[0]:,.1f} x {extent[1]:,.1f} m scan in about {windows(extent, blocks.stride):,.0f} "
                         f"windows, more than the {MAX_WINDOWS:,} one run takes; the model's stride is {model_stride:g} m")

    core = robust_extent(xyz)
    if core is not None and windows(core, blocks.stride) <= MAX_WINDOWS:
        raise InputError(f"the scan spans {extent[0]:,.0f} x {extent[1]:,.0f} m only because of a few far points: "
                         f"without its 0.1 % most outlying ones it is {core[0]:,.0f} x {core[1]:,.0f} m; "
                         "crop those points (strays or glitches), then segment it")
    if metres:
        raise InputError(f"the scan spans {extent[0]:,.0f} x {extent[1]:,.0f} m, more than one run tiles in "
                         f"{blocks.block_size} m blocks: split it into tiles of a few hundred metres")
    raise InputError(f"the scan spans {extent[0]:,.0f} x {extent[1]:,.0f} units (read as metres), too large to tile in "
                     f"{blocks.block_size} m blocks; check its units (millimetres: --scale 0.001, or scale=0.001 in the API)")


def _block_predictions(model: Model, sub: Scan, options: SegmentOptions, timings: dict[str, float],
                       progress: Progress | None, workers: BlockWorkers | None) -> Iterator[BlockPrediction]:
    """Decoded predictions of every tile sample of ``sub``, in tiling order. Adds the wall
    seconds spent here (not in the consumer, merging) to ``timings["windows"]``."""
    from icm3d_cli.data.blocks import tile
    from icm3d_cli.model.decode import DecodeSettings
    from icm3d_cli.pipeline.block_workers import ordered_batches

    resumed = time.perf_counter()
    blocks = options.block_config(model)
    overrides = {k: v for k, v in (("score_threshold", options.score_threshold), ("nms_iou", options.nms_iou),
                                   ("min_points", options.min_points)) if v is not None}
    settings = DecodeSettings.from_config(model.config, **overrides)
    t0 = time.perf_counter()
    tiling = tile(sub, blocks, seed=options.seed)
    timings["tile"] = time.perf_counter() - t0
    total = len(tiling)
    timings["blocks"] = float(total)
    if progress:
        progress(0, total)
    # the embed baseline's mean-shift weighs every row, and per-block normalisation takes its
    # statistics over every row, so both need the padded rows themselves
    pad = options.pad_blocks or model.config.paradigm == "embed" or model.config.norm == "block"
    stages = {"neighbourhoods": 0.0, "network": 0.0, "decode": 0.0}
    for arrays, results in ordered_batches(tiling, model, settings, options.batch_size, pad, stages, workers):
        if progress:
            progress(arrays.stop, total)
        for s, result in zip(range(arrays.start, arrays.stop), results):
            prediction = BlockPrediction.from_instances(tiling.rows(s, s + 1, len(result.semantic))[0], result.instances,
                                                        result.semantic)
            timings["windows"] += time.perf_counter() - resumed
            yield prediction
            resumed = time.perf_counter()
    timings.update(stages)
    timings["windows"] += time.perf_counter() - resumed


def segment_scan(scan: Scan, model: Model, options: SegmentOptions = SegmentOptions(),
                 progress: Progress | None = None, workers: BlockWorkers | None = None
                 ) -> tuple[Segmentation, dict[str, float]]:
    """Instances and classes for every point of ``scan``; ``workers`` (:mod:`.block_workers`)
    share the blocks, with the same result. Returns the segmentation and timings: wall seconds
    of ``thin``, ``tile``, ``windows`` (tiling and every block through network and decoder) and
    ``merge``; ``neighbourhoods``, ``network`` and ``decode``: seconds per stage summed over the
    processes (``helper_samples``: the samples block workers did); the number of blocks,
    ``blocks``, and of thinned points, ``kept``."""
    timings = {"thin": 0.0, "tile": 0.0, "windows": 0.0, "neighbourhoods": 0.0, "network": 0.0, "decode": 0.0,
               "merge": 0.0, "blocks": 0.0, "kept": 0.0}
    n = scan.num_points
    mask = scan.finite_mask()
    instance = np.zeros(n, np.int32)
    semantic = np.full(n, -1, np.int32)
    score = np.zeros(n, np.float32)
    if not mask.any():
        return Segmentation(instance, semantic, score, []), timings
    t0 = time.perf_counter()
    finite = slice(None) if mask.all() else np.flatnonzero(mask)  # no index copies of a clean scan
    local = scan.local_xyz()[finite]
    if options.scale != 1.0:
        local = (local.astype(np.float64) * options.scale).astype(np.float32)
    if options.up != "z":
        local = upright(local, options.up)
        local -= local.min(axis=0)
    check_area(local, options.block_config(model), declared_metres(scan.units, options.scale), model.blocks.stride)
    keep, owner = voxel_thin(local, options.voxel(model))
    sub = Scan(xyz=local[keep], rgb=None if scan.rgb is None else scan.rgb[finite][keep])
    timings["thin"] = time.perf_counter() - t0
    timings["kept"] = float(len(keep))
    blocks = _block_predictions(model, sub, options, timings, progress, workers)
    t0 = time.perf_counter()
    merged = merge_blocks(sub.xyz, blocks, model.config.num_classes, voxel_size=options.merge_voxel_size,
                          overlap_threshold=options.merge_overlap, min_points=options.min_instance_points(model),
                          scan_min_points=options.scan_min_instance_points(model))
    timings["merge"] = time.perf_counter() - t0 - timings["windows"]  # merging runs interleaved with the blocks
    t0 = time.perf_counter()
    instance[finite] = merged.instance[owner]
    semantic[finite] = merged.semantic[owner]
    score[finite] = merged.score[owner]
    infos = counted_instances(merged.instances, instance, semantic, model.config.num_classes)
    timings["merge"] += time.perf_counter() - t0
    return Segmentation(instance, semantic, score, infos), timings


def counted_instances(merged: Sequence[InstanceInfo], instance: np.ndarray, semantic: np.ndarray,
                      num_classes: int) -> list[InstanceInfo]:
    """The scan's instances with their points counted and, as DESIGN.md has it, each one's class
    the most frequent class among its points (ties: the lower), so the summary names the class that
    the labelled cloud, its exports and ``evaluate`` give it. Merging's own class (that of the block
    instances, on the thinned scan) can differ from it where the points' summed class votes do;
    it stays only for an instance none of whose points has a class."""
    counts = np.bincount(instance, minlength=len(merged) + 1)
    majority = majority_label(instance.astype(np.int64), semantic.astype(np.int64), len(merged) + 1, num_classes)
    return [InstanceInfo(i.id, int(majority[i.id]) if majority[i.id] >= 0 else i.class_id, i.score, int(counts[i.id]))
            for i in merged]
