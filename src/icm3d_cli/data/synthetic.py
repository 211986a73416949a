"""Labelled synthetic scans, reproducible from a seed.

``generate_scan(kind, seed, index)`` builds a random scene (:mod:`rooms` for ``"indoor"``,
:mod:`tabletop` for ``"tabletop"``) and scans it with a simulated sensor (:mod:`sensor`): a
laser scanner at 1-3 positions indoors, 1-2 depth cameras over the table. Scan ``index`` of a
``seed`` depends on nothing else, so scans can be made in any order or in parallel.

The returned :class:`~icm3d_cli.scan.Scan` has ``xyz`` float32 metres (z up, floor at 0), ``rgb``
uint8 (or None with ``colour=False``), ``semantic`` int32 indices into ``class_names``
(:data:`~icm3d_cli.data.classes.INDOOR_CLASSES` or ``TABLETOP_CLASSES``), and ``instance`` int32
1..K, consecutive, one per scene object that received at least one point (walls, floor, ceiling
and the table are instances too, as in ScanNet's and S3DIS's annotations; drop them with
:func:`stuff_to_background` where a benchmark does not score them). No point has instance 0.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from icm3d_cli.data import sensor
from icm3d_cli.data.classes import INDOOR_STUFF, TABLETOP_STUFF
from icm3d_cli.data.fields import plane_wave_field
from icm3d_cli.data.rooms import indoor_scene
from icm3d_cli.data.scene import SyntheticScene
from icm3d_cli.data.tabletop import tabletop_scene
from icm3d_cli.errors import UsageError
from icm3d_cli.scan import Scan

KINDS = ("indoor", "tabletop")
STUFF = {"indoor": INDOOR_STUFF, "tabletop": TABLETOP_STUFF}


@dataclass(frozen=True)
class SensorConfig:
    """How a scene is scanned. ``noise`` scales the sensor's range noise (0 = exact surfaces).
    ``partial_height``: the probability that the scan covers the room only up to a height that
    varies over the floor plan (:func:`coverage_height`: a mean drawn from
    :data:`PARTIAL_HEIGHTS` metres above ``z = 0``, an indoor room's floor, plus a smooth
    random field), every point above it dropped, as in handheld RGB-D scans: their walls end
    anywhere between 1 m and the ceiling along the room (ScanNet's, per half-metre of wall:
    tenth percentile 0.8-2.2 m, median 0.8-2.9 m over the 17 scans, ``bench/wall_heights.py``)
    and the ceiling is mostly missing. A synthetic wall that spans floor to ceiling is what a
    model otherwise learns walls to be; cut short, it looks like a door or a cabinet front. The
    draws come after everything else, so a cut scan is the uncut one's points below the cut;
    0 draws nothing."""

    num_points: int = 200_000
    noise: float = 1.0
    colour: bool = True
    min_range: float = 0.2
    max_range: float = 15.0
    partial_height: float = 0.0

    def __post_init__(self) -> None:
        if not 0 <= self.partial_height <= 1:
            raise ValueError(f"partial_height must be a probability in [0, 1], got {self.partial_height}")


PARTIAL_HEIGHTS = (1.2, 2.6)
MIN_COVERAGE = 0.8  # no scan stops lower than this


def coverage_height(xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(N,)`` the height up to which a partial scan covers each floor position ``xy (N, 2)``:
    a mean from :data:`PARTIAL_HEIGHTS` plus 0.3-0.7 m times a plane-wave field of 1-4 m period
    over the floor plan, at least :data:`MIN_COVERAGE`."""
    mean, spread = rng.uniform(*PARTIAL_HEIGHTS), rng.uniform(0.3, 0.7)
    return np.maximum(mean + spread * plane_wave_field(xy, rng, (1.0, 4.0), 4), MIN_COVERAGE)


DEFAULT_SENSOR = {"indoor": SensorConfig(), "tabletop": SensorConfig(num_points=60_000, max_range=2.5)}


@dataclass
class Rendered:
    """A scan and how it relates to its scene: ``instance_of_object[i]`` is the instance id that
    scene object ``i`` got (0 when no ray reached it)."""

    scan: Scan
    scene: SyntheticScene
    instance_of_object: np.ndarray


def _rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def build_scene(kind: str, rng: np.random.Generator, **options: object) -> SyntheticScene:
    """A random scene of ``kind``; ``options`` go to :func:`rooms.indoor_scene` / :func:`tabletop.tabletop_scene`."""
    if kind == "indoor":
        return indoor_scene(rng, **options)  # type: ignore[arg-type]
    if kind == "tabletop":
        return tabletop_scene(rng, **options)  # type: ignore[arg-type]
    raise UsageError(f"unknown synthetic scene kind {kind!r}; expected one of {', '.join(KINDS)}")


