"""The labelled scene type shared by the room and tabletop generators, and object placement.

A :class:`SyntheticScene` is a list of :class:`SceneObject` (one per instance: a world-frame mesh,
its class, its base colour) plus the viewpoints a sensor scans it from. :class:`Placer` keeps the
footprints of what is already placed and accepts a new object only where it interpenetrates
nothing (footprints may touch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from icm3d_cli.data import footprints as fp
from icm3d_cli.data.furniture import Part
from icm3d_cli.data.meshes import Mesh


@dataclass
class SceneObject:
    cls: str | None  # None: an object of no listed class (semantic -1, still an instance)
    mesh: Mesh
    colour: np.ndarray  # (3,) float64 base colour, 0..255


@dataclass(frozen=True)
class Viewpoint:
    """A scanner at ``eye`` (``target`` None: rays in all directions) or a camera looking at ``target``."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float] | None = None


@dataclass
class SyntheticScene:
    kind: str
    class_names: tuple[str, ...]
    objects: list[SceneObject]
    viewpoints: list[Viewpoint]


@dataclass
class Placed:
    poly: np.ndarray  # (K, 2) footprint, counter-clockwise
    z0: float
    z1: float
    part: Part | None = None
    yaw: float = 0.0
    centre: tuple[float, float] = (0.0, 0.0)


@dataclass
class Placer:
    """Footprints of placed objects with their vertical extents; two objects collide when their
    footprints overlap and their height ranges overlap."""

    placed: list[Placed] = field(default_factory=list)
    eps: float = 1e-3

    def free(self, poly: np.ndarray, z0: float, z1: float) -> bool:
        for p in self.placed:
            if z0 < p.z1 - self.eps and p.z0 < z1 - self.eps and fp.overlap(poly, p.poly, self.eps):
                return False
        return True

    def add(self, item: Placed) -> Placed:
        self.placed.append(item)
        return item


def footprint(part: Part, yaw: float, centre: tuple[float, float]) -> np.ndarray:
    if part.round:
        return fp.circle(part.half[0], centre)
    return fp.rectangle(part.half[0], part.half[1], yaw, centre)


def place(part: Part, yaw: float, centre: tuple[float, float], z: float = 0.0) -> Mesh:
    return part.mesh.placed(yaw, (centre[0], centre[1], z))


def jitter_colour(rng: np.random.Generator, palette: list[tuple[int, int, int]], spread: float = 18.0) -> np.ndarray:
    base = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.float64)
    return np.clip(base + rng.normal(0.0, spread, 3), 10, 245)