def scan_scene(scene: SyntheticScene, rng: np.random.Generator, config: SensorConfig) -> Rendered:
    """Ray-cast ``scene`` from its viewpoints and label every hit with its object's class and instance."""
    caster = sensor.RayCaster([o.mesh for o in scene.objects])
    views = scene.viewpoints

    def make_rays(count: int) -> np.ndarray:
        per_view = np.diff(np.linspace(0, count, len(views) + 1).astype(int))
        batches = [
            sensor.spherical_rays(v.eye, int(n), rng) if v.target is None else sensor.camera_rays(v.eye, v.target, int(n), rng)
            for v, n in zip(views, per_view)
        ]
        return np.concatenate(batches)

    hits = sensor.collect(caster, make_rays, config.num_points, rng, config.min_range, config.max_range)
    camera = any(v.target is not None for v in views)
    noise = sensor.depth_camera_noise() if camera else sensor.laser_noise()
    xyz = sensor.add_range_noise(hits, lambda r: noise(r) * config.noise, rng) if config.noise > 0 else hits.xyz

    rgb = None
    if config.colour:
        base = np.stack([o.colour for o in scene.objects])[hits.mesh_index]
        rgb = sensor.shade(base, hits, rng)
    mesh_index = hits.mesh_index
    if config.partial_height > 0 and rng.random() < config.partial_height:
        keep = np.flatnonzero(xyz[:, 2] <= coverage_height(xyz[:, :2], rng))
        xyz, mesh_index, rgb = xyz[keep], mesh_index[keep], None if rgb is None else rgb[keep]

    class_index = {name: i for i, name in enumerate(scene.class_names)}
    object_class = np.array([-1 if o.cls is None else class_index[o.cls] for o in scene.objects], dtype=np.int32)
    present = np.zeros(len(scene.objects), dtype=bool)  # objects with no point are no instance
    present[mesh_index] = True
    instance_of_object = np.where(present, np.cumsum(present), 0).astype(np.int32)
    scan = Scan(
        xyz=xyz.astype(np.float32),
        rgb=rgb,
        semantic=object_class[mesh_index],
        instance=instance_of_object[mesh_index],
        class_names=list(scene.class_names),
    )
    return Rendered(scan, scene, instance_of_object)


def render(kind: str, seed: int = 0, index: int = 0, sensor_config: SensorConfig | None = None, **scene_options: object) -> Rendered:
    """Scene and scan number ``index`` of ``seed`` (deterministic), with the scene kept for inspection."""
    rng = _rng(seed, index)
    scene = build_scene(kind, rng, **scene_options)
    rendered = scan_scene(scene, rng, sensor_config or DEFAULT_SENSOR[kind])
    rendered.scan.source = Path(f"synthetic-{kind}-{seed}-{index:05d}")
    return rendered


def generate_scan(kind: str, seed: int = 0, index: int = 0, num_points: int | None = None, **options: object) -> Scan:
    """One labelled synthetic scan. ``num_points``/``noise``/``colour`` override the sensor
    defaults; other ``options`` go to the scene builder."""
    if kind not in KINDS:
        raise UsageError(f"unknown synthetic scene kind {kind!r}; expected one of {', '.join(KINDS)}")
    sensor_fields = {f.name for f in fields(SensorConfig)}
    config = replace(DEFAULT_SENSOR[kind], **{k: v for k, v in options.items() if k in sensor_fields})
    if num_points is not None:
        config = replace(config, num_points=int(num_points))
    scene_options = {k: v for k, v in options.items() if k not in sensor_fields}
    return render(kind, seed, index, config, **scene_options).scan


def generate_scans(kind: str, n: int, seed: int = 0, start: int = 0, **options: object) -> Iterator[Scan]:
    """Scans ``start .. start + n - 1`` of ``seed`` (see :func:`generate_scan`), lazily."""
    if n < 0:
        raise UsageError(f"the number of scans must be >= 0, got {n}")
    for index in range(start, start + n):
        yield generate_scan(kind, seed, index, **options)


def stuff_to_background(scan: Scan, stuff: frozenset[str]) -> Scan:
    """The scan with the instances of ``stuff`` classes (e.g. wall, floor) set to 0 and the
    remaining instances renumbered 1..K."""
    if scan.instance is None or scan.semantic is None or scan.class_names is None:
        raise ValueError("stuff_to_background needs instance, semantic and class names")
    stuff_ids = [i for i, n in enumerate(scan.class_names) if n in stuff]
    keep = (scan.instance > 0) & ~np.isin(scan.semantic, stuff_ids)
    ids = np.unique(scan.instance[keep])
    lut = np.zeros(int(scan.instance.max(initial=0)) + 1, dtype=np.int32)
    lut[ids] = np.arange(1, len(ids) + 1, dtype=np.int32)
    return replace(scan, instance=np.where(keep, lut[scan.instance], 0).astype(np.int32))
